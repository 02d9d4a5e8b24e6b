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

void nn_gat_receive_int8(const nn_gat_int8_params *p, const int16_t *m_own, const int16_t *m_nbr,
                         const int16_t *edge, const uint8_t *mask, int k_max, int16_t *h,
                         int16_t *q_buf, int32_t *score_buf)
{
    const int H = p->hidden;
    int j, c, k_end = 0; /* one past the last neighbour present */
    const int32_t s_dst = nn_requant(nn_dot_q(p->a_dst, m_own, H), p->a_mult[0], p->a_shift[0]);
    for (j = 0; j < k_max; ++j) {
        int16_t *q = q_buf + (long)j * H;
        int32_t s;
        if (!mask[j]) {
            score_buf[j] = 0;
            continue;
        }
        k_end = j + 1;
        for (c = 0; c < H; ++c) {
            /* U e_j straight into the message format, no bias */
            int32_t acc = nn_dot_q(p->u + (long)c * p->edge_dim, edge + (long)j * p->edge_dim, p->edge_dim);
            q[c] = nn_sat16(nn_requant(acc, p->u_mult[c], p->u_shift[c]));
        }
        s = s_dst + nn_requant(nn_dot_q(p->a_src, m_nbr + (long)j * H, H), p->a_mult[1], p->a_shift[1])
            + nn_requant(nn_dot_q(p->a_edge, q, H), p->a_mult[2], p->a_shift[2]);
        score_buf[j] = nn_leaky_relu_q(s);
    }
    nn_softmax_masked_q15(score_buf, mask, k_max, p->score_frac, score_buf);
    for (c = 0; c < H; ++c) {
        /* round(sum_j alpha_j (m_j + q_j) / 2^15).  One term fits int32 (alpha <= 2^15,
         * |m + q| <= 32768 + 32767) but 16 of them need not, so each term is split as t = 2^15 (t >> 15)
         * + (t & 0x7FFF) and the two parts summed apart: exactly the int64 sum's rounding. */
        int32_t acc_hi = 0, acc_lo = 0, pre;
        for (j = 0; j < k_end; ++j) {
            if (mask[j]) {
                const int32_t t = score_buf[j] * ((int32_t)m_nbr[(long)j * H + c] + q_buf[(long)j * H + c]);
                acc_hi += t >> 15;
                acc_lo += t & 0x7FFF; /* < k_max x 2^15 */
            }
        }
        pre = (int32_t)m_own[c] + acc_hi + ((acc_lo + ((int32_t)1 << 14)) >> 15);
        pre = nn_rescale(pre, p->out_frac - p->msg_frac);
        h[c] = nn_sat16(nn_elu_q(pre, p->out_frac));
    }
}
