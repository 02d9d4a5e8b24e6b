/*
 * policy.c - the three exchange stages of the per-board step, wired to the generated weights.
 *
 * This file is hand-written and the same for every model: policy_model.h says which scheme the
 * weights are in, and only that scheme's branch is compiled (an int8 build contains no float
 * arithmetic at all, which tests/test_export_codegen.py checks by compiling it with float
 * registers disabled).  Layer names follow trainer/actor.py: enc1, enc2, gat1 (msg = its w,
 * u, a_*), gat2, gru, head.
 */
#include "nn/nn.h"
#include "policy.h"

#define H POLICY_HIDDEN
#define K POLICY_K_MAX

#if POLICY_SCHEME == POLICY_SCHEME_F32

static const nn_gat_f32_params gat1 = {H, POLICY_EDGE_DIM, policy_gat1_u_w, policy_gat1_a_dst,
                                       policy_gat1_a_src, policy_gat1_u_a};
static const nn_gat_f32_params gat2 = {H, POLICY_EDGE_DIM, policy_gat2_u_w, policy_gat2_a_dst,
                                       policy_gat2_a_src, policy_gat2_u_a};
static const nn_gru_f32_params gru = {H, H, policy_gru_ih_w, policy_gru_hh_w, policy_gru_ih_b,
                                      policy_gru_hh_b};

void policy_stage_a(const policy_feat_t node[POLICY_NODE_DIM], policy_msg_t m0[POLICY_MSG0_LEN],
                    policy_work_t *work)
{
    nn_dense_f32(policy_enc1_w, policy_enc1_b, H, POLICY_NODE_DIM, node, work->h_a);
    nn_elu_f32(work->h_a, H);
    nn_dense_f32(policy_enc2_w, policy_enc2_b, H, H, work->h_a, work->h_b);
    nn_elu_f32(work->h_b, H);
    nn_dense_f32(policy_gat1_msg_w, policy_gat1_msg_b, H, H, work->h_b, m0);
}

void policy_stage_b(const policy_msg_t m0_own[POLICY_MSG0_LEN],
                    const policy_msg_t *const m0_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_msg_t m1[POLICY_MSG1_LEN],
                    policy_work_t *work)
{
    nn_gat_receive_f32(&gat1, m0_own, m0_nbr, edge, mask, K, work->h_a, work->ebar, work->score);
    nn_dense_f32(policy_gat2_msg_w, policy_gat2_msg_b, H, H, work->h_a, m1);
}

void policy_stage_c(const policy_msg_t m1_own[POLICY_MSG1_LEN],
                    const policy_msg_t *const m1_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_state_t h[POLICY_HIDDEN],
                    policy_act_t action[POLICY_ACT_DIM], policy_work_t *work)
{
    int i;
    nn_gat_receive_f32(&gat2, m1_own, m1_nbr, edge, mask, K, work->h_a, work->ebar, work->score);
    nn_gru_f32(&gru, work->h_a, h, work->h_b);
    nn_dense_f32(policy_head_w, policy_head_b, POLICY_ACT_DIM, H, h, action);
    for (i = 0; i < POLICY_ACT_DIM; ++i) {
        action[i] = nn_tanh_f32(action[i]); /* a = tanh(mu): the deterministic policy */
    }
}

#elif POLICY_SCHEME == POLICY_SCHEME_W8A32

static const nn_gat_w8a32_params gat1 = {H, POLICY_EDGE_DIM, policy_gat1_u_w, policy_gat1_u_scale,
                                         policy_gat1_a_dst, policy_gat1_a_src, policy_gat1_u_a,
                                         policy_gat1_a_scale};
static const nn_gat_w8a32_params gat2 = {H, POLICY_EDGE_DIM, policy_gat2_u_w, policy_gat2_u_scale,
                                         policy_gat2_a_dst, policy_gat2_a_src, policy_gat2_u_a,
                                         policy_gat2_a_scale};
static const nn_gru_w8a32_params gru = {H, H, policy_gru_ih_w, policy_gru_hh_w, policy_gru_ih_scale,
                                        policy_gru_hh_scale, policy_gru_ih_b, policy_gru_hh_b};

void policy_stage_a(const policy_feat_t node[POLICY_NODE_DIM], policy_msg_t m0[POLICY_MSG0_LEN],
                    policy_work_t *work)
{
    nn_dense_w8a32(policy_enc1_w, policy_enc1_scale, policy_enc1_b, H, POLICY_NODE_DIM, node, work->h_a);
    nn_elu_f32(work->h_a, H);
    nn_dense_w8a32(policy_enc2_w, policy_enc2_scale, policy_enc2_b, H, H, work->h_a, work->h_b);
    nn_elu_f32(work->h_b, H);
    nn_dense_w8a32(policy_gat1_msg_w, policy_gat1_msg_scale, policy_gat1_msg_b, H, H, work->h_b, m0);
}

void policy_stage_b(const policy_msg_t m0_own[POLICY_MSG0_LEN],
                    const policy_msg_t *const m0_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_msg_t m1[POLICY_MSG1_LEN],
                    policy_work_t *work)
{
    nn_gat_receive_w8a32(&gat1, m0_own, m0_nbr, edge, mask, K, work->h_a, work->ebar, work->score);
    nn_dense_w8a32(policy_gat2_msg_w, policy_gat2_msg_scale, policy_gat2_msg_b, H, H, work->h_a, m1);
}

void policy_stage_c(const policy_msg_t m1_own[POLICY_MSG1_LEN],
                    const policy_msg_t *const m1_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_state_t h[POLICY_HIDDEN],
                    policy_act_t action[POLICY_ACT_DIM], policy_work_t *work)
{
    int i;
    nn_gat_receive_w8a32(&gat2, m1_own, m1_nbr, edge, mask, K, work->h_a, work->ebar, work->score);
    nn_gru_w8a32(&gru, work->h_a, h, work->h_b);
    nn_dense_w8a32(policy_head_w, policy_head_scale, policy_head_b, POLICY_ACT_DIM, H, h, action);
    for (i = 0; i < POLICY_ACT_DIM; ++i) {
        action[i] = nn_tanh_f32(action[i]);
    }
}

#elif POLICY_SCHEME == POLICY_SCHEME_INT8

#include "nn/nn_fixed.h"

#if POLICY_ACT_BITS != 16
#error "the int8 kernels store activations as int16 (POLICY_ACT_BITS 16)"
#endif
#if POLICY_K_MAX > NN_GAT_K_MAX
#error "nn_gat_receive_int8 takes at most NN_GAT_K_MAX neighbours (nn.h)"
#endif

static const nn_gat_int8_params gat1 = {
    H, POLICY_EDGE_DIM, policy_gat1_u_w, policy_gat1_u_mult, policy_gat1_u_shift,
    policy_gat1_a_dst, policy_gat1_a_src, policy_gat1_u_a, policy_gat1_a_mult,
    policy_gat1_a_shift, POLICY_Q_MSG0, POLICY_Q_SCORE1, POLICY_Q_GAT1};
static const nn_gat_int8_params gat2 = {
    H, POLICY_EDGE_DIM, policy_gat2_u_w, policy_gat2_u_mult, policy_gat2_u_shift,
    policy_gat2_a_dst, policy_gat2_a_src, policy_gat2_u_a, policy_gat2_a_mult,
    policy_gat2_a_shift, POLICY_Q_MSG1, POLICY_Q_SCORE2, POLICY_Q_GAT2};
static const nn_gru_int8_params gru = {
    H, H, policy_gru_ih_w, policy_gru_hh_w, policy_gru_ih_b, policy_gru_hh_b, policy_gru_ih_mult,
    policy_gru_hh_mult, policy_gru_ih_shift, policy_gru_hh_shift,
    {POLICY_Q_GATE_R, POLICY_Q_GATE_Z, POLICY_Q_GATE_N}};

/* elu of int32 pre-activations (Q frac) into stored int16 activations of the same format */
static void elu_store(const int32_t *pre, int16_t *out, int n, int frac)
{
    int i;
    for (i = 0; i < n; ++i) {
        out[i] = nn_sat16(nn_elu_q_inline(pre[i], frac));
    }
}

static void store(const int32_t *pre, int16_t *out, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        out[i] = nn_sat16(pre[i]);
    }
}

void policy_stage_a(const policy_feat_t node[POLICY_NODE_DIM], policy_msg_t m0[POLICY_MSG0_LEN],
                    policy_work_t *work)
{
    nn_dense_int8(policy_enc1_w, policy_enc1_b, policy_enc1_mult, policy_enc1_shift, H,
                  POLICY_NODE_DIM, node, work->acc);
    elu_store(work->acc, work->h_a, H, POLICY_Q_ENC1);
    nn_dense_int8(policy_enc2_w, policy_enc2_b, policy_enc2_mult, policy_enc2_shift, H, H, work->h_a,
                  work->acc);
    elu_store(work->acc, work->h_b, H, POLICY_Q_ENC2);
    nn_dense_int8(policy_gat1_msg_w, policy_gat1_msg_b, policy_gat1_msg_mult, policy_gat1_msg_shift,
                  H, H, work->h_b, work->acc);
    store(work->acc, m0, H);
}

void policy_stage_b(const policy_msg_t m0_own[POLICY_MSG0_LEN],
                    const policy_msg_t *const m0_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_msg_t m1[POLICY_MSG1_LEN],
                    policy_work_t *work)
{
    nn_gat_receive_int8(&gat1, m0_own, m0_nbr, edge, mask, K, work->h_a, work->ebar, work->score);
    nn_dense_int8(policy_gat2_msg_w, policy_gat2_msg_b, policy_gat2_msg_mult, policy_gat2_msg_shift,
                  H, H, work->h_a, work->acc);
    store(work->acc, m1, H);
}

void policy_stage_c(const policy_msg_t m1_own[POLICY_MSG1_LEN],
                    const policy_msg_t *const m1_nbr[POLICY_K_MAX],
                    const policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM],
                    const uint8_t mask[POLICY_K_MAX], policy_state_t h[POLICY_HIDDEN],
                    policy_act_t action[POLICY_ACT_DIM], policy_work_t *work)
{
    int i;
    nn_gat_receive_int8(&gat2, m1_own, m1_nbr, edge, mask, K, work->h_a, work->ebar, work->score);
    nn_gru_int8(&gru, work->h_a, h, work->h_b);
    nn_dense_int8(policy_head_w, policy_head_b, policy_head_mult, policy_head_shift, POLICY_ACT_DIM,
                  H, h, work->acc);
    for (i = 0; i < POLICY_ACT_DIM; ++i) {
        action[i] = nn_sat16(nn_tanh_q15(work->acc[i], POLICY_Q_MU)); /* Q15 */
    }
}

#endif
