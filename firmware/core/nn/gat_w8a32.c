/*
 * gat_w8a32.c - the receiver's half of one edge-aware attention layer: int8 weights with float
 * scales (per output channel for U, one per attention row: a_dst, a_src, u_a), float activations.
 * The folded form of gat_f32.c.
 */
#include "nn.h"

static float dot_w8(const int8_t *a, float scale, const float *x, int n)
{
    int i;
    float acc = 0.0f;
    for (i = 0; i < n; ++i) {
        acc += (float)a[i] * x[i];
    }
    return scale * acc;
}

void nn_gat_receive_w8a32(const nn_gat_w8a32_params *p, const float *m_own, const float *const *m_nbr,
                          const float *edge, const uint8_t *mask, int k_max, float *h,
                          float *ebar, float *score_buf)
{
    const int H = p->hidden, E = p->edge_dim;
    int j, c;
    const float s_dst = dot_w8(p->a_dst, p->a_scale[0], m_own, H);
    for (j = 0; j < k_max; ++j) {
        float s;
        if (!mask[j]) {
            score_buf[j] = 0.0f;
            continue;
        }
        s = s_dst + dot_w8(p->a_src, p->a_scale[1], m_nbr[j], H)
            + dot_w8(p->u_a, p->a_scale[2], edge + (long)j * E, E);
        score_buf[j] = s >= 0.0f ? s : NN_LEAKY_SLOPE_F32 * s; /* leaky_relu */
    }
    nn_softmax_masked_f32(score_buf, mask, k_max);
    for (c = 0; c < E; ++c) {
        ebar[c] = 0.0f;
    }
    nn_weighted_sum_f32(score_buf, mask, k_max, edge, E, ebar);
    nn_dense_w8a32(p->u, p->u_scale, 0, H, E, ebar, h); /* U ebar */
    for (c = 0; c < H; ++c) {
        h[c] += m_own[c];
    }
    nn_weighted_rows_f32(score_buf, mask, k_max, m_nbr, H, h);
    nn_elu_f32(h, H);
}
