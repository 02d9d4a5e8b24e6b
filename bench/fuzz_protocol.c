/*
 * fuzz_protocol.c - host-only fuzz driver for the frame decoder and the board state machine
 * (bench/fuzz_protocol.py builds it with ASan + UBSan and runs it; never built for a board).
 *
 * Each input is one of: a valid frame of a small scene (so the state machine walks through
 * whole ticks, and through a slot handshake: its EPISODE, start shape and code chunks), a valid frame with bytes flipped, inserted, deleted or cut and the CRC made
 * valid again half the time (so the checks after the CRC are reached), or random bytes.  Every
 * input goes through the stream splitter into board_on_frame; board_poll runs at a clock that
 * moves on by 0-15 ms per input.  A crash, an out-of-bounds access or undefined behaviour stops
 * the run with the sanitizer's report.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "board.h"
#include "cobs.h"
#include "crc16.h"

#define N_SEEDS 24

static uint32_t rng_state = 0x9E3779B9u;
static uint32_t rnd(void) /* xorshift32: deterministic for a given seed */
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

typedef struct {
    uint8_t body[PROTO_BODY_MAX + 8];
    size_t len;
} seed_t;

static void add(seed_t *s, int *n, const proto_frame_t *f)
{
    uint8_t wire[PROTO_WIRE_MAX];
    size_t len;
    proto_status_t st;
    if (proto_encode(f, wire, sizeof wire, &len, &st) != PROTO_E_OK ||
        cobs_decode(wire, len - 1, s[*n].body, sizeof s[*n].body, &s[*n].len) != 0) {
        fprintf(stderr, "seed frame %d does not encode\n", *n);
        exit(2);
    }
    ++*n;
}

static int make_seeds(seed_t *s)
{
    proto_frame_t f;
    proto_msg_t m;
    proto_status_t st;
    int n = 0, i, layer;
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_EPISODE;
    f.u.episode.team_size = 6;
    f.u.episode.id = 0;
    f.u.episode.q[0] = 0.1f;
    f.u.episode.q[1] = -0.2f;
    add(s, &n, &f);
    /* a handshake episode: its EPISODE, the start shape, and the neighbours' code chunks */
    f.u.episode.flags = PROTO_EPISODE_HANDSHAKE;
    f.u.episode.z[0] = 0.3f;
    add(s, &n, &f);
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_SHAPE;
    f.u.shape.sender = PROTO_CONSOLE;
    f.u.shape.team_size = 6;
    f.u.shape.n_pts = 6;
    for (i = 0; i < 6; ++i) {
        f.u.shape.pt[i][0] = 0.1f * (float)i;
    }
    add(s, &n, &f);
    for (i = 1; i <= 5; ++i) {
        int k;
        memset(&f, 0, sizeof f);
        f.type = PROTO_T_HANDSHAKE;
        f.u.handshake.round = (uint16_t)(i % 3);
        f.u.handshake.sender = (uint8_t)i;
        f.u.handshake.team_size = 6;
        f.u.handshake.claim = i == 5 ? (uint8_t)2 : PROTO_NO_CLAIM;
        f.u.handshake.flags = i == 5 ? PROTO_HANDSHAKE_DONE : 0u;
        for (k = 0; k < (i == 5 ? 6 : 2); ++k) { /* its own code and a neighbour's; the last a whole table */
            const int id = i == 5 ? k : (k == 0 ? i - 1 : i);
            f.u.handshake.id[k] = (uint8_t)id;
            f.u.handshake.z0[k] = id == 0 ? 0.3f : 0.1f * (float)id - 0.25f;
        }
        f.u.handshake.n_codes = (uint8_t)k;
        add(s, &n, &f);
    }
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_SENSE;
    f.u.sense.tick = 1;
    f.u.sense.n_nbr = 5;
    for (i = 0; i < 5; ++i) {
        f.u.sense.nbr[i].id = (uint8_t)(i + 1);
        f.u.sense.nbr[i].rel_pos[0] = 0.05f * (float)(i - 2);
        f.u.sense.nbr[i].rel_pos[1] = 0.03f * (float)i;
    }
    add(s, &n, &f);
    for (layer = 0; layer < 2; ++layer) {
        for (i = 1; i <= 5; ++i) {
            memset(&m, 0, sizeof m);
#if POLICY_SCHEME == POLICY_SCHEME_INT8
            m.encoding = PROTO_MSG_ENC_Q16;
            m.frac = (uint8_t)(layer == 0 ? POLICY_Q_MSG0 : POLICY_Q_MSG1);
#else
            m.encoding = PROTO_MSG_ENC_F32;
#endif
            m.count = POLICY_HIDDEN;
            m.slot = (uint8_t)i;
            memset(&f, 0, sizeof f);
            f.type = PROTO_T_NEIGHBOUR_MSG;
            f.u.nbr_msg.tick = 1;
            f.u.nbr_msg.layer = (uint8_t)layer;
            f.u.nbr_msg.sender = (uint8_t)i;
            f.u.nbr_msg.payload_len =
                (uint8_t)proto_msg_encode(layer, &m, f.u.nbr_msg.payload, sizeof f.u.nbr_msg.payload, &st);
            if (n < N_SEEDS) {
                add(s, &n, &f);
            }
        }
    }
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_ACTION;
    add(s, &n, &f);
    f.type = PROTO_T_HELLO;
    add(s, &n, &f);
    f.type = PROTO_T_ERROR;
    add(s, &n, &f);
    return n;
}

/* One input's wire bytes into w (room for 2 * PROTO_WIRE_MAX); returns the length. */
static size_t make_input(const seed_t *seeds, int n_seeds, uint8_t *w)
{
    uint8_t body[PROTO_BODY_MAX + 16];
    const seed_t *pick;
    size_t len, k, edits;
    uint32_t kind = rnd() % 8;
    if (kind == 0) { /* random bytes, zeros included */
        len = rnd() % (2 * PROTO_WIRE_MAX);
        for (k = 0; k < len; ++k) {
            w[k] = (uint8_t)rnd();
        }
        return len;
    }
    pick = &seeds[rnd() % (uint32_t)n_seeds];
    memcpy(body, pick->body, pick->len);
    len = pick->len;
    if (kind >= 3) { /* mutate */
        edits = 1 + rnd() % 4;
        for (k = 0; k < edits; ++k) {
            uint32_t op = rnd() % 4, at = len ? rnd() % (uint32_t)len : 0;
            if (op == 0 && len) {
                body[at] = (uint8_t)rnd();
            } else if (op == 1 && len < sizeof body - 1) { /* insert */
                memmove(body + at + 1, body + at, len - at);
                body[at] = (uint8_t)rnd();
                ++len;
            } else if (op == 2 && len) { /* delete */
                memmove(body + at, body + at + 1, len - at - 1);
                --len;
            } else if (len) { /* cut */
                len = at;
            }
        }
        if ((rnd() & 1) && len >= PROTO_CRC_LEN) {
            uint16_t crc = crc16_ccitt_false(body, len - PROTO_CRC_LEN);
            body[len - 2] = (uint8_t)crc;
            body[len - 1] = (uint8_t)(crc >> 8);
        }
    }
    len = cobs_encode(body, len, w, 2 * PROTO_WIRE_MAX - 1);
    w[len++] = 0;
    return len;
}

int main(int argc, char **argv)
{
    static board_t board;
    static seed_t seeds[N_SEEDS + 8];
    static uint8_t input[2 * PROTO_WIRE_MAX], out[BOARD_OUT_MAX];
    proto_rx_t rx;
    unsigned long iters = argc > 1 ? strtoul(argv[1], NULL, 10) : 1000000UL, i, frames = 0, ticks = 0;
    unsigned long handshake_polls = 0;
    uint32_t now = 0;
    int n_seeds, phases[5] = {0, 0, 0, 0, 0};
    size_t k, len;
    rng_state ^= argc > 2 ? (uint32_t)strtoul(argv[2], NULL, 10) : 0u;
    n_seeds = make_seeds(seeds);
    board_init(&board, 1, 10);
    proto_rx_init(&rx);
    for (i = 0; i < iters; ++i) {
        len = make_input(seeds, n_seeds, input);
        for (k = 0; k < len; ++k) {
            int r = proto_rx_push(&rx, input[k]);
            if (r > 0) {
                board_phase_t before = board.phase;
                board_on_frame(&board, rx.buf, (size_t)r, now, out, sizeof out);
                ++frames;
                ticks += (before == BOARD_WAIT_M0 || before == BOARD_WAIT_M1) && board.phase == BOARD_WAIT_SENSE;
            }
        }
        now += rnd() % 16;
        if (board.phase == BOARD_WAIT_M0 || board.phase == BOARD_WAIT_M1) {
            board_poll(&board, now, out, sizeof out);
            ticks += board.phase == BOARD_WAIT_SENSE;
        } else if (board.phase == BOARD_HANDSHAKE) {
            board_poll(&board, now, out, sizeof out);
            ++handshake_polls;
        }
        ++phases[board.phase];
    }
    printf("{\"inputs\": %lu, \"frames\": %lu, \"errors\": %lu, \"ignored\": %lu, \"ticks\": %lu, "
           "\"handshake_polls\": %lu, \"phases\": [%d, %d, %d, %d, %d]}\n",
           iters, frames, (unsigned long)board.errors, (unsigned long)board.ignored, ticks, handshake_polls,
           phases[0], phases[1], phases[2], phases[3], phases[4]);
    return 0;
}
