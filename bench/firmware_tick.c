/*
 * firmware_tick.c - bare-metal harness for bench/firmware.py (never flashed).
 *
 * One control tick is the three stage entry points of firmware/core/policy.h; the buffers are
 * static so that the emulator writes inputs and reads outputs by symbol, and each stage is one
 * argument-less call, the emulator's unit of counting.
 */
#include "policy.h"
#include "safety.h"

policy_feat_t bench_node[POLICY_NODE_DIM];
policy_edge_t bench_edge[POLICY_K_MAX * POLICY_EDGE_DIM];
uint8_t bench_mask[POLICY_K_MAX];
policy_msg_t bench_m0[POLICY_MSG0_LEN];
policy_msg_t bench_m0_nbr[POLICY_K_MAX * POLICY_MSG0_LEN];
policy_msg_t bench_m1[POLICY_MSG1_LEN];
policy_msg_t bench_m1_nbr[POLICY_K_MAX * POLICY_MSG1_LEN];
policy_state_t bench_h[POLICY_HIDDEN];
policy_act_t bench_action[POLICY_ACT_DIM];
static policy_work_t bench_work;

/* the safety layer (firmware/core/safety.h) on a SENSE list: bench_cmd in, filtered in place */
obs_nbr_t bench_nbr[PROTO_SENSE_MAX_NBR];
int32_t bench_n_nbr;
float bench_cmd[2];

void bench_safety(void);
void bench_safety(void) { (void)safety_filter(bench_nbr, (int)bench_n_nbr, bench_cmd); }

void bench_stage_a(void);
void bench_stage_b(void);
void bench_stage_c(void);

void bench_stage_a(void) { policy_stage_a(bench_node, bench_m0, &bench_work); }

/* the stages read neighbour rows through pointers (a board points them into its cache) */
static void rows_of(const policy_msg_t *block, int len, const policy_msg_t *rows[POLICY_K_MAX])
{
    int j;
    for (j = 0; j < POLICY_K_MAX; ++j) {
        rows[j] = block + j * len;
    }
}

void bench_stage_b(void)
{
    const policy_msg_t *rows[POLICY_K_MAX];
    rows_of(bench_m0_nbr, POLICY_MSG0_LEN, rows);
    policy_stage_b(bench_m0, rows, bench_edge, bench_mask, bench_m1, &bench_work);
}

void bench_stage_c(void)
{
    const policy_msg_t *rows[POLICY_K_MAX];
    rows_of(bench_m1_nbr, POLICY_MSG1_LEN, rows);
    policy_stage_c(bench_m1, rows, bench_edge, bench_mask, bench_h, bench_action, &bench_work);
}
