/*
 * gat_f32.c - the receiver's half of one edge-aware attention layer, float.
 *
 * Mirrors trainer/actor.py EdgeGAT.receive for one robot: neighbour rows are padded to k_max and
 * masked; a robot with no neighbour gets h = elu(m_own).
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

void nn_gat_receive_f32(const nn_gat_f32_params *p, const float *m_own, const float *m_nbr,
                        const float *edge, const uint8_t *mask, int k_max, float *h,
                        float *q_buf, float *score_buf)
{
    const int H = p->hidden;
    int j, c;
    /* the receiver's own score term is the same for every neighbour: once */
    const float s_dst = dot_f32(p->a_dst, m_own, H);
    for (j = 0; j < k_max; ++j) {
        float *q = q_buf + (long)j * H;
        float s;
        if (!mask[j]) {
            score_buf[j] = 0.0f;
            continue;
        }
        nn_dense_f32(p->u, 0, H, p->edge_dim, edge + (long)j * p->edge_dim, q);
        s = s_dst + dot_f32(p->a_src, m_nbr + (long)j * H, H) + dot_f32(p->a_edge, q, H);
        score_buf[j] = s >= 0.0f ? s : NN_LEAKY_SLOPE_F32 * s; /* leaky_relu */
    }
    nn_softmax_masked_f32(score_buf, mask, k_max);
    for (c = 0; c < H; ++c) {
        float acc = m_own[c];
        for (j = 0; j < k_max; ++j) {
            if (mask[j]) {
                acc += score_buf[j] * (m_nbr[(long)j * H + c] + q_buf[(long)j * H + c]);
            }
        }
        h[c] = acc;
    }
    nn_elu_f32(h, H);
}
