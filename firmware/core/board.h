/*
 * board.h - one board's control tick as a state machine over protocol frames.
 *
 *   NO_EPISODE --EPISODE--> WAIT_SENSE --SENSE--> (node features, stage a, send m0) WAIT_M0
 *   WAIT_M0 --every kept neighbour's m0, or the deadline--> (edges, stage b, send m1) WAIT_M1
 *   WAIT_M1 --every m1, or the deadline--> (stage c, send ACTION) WAIT_SENSE
 * A neighbour whose message has not arrived by the deadline is dropped from that layer (mask 0),
 * never waited on.  A layer-1 message that arrives while this board still waits for m0 is kept
 * for later (its sender was faster).  Robot ids are slots: a SENSE id, a message's sender and
 * own slot name the same robots.  Bad frames and valid frames out of order are answered with an
 * ERROR frame and counted, never acted on; messages from robots this board did not keep (beyond
 * K_MAX, or unsensed: a radio hears everyone) are ignored and counted apart.  A HELLO received
 * (any field values) is answered with this board's HELLO, in any phase.
 *
 * Everything lives in the caller's board_t (no static state, no malloc); the output of each call
 * is wire bytes (COBS frames, 0x00-delimited) written to the caller's buffer.
 */
#ifndef BOARD_H
#define BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "obs.h"
#include "policy.h"
#include "protocol.h"

#define BOARD_FW_VERSION 0x000100UL /* 0.1.0: major << 16 | minor << 8 | patch */
/* the most wire bytes one call can emit: m0, m1, ACTION (no neighbours), or one ERROR */
#define BOARD_OUT_MAX (3 * PROTO_WIRE_MAX)

typedef enum { BOARD_NO_EPISODE, BOARD_WAIT_SENSE, BOARD_WAIT_M0, BOARD_WAIT_M1 } board_phase_t;

typedef struct {
    board_phase_t phase;
    uint32_t board_id;
    uint32_t layer_timeout_ms; /* how long one layer waits for neighbours */
    uint32_t deadline_ms;
    uint32_t errors;  /* ERROR frames sent */
    uint32_t ignored; /* messages from robots not kept this tick, or repeated */
    uint32_t tick;
    proto_episode_t episode;
    float vel_body[2];
    float prev_action[2];
    obs_nbr_t nbr[PROTO_SENSE_MAX_COUNT];
    uint8_t keep[POLICY_K_MAX];
    int k;
    obs_msg0_t msg0[POLICY_K_MAX];
    uint8_t have0[POLICY_K_MAX], have1[POLICY_K_MAX];
    uint8_t mask[POLICY_K_MAX]; /* stage b: kept, m0 arrived, sender in the team */
    policy_feat_t node[POLICY_NODE_DIM];
    policy_feat_t edge[POLICY_K_MAX * POLICY_EDGE_DIM];
    float scratch[POLICY_K_MAX * POLICY_EDGE_DIM]; /* float features before int8 quantization */
    policy_msg_t m0_own[POLICY_MSG0_LEN], m1_own[POLICY_MSG1_LEN];
    policy_msg_t m0_nbr[POLICY_K_MAX * POLICY_MSG0_LEN], m1_nbr[POLICY_K_MAX * POLICY_MSG1_LEN];
    policy_state_t h[POLICY_HIDDEN];
    policy_work_t work;
} board_t;

void board_init(board_t *b, uint32_t board_id, uint32_t layer_timeout_ms);

/* The HELLO frame (board id, firmware version, model hash, contract version) as wire bytes. */
size_t board_hello(const board_t *b, uint8_t *out, size_t cap);

/* One received frame (its COBS bytes, delimiter optional) at time now_ms; returns the bytes
 * written to out (cap >= BOARD_OUT_MAX). */
size_t board_on_frame(board_t *b, const uint8_t *wire, size_t len, uint32_t now_ms, uint8_t *out,
                      size_t cap);

/* An ERROR frame (code, about = frame type or 0, field or PROTO_NO_FIELD) for something the port
 * rejected itself (a frame dropped by proto_rx_push for its size), counted like the board's own. */
size_t board_reject(board_t *b, int code, int about, unsigned field, uint8_t *out, size_t cap);

/* Call often: past the deadline, a waiting layer goes on without the missing neighbours. */
size_t board_poll(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap);

#endif /* BOARD_H */
