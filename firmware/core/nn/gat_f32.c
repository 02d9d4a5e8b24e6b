/*
 * gat_f32.c - the receiver's half of one edge-aware attention layer, float.
 *
 * Mirrors trainer/actor.py EdgeGAT.receive for one robot, in its folded form: the edge
 * projection U is applied once, to the attention-weighted mean edge (sum_j a_j U e_j =
 * U sum_j a_j e_j), and the score's edge term is u_a . e_j with u_a = U^T a_edge folded at export.
 * Neighbour rows are padded to k_max and masked; a robot with no neighbour gets h = elu(m_own).
 */
#include "nn.h"

static float dot_f32(const float *a, const float *b, int n)
{
    int i;
    float acc = 0.0f;
    for (i = 0; i < n; ++i) {
        acc += a[i] * b[i];
    }
    return acc;
}

void nn_gat_receive_f32(const nn_gat_f32_params *p, const float *m_own, const float *const *m_nbr,
                        const float *edge, const uint8_t *mask, int k_max, float *h,
                        float *ebar, float *score_buf)
{
    const int H = p->hidden, E = p->edge_dim;
    int j, c;
    /* the receiver's own score term is the same for every neighbour: once */
    const float s_dst = dot_f32(p->a_dst, m_own, H);
    for (j = 0; j < k_max; ++j) {
        float s;
        if (!mask[j]) {
            score_buf[j] = 0.0f;
            continue;
        }
        s = s_dst + dot_f32(p->a_src, m_nbr[j], H) + dot_f32(p->u_a, edge + (long)j * E, E);
        score_buf[j] = s >= 0.0f ? s : NN_LEAKY_SLOPE_F32 * s; /* leaky_relu */
    }
    nn_softmax_masked_f32(score_buf, mask, k_max);
    for (c = 0; c < E; ++c) {
        ebar[c] = 0.0f;
    }
    nn_weighted_sum_f32(score_buf, mask, k_max, edge, E, ebar);
    nn_dense_f32(p->u, 0, H, E, ebar, h); /* U ebar */
    for (c = 0; c < H; ++c) {
        h[c] += m_own[c];
    }
    nn_weighted_rows_f32(score_buf, mask, k_max, m_nbr, H, h);
    nn_elu_f32(h, H);
}

void nn_weighted_sum_f32(const float *alpha, const uint8_t *mask, int k, const float *rows, int n, float *acc)
{
    int j, c;
    for (j = 0; j < k; ++j) {
        if (mask[j]) {
            for (c = 0; c < n; ++c) {
                acc[c] += alpha[j] * rows[(long)j * n + c];
            }
        }
    }
}

void nn_weighted_rows_f32(const float *alpha, const uint8_t *mask, int k, const float *const *rows, int n,
                          float *acc)
{
    int j, c;
    for (j = 0; j < k; ++j) {
        if (mask[j]) {
            for (c = 0; c < n; ++c) {
                acc[c] += alpha[j] * rows[j][c];
            }
        }
    }
}
