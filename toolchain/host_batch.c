/*
 * host_batch.c - host-only harness for verify and the tests (never built for a board).
 *
 * Runs the firmware's stage entry points for b boards in a row, so that Python pays one ctypes
 * call per stage and tick instead of one per robot.  Each board gets exactly the call a real
 * board makes; the loop is the only thing added.
 */
#include "policy.h"

const char *host_scheme(void) { return POLICY_SCHEME_NAME; }
int host_hidden(void) { return POLICY_HIDDEN; }
int host_k_max(void) { return POLICY_K_MAX; }
int host_work_bytes(void) { return (int)sizeof(policy_work_t); }
const char *host_model_hash(void) { return policy_model_hash; }

/* board i's row pointers into the padded [b][K_MAX][len] block the caller passes */
static void rows_of(const policy_msg_t *block, int len, const policy_msg_t *rows[POLICY_K_MAX])
{
    int j;
    for (j = 0; j < POLICY_K_MAX; ++j) {
        rows[j] = block + (long)j * len;
    }
}

void host_stage_a(int b, const policy_feat_t *node, policy_msg_t *m0)
{
    policy_work_t work;
    int i;
    for (i = 0; i < b; ++i) {
        policy_stage_a(node + (long)i * POLICY_NODE_DIM, m0 + (long)i * POLICY_MSG0_LEN, &work);
    }
}

void host_stage_b(int b, const policy_msg_t *m0_own, const policy_msg_t *m0_nbr,
                  const policy_edge_t *edge, const uint8_t *mask, policy_msg_t *m1)
{
    policy_work_t work;
    const policy_msg_t *rows[POLICY_K_MAX];
    int i;
    for (i = 0; i < b; ++i) {
        rows_of(m0_nbr + (long)i * POLICY_K_MAX * POLICY_MSG0_LEN, POLICY_MSG0_LEN, rows);
        policy_stage_b(m0_own + (long)i * POLICY_MSG0_LEN, rows,
                       edge + (long)i * POLICY_K_MAX * POLICY_EDGE_DIM, mask + (long)i * POLICY_K_MAX,
                       m1 + (long)i * POLICY_MSG1_LEN, &work);
    }
}

void host_stage_c(int b, const policy_msg_t *m1_own, const policy_msg_t *m1_nbr,
                  const policy_edge_t *edge, const uint8_t *mask, policy_state_t *h,
                  policy_act_t *action)
{
    policy_work_t work;
    const policy_msg_t *rows[POLICY_K_MAX];
    int i;
    for (i = 0; i < b; ++i) {
        rows_of(m1_nbr + (long)i * POLICY_K_MAX * POLICY_MSG1_LEN, POLICY_MSG1_LEN, rows);
        policy_stage_c(m1_own + (long)i * POLICY_MSG1_LEN, rows,
                       edge + (long)i * POLICY_K_MAX * POLICY_EDGE_DIM, mask + (long)i * POLICY_K_MAX,
                       h + (long)i * POLICY_HIDDEN, action + (long)i * POLICY_ACT_DIM, &work);
    }
}
