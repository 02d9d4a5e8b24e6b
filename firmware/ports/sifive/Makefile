# make POLICY=<swarmform export dir, int8> [OUT=build/firmware-sifive]
#   (riscv64-unknown-elf-gcc with picolibc: its crt0 and picolibc.ld, the map from sifive_e.ld)
# The tests build the same sources with the same flags through toolchain/rv32.py (build_sifive_port).
# Run: qemu-system-riscv32 -machine sifive_e -nographic -monitor none -serial stdio -kernel $(OUT)/image.elf
POLICY ?= $(error set POLICY to an int8 `swarmform export` folder (policy_contract.h, policy_model.h, policy_model.c))
OUT ?= ../../../build/firmware-sifive
CC := riscv64-unknown-elf-gcc
CORE := ../../core
CFLAGS := --specs=picolibc.specs -march=rv32imc -mabi=ilp32 -Os -ffunction-sections -fdata-sections \
          -std=c99 -Wall -Wextra -Werror -pedantic -DBOARD_CACHE=17 -DSHAPE_MAX=24 -DHANDSHAKE_TEAM_MAX=24
LDFLAGS := --crt0=minimal -Tsifive_e.ld -Wl,--gc-sections
SRC := main.c uart.c ../common/port_loop.c \
       $(addprefix $(CORE)/,board.c obs.c placement.c shape.c handshake.c safety.c protocol.c cobs.c crc16.c policy_io.c policy.c) \
       $(wildcard $(CORE)/nn/*.c) $(POLICY)/policy_model.c

$(OUT)/image.elf: $(SRC) sifive_e.ld sifive_e.h
	mkdir -p $(OUT)
	$(CC) $(CFLAGS) -I$(CORE) -I../common -I. -I$(POLICY) $(SRC) -o $@ $(LDFLAGS) -lm
	riscv64-unknown-elf-size $@
