# make POLICY=<swarmform export dir> [OUT=build/host] [CC=gcc]
# The tests build the same sources with the same flags through export/host.py (ports.build_host).
POLICY ?= $(error set POLICY to a `swarmform export` folder (policy_contract.h, policy_model.h, policy_model.c))
OUT ?= ../../../build/firmware-host
CORE := ../../core
CFLAGS := -std=c99 -Wall -Wextra -Werror -pedantic -O2
SRC := main.c ../common/port_loop.c $(addprefix $(CORE)/,board.c obs.c placement.c shape.c handshake.c safety.c protocol.c cobs.c crc16.c policy_io.c policy.c) \
       $(wildcard $(CORE)/nn/*.c) $(POLICY)/policy_model.c

$(OUT)/swarmform-board: $(SRC)
	mkdir -p $(OUT)
	$(CC) $(CFLAGS) -I$(CORE) -I../common -I$(POLICY) $(SRC) -o $@ -lm
