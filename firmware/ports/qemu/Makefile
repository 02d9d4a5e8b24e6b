# make POLICY=<swarmform export dir> [OUT=build/qemu]   (arm-none-eabi-gcc with newlib)
# The tests build the same sources with the same flags through export/host.py (build_qemu_port).
# Run: qemu-system-arm -M mps2-an385 -nographic -monitor none -serial stdio -kernel $(OUT)/image.elf
POLICY ?= $(error set POLICY to a `swarmform export` folder (policy_contract.h, policy_model.h, policy_model.c))
OUT ?= ../../../build/firmware-qemu
CC := arm-none-eabi-gcc
CORE := ../../core
CFLAGS := -mcpu=cortex-m3 -mthumb -mfloat-abi=soft -O2 -ffunction-sections -fdata-sections \
          -std=c99 -Wall -Wextra -Werror -pedantic
LDFLAGS := -nostartfiles --specs=nano.specs -Tmps2_an385.ld -Wl,--gc-sections
SRC := main.c startup.c uart.c ../common/port_loop.c \
       $(addprefix $(CORE)/,board.c obs.c placement.c shape.c handshake.c safety.c protocol.c cobs.c crc16.c policy_io.c policy.c) \
       $(wildcard $(CORE)/nn/*.c) $(POLICY)/policy_model.c

$(OUT)/image.elf: $(SRC) mps2_an385.ld
	mkdir -p $(OUT)
	$(CC) $(CFLAGS) -I$(CORE) -I../common -I. -I$(POLICY) $(SRC) -o $@ $(LDFLAGS) -lm -lc -lgcc
	arm-none-eabi-size $@
