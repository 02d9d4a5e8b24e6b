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
#define MSG_ENC PROTO_MSG_ENC_Q16
static const uint8_t msg_frac[2] = {POLICY_Q_MSG0, POLICY_Q_MSG1};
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
    msg->encoding = MSG_ENC;
    msg->frac = msg_frac[layer != 0];
    msg->count = POLICY_HIDDEN;
    for (i = 0; i < POLICY_HIDDEN; ++i) {
#if POLICY_SCHEME == POLICY_SCHEME_INT8
        msg->m.q[i] = m[i];
#else
        msg->m.f[i] = m[i];
#endif
    }
}

int policy_msg_in(int layer, const proto_msg_t *msg, policy_msg_t *m)
{
    int i;
    if (msg->encoding != MSG_ENC || msg->count != POLICY_HIDDEN || msg->frac != msg_frac[layer != 0]) {
        return PROTO_E_MODEL;
    }
    for (i = 0; i < POLICY_HIDDEN; ++i) {
#if POLICY_SCHEME == POLICY_SCHEME_INT8
        m[i] = msg->m.q[i];
#else
        m[i] = msg->m.f[i];
#endif
    }
    return PROTO_E_OK;
}
