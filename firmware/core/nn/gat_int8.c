/*
 * gat_int8.c - the receiver's half of one edge-aware attention layer in integers, folded form
 * (gat_f32.c): scores from a_dst . m_own + a_src . m_j + u_a . e_j, then h = elu(m_own +
 * sum_j alpha_j m_j + U ebar) with ebar = sum_j alpha_j e_j.
 *
 * Formats: messages and U ebar share Q msg_frac (a plain int32 add), scores are Q score_frac,
 * attention weights Q15, the elu input/output Q out_frac.  Edge features are int32 at Q
 * edge_frac, EDGE_BITS (19) wide: the spring features the policy steers by are small, and int16
 * edges cost as much action error as all the weights (export/README.md).  The three score dot
 * products carry different weight scales, so each is requantized into the score format on its
 * own before they are added; the exporter bounds each below 2^29 so the sum cannot overflow.
 */
#include "nn.h"
#include "nn_fixed.h"

/* round(sum_j alpha_j x_j / 2^15) exactly, for |alpha_j| <= 2^15 (they sum to 2^15 or 0) and
 * |x_j| < 2^18: one term can need 34 bits, so x is split as x = 2^8 hi + lo (0 <= lo < 256);
 * sum alpha hi (< 2^29) and sum alpha lo (< 2^27) fit int32, and the rounding is recombined
 * without forming the 2^37-wide total. */
static int32_t weighted_mean_q15(const int32_t *alpha, const uint8_t *mask, int k_end,
                                 const int32_t *x, int stride)
{
    int32_t hi = 0, lo = 0;
    int j;
    for (j = 0; j < k_end; ++j) {
        if (mask[j]) {
            const int32_t v = x[(long)j * stride];
            hi += alpha[j] * (v >> 8);
            lo += alpha[j] * (v & 0xFF);
        }
    }
    /* total = 2^8 hi + lo = 2^15 (hi >> 7) + r with r = 2^8 (hi & 127) + lo */
    return (hi >> 7) + ((((hi & 127) << 8) + lo + ((int32_t)1 << 14)) >> 15);
}

void nn_gat_receive_int8(const nn_gat_int8_params *p, const int16_t *m_own, const int16_t *m_nbr,
                         const int32_t *edge, const uint8_t *mask, int k_max, int16_t *h,
                         int32_t *ebar, int32_t *score_buf)
{
    const int H = p->hidden, E = p->edge_dim;
    int j, c, k_end = 0; /* one past the last neighbour present */
    const int32_t s_dst = nn_requant(nn_dot_q(p->a_dst, m_own, H), p->a_mult[0], p->a_shift[0]);
    for (j = 0; j < k_max; ++j) {
        int32_t s;
        if (!mask[j]) {
            score_buf[j] = 0;
            continue;
        }
        k_end = j + 1;
        s = s_dst + nn_requant(nn_dot_q(p->a_src, m_nbr + (long)j * H, H), p->a_mult[1], p->a_shift[1])
            + nn_requant(nn_dot_q32(p->u_a, edge + (long)j * E, E), p->a_mult[2], p->a_shift[2]);
        score_buf[j] = nn_leaky_relu_q(s);
    }
    nn_softmax_masked_q15(score_buf, mask, k_max, p->score_frac, score_buf);
    for (c = 0; c < E; ++c) {
        ebar[c] = weighted_mean_q15(score_buf, mask, k_end, edge + c, E);
    }
    for (c = 0; c < H; ++c) {
        /* round(sum_j alpha_j m_j / 2^15).  One term fits int32 (alpha <= 2^15, |m| <= 32767) but
         * 16 of them need not, so each term is split as t = 2^15 (t >> 15) + (t & 0x7FFF) and the
         * two parts summed apart: exactly the int64 sum's rounding. */
        int32_t acc_hi = 0, acc_lo = 0, pre;
        const int32_t q = nn_sat16(nn_requant(nn_dot_q32(p->u + (long)c * E, ebar, E), p->u_mult[c],
                                              p->u_shift[c])); /* U ebar, no bias */
        for (j = 0; j < k_end; ++j) {
            if (mask[j]) {
                const int32_t t = score_buf[j] * (int32_t)m_nbr[(long)j * H + c];
                acc_hi += t >> 15;
                acc_lo += t & 0x7FFF; /* < k_max x 2^15 */
            }
        }
        pre = (int32_t)m_own[c] + q + acc_hi + ((acc_lo + ((int32_t)1 << 14)) >> 15);
        pre = nn_rescale(pre, p->out_frac - p->msg_frac);
        h[c] = nn_sat16(nn_elu_q(pre, p->out_frac));
    }
}
