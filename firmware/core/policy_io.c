/*
 * policy_io.c - the scheme's side of board.c's door (policy.h): float features into the policy's
 * element type, the action out as float, own messages onto the wire and neighbours' off it.
 * Only this file and policy.c depend on POLICY_SCHEME; it needs no weights, so a host build whose
 * stages are supplied by the host process (ports/host/policy_callback.c) links it too.
 */
#include <string.h>

#include "obs.h"
#include "policy.h"

#if POLICY_SCHEME == POLICY_SCHEME_INT8
/* On the wire an int8 board's message is B8: its int16 Q(msg_frac) vector shifted right by the
 * fewest bits s that bring every element into int8 (rounded half away from zero), sent with frac =
 * msg_frac - s; a receiver shifts it back left (spec/protocol.py MSG_ENC_B8).  Half the bytes of
 * int16, and about 1/127 of the largest element's precision, which the attention averages out. */
#define MSG_ENC PROTO_MSG_ENC_B8
static const uint8_t msg_frac[2] = {POLICY_Q_MSG0, POLICY_Q_MSG1};

/* round(v / 2^s), half away from zero */
static int32_t shift_round(int32_t v, int s)
{
    const int32_t half = s > 0 ? (int32_t)1 << (s - 1) : 0;
    return v >= 0 ? (v + half) >> s : -((-v + half) >> s);
}
#else
#define MSG_ENC PROTO_MSG_ENC_F32
static const uint8_t msg_frac[2] = {0, 0};
#endif

void policy_node_in(const float x[POLICY_NODE_DIM], policy_feat_t node[POLICY_NODE_DIM])
{
#if POLICY_SCHEME == POLICY_SCHEME_INT8
    obs_quantize(x, POLICY_NODE_DIM, POLICY_Q_NODE, node);
#else
    memcpy(node, x, sizeof(float) * POLICY_NODE_DIM);
#endif
}

void policy_edge_row_in(const float x[POLICY_EDGE_DIM], policy_edge_t row[POLICY_EDGE_DIM])
{
#if POLICY_SCHEME == POLICY_SCHEME_INT8
    obs_quantize_edge(x, POLICY_EDGE_DIM, POLICY_Q_EDGE, row);
#else
    memcpy(row, x, sizeof(float) * POLICY_EDGE_DIM);
#endif
}

void policy_edge_age_in(float age, policy_edge_t row[POLICY_EDGE_DIM])
{
#if POLICY_SCHEME == POLICY_SCHEME_INT8
    obs_quantize_edge(&age, 1, POLICY_Q_EDGE, row + POLICY_EDGE_MSG_AGE_OFFSET);
#else
    row[POLICY_EDGE_MSG_AGE_OFFSET] = age;
#endif
}

void policy_action_out(const policy_act_t action[POLICY_ACT_DIM], float out[POLICY_ACT_DIM])
{
    int i;
    for (i = 0; i < POLICY_ACT_DIM; ++i) {
#if POLICY_SCHEME == POLICY_SCHEME_INT8
        out[i] = (float)action[i] / 32768.0f; /* Q15 */
#else
        out[i] = action[i];
#endif
    }
}

void policy_msg_out(int layer, const policy_msg_t *m, proto_msg_t *msg)
{
    int i;
#if POLICY_SCHEME == POLICY_SCHEME_INT8
    int32_t most = 0;
    int s = 0;
    for (i = 0; i < POLICY_HIDDEN; ++i) {
        const int32_t a = m[i] < 0 ? -(int32_t)m[i] : m[i];
        most = a > most ? a : most;
    }
    /* the wire's frac is unsigned: a vector whose largest element needs a shift past msg_frac (it
     * is then within one step of int16's end) is clipped to +-127 instead */
    while (s < msg_frac[layer != 0] && shift_round(most, s) > 127) {
        ++s;
    }
    msg->frac = (uint8_t)(msg_frac[layer != 0] - s);
    for (i = 0; i < POLICY_HIDDEN; ++i) {
        const int32_t q = shift_round(m[i], s);
        msg->m.q[i] = (int16_t)(q > 127 ? 127 : q < -127 ? -127 : q);
    }
#else
    msg->frac = msg_frac[layer != 0];
    for (i = 0; i < POLICY_HIDDEN; ++i) {
        msg->m.f[i] = m[i];
    }
#endif
    msg->encoding = MSG_ENC;
    msg->count = POLICY_HIDDEN;
}

int policy_msg_in(int layer, const proto_msg_t *msg, policy_msg_t *m)
{
    int i;
#if POLICY_SCHEME == POLICY_SCHEME_INT8
    int s;
    if (msg->encoding != MSG_ENC || msg->count != POLICY_HIDDEN || msg->frac > msg_frac[layer != 0]) {
        return PROTO_E_MODEL;
    }
    s = msg_frac[layer != 0] - msg->frac;
    for (i = 0; i < POLICY_HIDDEN; ++i) {
        const int32_t v = (int32_t)msg->m.q[i] * ((int32_t)1 << s); /* |q| <= 128, s <= msg_frac */
        m[i] = (int16_t)(v > 32767 ? 32767 : v < -32768 ? -32768 : v);
    }
#else
    if (msg->encoding != MSG_ENC || msg->count != POLICY_HIDDEN || msg->frac != msg_frac[layer != 0]) {
        return PROTO_E_MODEL;
    }
    for (i = 0; i < POLICY_HIDDEN; ++i) {
        m[i] = msg->m.f[i];
    }
#endif
    return PROTO_E_OK;
}
