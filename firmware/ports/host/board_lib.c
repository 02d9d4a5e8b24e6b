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

/* Frames back to back, each ending in its 0x00 (a radio batch), fed in order: one call instead of
 * one per frame.  Stops early when less than BOARD_OUT_MAX of `out` is left, so no answer is cut;
 * *consumed says how far it got (the caller feeds the rest with a fresh buffer). */
size_t board_lib_on_frames(board_t *b, const uint8_t *wire, size_t len, uint32_t now_ms, uint8_t *out,
                           size_t cap, size_t *consumed)
{
    size_t used = 0, start = 0;
    while (start < len && cap - used >= BOARD_OUT_MAX) {
        size_t end = start;
        while (end < len && wire[end] != 0) {
            end++;
        }
        if (end < len) {
            end++; /* the delimiter belongs to the frame */
        }
        used += board_on_frame(b, wire + start, end - start, now_ms, out + used, cap - used);
        start = end;
    }
    *consumed = start;
    return used;
}

size_t board_lib_poll(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    return board_poll(b, now_ms, out, cap);
}

uint32_t board_lib_errors(const board_t *b) { return b->errors; }
uint32_t board_lib_ignored(const board_t *b) { return b->ignored; }
uint32_t board_lib_filtered(const board_t *b) { return b->filtered; }
int board_lib_phase(const board_t *b) { return (int)b->phase; }

/* The handshake as it stands (live before the go, as it ended after it): round, conflicts,
 * revisions, sends, claim (PROTO_NO_CLAIM: none yet), finished, provisional. */
void board_lib_handshake(const board_t *b, uint32_t out[7])
{
    handshake_report_t r = b->report;
    if (b->phase == BOARD_HANDSHAKE) {
        handshake_report(&b->mem.handshake, &r);
    }
    out[0] = r.round;
    out[1] = r.conflicts;
    out[2] = r.revisions;
    out[3] = r.sends;
    out[4] = r.claim;
    out[5] = r.finished;
    out[6] = r.provisional;
}
uint32_t board_lib_fw_version(void) { return BOARD_FW_VERSION; }
