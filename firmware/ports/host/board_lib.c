/*
 * board_lib.c - the board core as a host shared library for runtime/engine.py's native backend.
 * No state here: every call takes a caller-allocated board_t (board_lib_sizeof() bytes), so one
 * process can run many boards.  Output is wire bytes (COBS frames, 0x00-delimited).
 */
#include <stddef.h>
#include <stdint.h>

#include "board.h"

size_t board_lib_sizeof(void) { return sizeof(board_t); }
size_t board_lib_out_max(void) { return BOARD_OUT_MAX; }

void board_lib_init(board_t *b, uint32_t board_id, uint32_t layer_timeout_ms)
{
    board_init(b, board_id, layer_timeout_ms);
}

size_t board_lib_hello(const board_t *b, uint8_t *out, size_t cap) { return board_hello(b, out, cap); }

size_t board_lib_on_frame(board_t *b, const uint8_t *wire, size_t len, uint32_t now_ms, uint8_t *out,
                          size_t cap)
{
    return board_on_frame(b, wire, len, now_ms, out, cap);
}

size_t board_lib_poll(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    return board_poll(b, now_ms, out, cap);
}

uint32_t board_lib_errors(const board_t *b) { return b->errors; }
uint32_t board_lib_ignored(const board_t *b) { return b->ignored; }
int board_lib_phase(const board_t *b) { return (int)b->phase; }
uint32_t board_lib_fw_version(void) { return BOARD_FW_VERSION; }
