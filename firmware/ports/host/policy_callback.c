/*
 * policy_callback.c - policy stages supplied by the host process, for a host build of the board
 * core (board.c, obs.c, policy_io.c, protocol.c) whose network runs in Python: the runtime's onnx
 * and torch backends.  Everything but the three stage calls is the firmware's own code, so there
 * is one state machine, one decoder and one observation builder for every backend.
 *
 * Built against a float policy_model.h that holds the model's identity and dimensions but no
 * weights (toolchain/board_lib.py writes it).  The stage pointers are process-wide: the host
 * sets them once per library and tells its boards apart itself (each call is synchronous, inside
 * that board's board_on_frame or board_poll).
 */
#include <stddef.h>
#include <string.h>

#include "policy.h"

#if POLICY_SCHEME != POLICY_SCHEME_F32
#error "callback stages exchange float features and messages: build against an f32 policy_model.h"
#endif

typedef void (*policy_cb_a_t)(const float *node, float *m0);
typedef void (*policy_cb_b_t)(const float *m0_own, const float *m0_nbr, const float *edge,
                              const uint8_t *mask, float *m1);
typedef void (*policy_cb_c_t)(const float *m1_own, const float *m1_nbr, const float *edge,
                              const uint8_t *mask, float *h, float *action);

static policy_cb_a_t cb_a;
static policy_cb_b_t cb_b;
static policy_cb_c_t cb_c;

const char policy_model_hash[] = POLICY_MODEL_HASH;

/* The host's network takes the padded [K_MAX][H] block the contract defines (absent rows zero):
 * gathered here from the board's row pointers, on the stack (a host build has RAM to spare). */
static void gather(const policy_msg_t *const rows[POLICY_K_MAX], const uint8_t mask[POLICY_K_MAX],
                   policy_msg_t block[POLICY_K_MAX * POLICY_HIDDEN])
{
    int j;
    memset(block, 0, sizeof(policy_msg_t) * POLICY_K_MAX * POLICY_HIDDEN);
    for (j = 0; j < POLICY_K_MAX; ++j) {
        if (mask[j]) {
            memcpy(block + j * POLICY_HIDDEN, rows[j], sizeof(policy_msg_t) * POLICY_HIDDEN);
        }
    }
}

void policy_callback_set(policy_cb_a_t a, policy_cb_b_t b, policy_cb_c_t c)
{
    cb_a = a;
    cb_b = b;
    cb_c = c;
}

void policy_stage_a(const policy_feat_t node[POLICY_NODE_DIM], policy_msg_t m0[POLICY_MSG0_LEN],
                    policy_work_t *work)
{
    (void)work;
    cb_a(node, m0);
}

void policy_stage_b(const policy_msg_t m0_own[POLICY_MSG0_LEN],
                    const policy_msg_t *const m0_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_msg_t m1[POLICY_MSG1_LEN],
                    policy_work_t *work)
{
    policy_msg_t block[POLICY_K_MAX * POLICY_HIDDEN];
    (void)work;
    gather(m0_nbr, mask, block);
    cb_b(m0_own, block, edge, mask, m1);
}

void policy_stage_c(const policy_msg_t m1_own[POLICY_MSG1_LEN],
                    const policy_msg_t *const m1_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_state_t h[POLICY_HIDDEN],
                    policy_act_t action[POLICY_ACT_DIM], policy_work_t *work)
{
    policy_msg_t block[POLICY_K_MAX * POLICY_HIDDEN];
    (void)work;
    gather(m1_nbr, mask, block);
    cb_c(m1_own, block, edge, mask, h, action);
}
