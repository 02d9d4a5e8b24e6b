/*
 * board.c - the control-tick state machine (board.h).  The order of work inside a tick is
 * trainer/actor.py's: node features -> stage a -> exchange m0 -> edges -> stage b -> exchange
 * m1 -> stage c.  The one implementation of it: every runtime backend runs this file (native
 * stages, or stages the host supplies), and no line here depends on the quantization scheme;
 * policy.h's door converts features, actions and messages.
 */
#include "board.h"

#include <string.h>

#define H POLICY_HIDDEN
#define K POLICY_K_MAX

void board_init(board_t *b, uint32_t board_id, uint32_t layer_timeout_ms)
{
    memset(b, 0, sizeof *b);
    b->phase = BOARD_NO_EPISODE;
    b->board_id = board_id;
    b->layer_timeout_ms = layer_timeout_ms;
}

static size_t emit(const proto_frame_t *f, uint8_t *out, size_t cap)
{
    proto_status_t st;
    size_t n = 0;
    return proto_encode(f, out, cap, &n, &st) == PROTO_E_OK ? n : 0;
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    return (c >= 'a' && c <= 'f') ? c - 'a' + 10 : 0;
}

size_t board_hello(const board_t *b, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    int i;
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_HELLO;
    f.u.hello.board_id = b->board_id;
    f.u.hello.fw_version = BOARD_FW_VERSION;
    f.u.hello.contract_version = POLICY_CONTRACT_VERSION;
    for (i = 0; i < PROTO_MODEL_HASH_BYTES; ++i) {
        f.u.hello.model_hash[i] =
            (uint8_t)(hex_digit(policy_model_hash[2 * i]) << 4 | hex_digit(policy_model_hash[2 * i + 1]));
    }
    return emit(&f, out, cap);
}

static size_t error(board_t *b, int code, int about, unsigned field, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_ERROR;
    f.u.error.code = (uint8_t)code;
    f.u.error.about = (uint8_t)about;
    f.u.error.detail = (uint16_t)field;
    f.u.error.count = ++b->errors;
    return emit(&f, out, cap);
}

/* Own layer message as a NEIGHBOUR_MSG frame. */
static size_t send_msg(board_t *b, int layer, const policy_msg_t *m, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    proto_msg_t msg;
    proto_status_t st;
    memset(&msg, 0, sizeof msg);
    policy_msg_out(layer, m, &msg);
    memcpy(msg.z, b->episode.z, sizeof msg.z);
    memcpy(msg.v_body, b->vel_body, sizeof msg.v_body);
    msg.slot = b->episode.slot;
    f.type = PROTO_T_NEIGHBOUR_MSG;
    f.u.nbr_msg.tick = b->tick;
    f.u.nbr_msg.layer = (uint8_t)layer;
    f.u.nbr_msg.sender = b->episode.slot;
    f.u.nbr_msg.payload_len =
        (uint8_t)proto_msg_encode(layer, &msg, f.u.nbr_msg.payload, sizeof f.u.nbr_msg.payload, &st);
    return emit(&f, out, cap);
}

static int all_in(const uint8_t *have, int k)
{
    int r;
    for (r = 0; r < k; ++r) {
        if (!have[r]) {
            return 0;
        }
    }
    return 1;
}

static size_t finish_m1(board_t *b, uint8_t *out, size_t cap)
{
    uint8_t mask1[K];
    policy_act_t act[POLICY_ACT_DIM];
    proto_frame_t f;
    int r;
    for (r = 0; r < K; ++r) {
        mask1[r] = (uint8_t)(b->mask[r] && b->have1[r]); /* dropped from layer 1 if m1 is late */
    }
    policy_stage_c(b->m1_own, b->m1_nbr, b->edge, mask1, b->h, act, &b->work);
    policy_action_out(act, b->prev_action);
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_ACTION;
    f.u.action.tick = b->tick;
    f.u.action.u = b->prev_action[0];
    f.u.action.w = b->prev_action[1];
    b->phase = BOARD_WAIT_SENSE;
    return emit(&f, out, cap);
}

static size_t finish_m0(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    size_t n;
    obs_edges(b->vel_body, b->nbr, b->keep, b->k, b->msg0, b->have0, b->episode.d_row,
              b->episode.team_size, b->scratch, b->mask);
    policy_edges_in(b->scratch, b->edge);
    policy_stage_b(b->m0_own, b->m0_nbr, b->edge, b->mask, b->m1_own, &b->work);
    n = send_msg(b, 1, b->m1_own, out, cap);
    b->phase = BOARD_WAIT_M1;
    b->deadline_ms = now_ms + b->layer_timeout_ms;
    if (all_in(b->have1, b->k)) {
        n += finish_m1(b, out + n, cap - n);
    }
    return n;
}

static size_t on_episode(board_t *b, const proto_episode_t *e, uint8_t *out, size_t cap)
{
    if (e->team_size > PROTO_TEAM_MAX) {
        return error(b, PROTO_E_RANGE, PROTO_T_EPISODE, PROTO_EPISODE_TEAM_SIZE_F, out, cap);
    }
    b->episode = *e;
    memset(b->h, 0, sizeof b->h);
    memset(b->prev_action, 0, sizeof b->prev_action);
    b->phase = BOARD_WAIT_SENSE;
    return 0;
}

static size_t on_sense(board_t *b, const proto_sense_t *s, uint32_t now_ms, uint8_t *out, size_t cap)
{
    float node[POLICY_NODE_DIM];
    int i;
    if (b->phase != BOARD_WAIT_SENSE) {
        return error(b, PROTO_E_ORDER, PROTO_T_SENSE, PROTO_SENSE_TICK_F, out, cap);
    }
    b->tick = s->tick;
    memcpy(b->vel_body, s->vel_body, sizeof b->vel_body);
    for (i = 0; i < s->n_nbr; ++i) {
        b->nbr[i].id = s->nbr[i].id;
        memcpy(b->nbr[i].rel_pos, s->nbr[i].rel_pos, sizeof b->nbr[i].rel_pos);
        b->nbr[i].rel_heading = s->nbr[i].rel_heading;
    }
    b->k = obs_keep_nearest(b->nbr, s->n_nbr, b->keep);
    memset(b->have0, 0, sizeof b->have0);
    memset(b->have1, 0, sizeof b->have1);
    memset(b->m0_nbr, 0, sizeof b->m0_nbr);
    memset(b->m1_nbr, 0, sizeof b->m1_nbr);
    obs_node(b->vel_body, b->prev_action, b->episode.z, b->episode.slot, b->nbr, b->keep, b->k, node);
    policy_node_in(node, b->node);
    policy_stage_a(b->node, b->m0_own, &b->work);
    b->phase = BOARD_WAIT_M0;
    b->deadline_ms = now_ms + b->layer_timeout_ms;
    i = (int)send_msg(b, 0, b->m0_own, out, cap);
    if (b->k == 0) {
        return (size_t)i + finish_m0(b, now_ms, out + i, cap - (size_t)i);
    }
    return (size_t)i;
}

static size_t on_message(board_t *b, const proto_nbr_msg_t *m, uint32_t now_ms, uint8_t *out, size_t cap)
{
    proto_msg_t msg;
    proto_status_t st;
    int r, layer = m->layer;
    int want = b->phase == BOARD_WAIT_M0 || (b->phase == BOARD_WAIT_M1 && layer == 1);
    if (!want || m->tick != b->tick) {
        return error(b, PROTO_E_ORDER, PROTO_T_NEIGHBOUR_MSG, PROTO_NEIGHBOUR_MSG_TICK_F, out, cap);
    }
    for (r = 0; r < b->k && b->nbr[b->keep[r]].id != m->sender; ++r) {
    }
    if (r == b->k || (layer == 0 ? b->have0[r] : b->have1[r])) {
        ++b->ignored;
        return 0;
    }
    if (proto_msg_decode(layer, m->payload, m->payload_len, &msg, &st) != PROTO_E_OK) {
        return error(b, st.code, PROTO_T_NEIGHBOUR_MSG, PROTO_NEIGHBOUR_MSG_R_BYTE_F, out, cap);
    }
    if (policy_msg_in(layer, &msg, (layer == 0 ? b->m0_nbr : b->m1_nbr) + r * H) != PROTO_E_OK) {
        return error(b, PROTO_E_MODEL, PROTO_T_NEIGHBOUR_MSG, PROTO_NEIGHBOUR_MSG_R_BYTE_F, out, cap);
    }
    if (layer == 1) {
        b->have1[r] = 1;
        return (b->phase == BOARD_WAIT_M1 && all_in(b->have1, b->k)) ? finish_m1(b, out, cap) : 0;
    }
    memcpy(b->msg0[r].z, msg.z, sizeof msg.z);
    memcpy(b->msg0[r].v_body, msg.v_body, sizeof msg.v_body);
    b->msg0[r].slot = msg.slot;
    b->have0[r] = 1;
    return all_in(b->have0, b->k) ? finish_m0(b, now_ms, out, cap) : 0;
}

size_t board_on_frame(board_t *b, const uint8_t *wire, size_t len, uint32_t now_ms, uint8_t *out,
                      size_t cap)
{
    proto_frame_t f;
    proto_status_t st;
    if (proto_decode(wire, len, &f, &st) != PROTO_E_OK) {
        return error(b, st.code, st.frame, st.field, out, cap);
    }
    if (f.type == PROTO_T_EPISODE) {
        return on_episode(b, &f.u.episode, out, cap);
    }
    if (f.type == PROTO_T_HELLO) { /* a host that missed the start-up HELLO asks again, any phase */
        return board_hello(b, out, cap);
    }
    if (b->phase == BOARD_NO_EPISODE) {
        return error(b, PROTO_E_ORDER, f.type, PROTO_NO_FIELD, out, cap);
    }
    switch (f.type) {
    case PROTO_T_SENSE: return on_sense(b, &f.u.sense, now_ms, out, cap);
    case PROTO_T_NEIGHBOUR_MSG: return on_message(b, &f.u.nbr_msg, now_ms, out, cap);
    default: return error(b, PROTO_E_ORDER, f.type, PROTO_NO_FIELD, out, cap); /* a board's own frames */
    }
}

size_t board_reject(board_t *b, int code, int about, unsigned field, uint8_t *out, size_t cap)
{
    return error(b, code, about, field, out, cap);
}

size_t board_poll(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    /* wrap-safe: the signed difference, so a millisecond counter may roll over */
    if ((b->phase != BOARD_WAIT_M0 && b->phase != BOARD_WAIT_M1) || (int32_t)(now_ms - b->deadline_ms) < 0) {
        return 0;
    }
    return b->phase == BOARD_WAIT_M0 ? finish_m0(b, now_ms, out, cap) : finish_m1(b, out, cap);
}
