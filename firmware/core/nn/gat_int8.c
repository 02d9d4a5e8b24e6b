/*
 * gat_int8.c - the receiver's half of one edge-aware attention layer in integers.
 *
 * Formats: messages and U e share Q msg_frac (so m_j + q_j is a plain int32 add), scores are
 * Q score_frac, attention weights Q15, the elu input/output Q out_frac.  The three score dot
 * products carry different weight scales, so each is requantized into the score format on its
 * own before they are added; the exporter bounds each below 2^29 so the sum cannot overflow.
 */
#include "nn.h"
#include "nn_fixed.h"

static int32_t dot_q(const int8_t *a, const int16_t *x, int n)
{
    int i;
    int32_t acc = 0;
    for (i = 0; i < n; ++i) {
        acc += (int32_t)a[i] * x[i];
    }
    return acc;
}

void nn_gat_receive_int8(const nn_gat_int8_params *p, const int16_t *m_own, const int16_t *m_nbr,
                         const int16_t *edge, const uint8_t *mask, int k_max, int16_t *h,
                         int16_t *q_buf, int32_t *score_buf)
{
    const int H = p->hidden;
    int j, c;
    const int32_t s_dst = nn_requant(dot_q(p->a_dst, m_own, H), p->a_mult[0], p->a_shift[0]);
    for (j = 0; j < k_max; ++j) {
        int16_t *q = q_buf + (long)j * H;
        int32_t s;
        if (!mask[j]) {
            score_buf[j] = 0;
            continue;
        }
        for (c = 0; c < H; ++c) {
            /* U e_j straight into the message format, no bias */
            int32_t acc = dot_q(p->u + (long)c * p->edge_dim, edge + (long)j * p->edge_dim, p->edge_dim);
            q[c] = nn_sat16(nn_requant(acc, p->u_mult[c], p->u_shift[c]));
        }
        s = s_dst + nn_requant(dot_q(p->a_src, m_nbr + (long)j * H, H), p->a_mult[1], p->a_shift[1])
            + nn_requant(dot_q(p->a_edge, q, H), p->a_mult[2], p->a_shift[2]);
        score_buf[j] = nn_leaky_relu_q(s);
    }
    nn_softmax_masked_q15(score_buf, mask, k_max, p->score_frac, score_buf);
    for (c = 0; c < H; ++c) {
        /* sum_j alpha_j (m_j + q_j): Q15 x Q msg_frac terms in 64 bits (16 x 2^15 x 2^16 > 2^31) */
        int64_t acc = 0;
        int32_t pre;
        for (j = 0; j < k_max; ++j) {
            if (mask[j]) {
                acc += (int64_t)score_buf[j] * ((int32_t)m_nbr[(long)j * H + c] + q_buf[(long)j * H + c]);
            }
        }
        pre = (int32_t)m_own[c] + nn_round_shift64(acc, 15);
        pre = nn_rescale(pre, p->out_frac - p->msg_frac);
        h[c] = nn_sat16(nn_elu_q(pre, p->out_frac));
    }
}
