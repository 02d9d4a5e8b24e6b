/*
 * host_board.c - host-only harness for tests/test_board.py (never built for a board): one
 * board_t held here, fed wire bytes by Python.
 */
#include "board.h"

static board_t board;

void host_board_init(uint32_t id, uint32_t timeout_ms) { board_init(&board, id, timeout_ms); }
int host_board_phase(void) { return (int)board.phase; }
uint32_t host_board_errors(void) { return board.errors; }
uint32_t host_board_ignored(void) { return board.ignored; }
int host_board_out_max(void) { return BOARD_OUT_MAX; }

size_t host_board_hello(uint8_t *out, size_t cap) { return board_hello(&board, out, cap); }

size_t host_board_frame(const uint8_t *wire, size_t len, uint32_t now_ms, uint8_t *out, size_t cap)
{
    return board_on_frame(&board, wire, len, now_ms, out, cap);
}

size_t host_board_poll(uint32_t now_ms, uint8_t *out, size_t cap) { return board_poll(&board, now_ms, out, cap); }
