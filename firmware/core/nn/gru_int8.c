/*
 * gru_int8.c - one GRUCell step in integers.
 *
 * The state h is Q15 (it is a convex mix of tanh outputs, so |h| <= 1 always and needs no
 * calibration).  Each gate's two halves (input and hidden) are requantized into that gate's
 * calibrated format, so r and z add them as integers and n applies r (Q15) to the hidden half.
 * h' = (1 - z) n + z h is computed as n + z (h - n): one multiplication, and exact at z = 0 or 1.
 */
#include <string.h>

#include "nn.h"
#include "nn_fixed.h"

void nn_gru_int8(const nn_gru_int8_params *p, const int16_t *x, int16_t *h, int16_t *h_new)
{
    const int H = p->hidden, D = p->in_dim;
    int j;
    for (j = 0; j < H; ++j) {
        int32_t gi[3], gh[3], r, z, n;
        int g;
        for (g = 0; g < 3; ++g) {
            const int row = g * H + j;
            gi[g] = nn_requant(p->b_ih[row] + nn_dot_q(p->w_ih + (long)row * D, x, D), p->m_ih[row], p->s_ih[row]);
            gh[g] = nn_requant(p->b_hh[row] + nn_dot_q(p->w_hh + (long)row * H, h, H), p->m_hh[row], p->s_hh[row]);
        }
        r = nn_sigmoid_q15(gi[0] + gh[0], p->gate_frac[0]);
        z = nn_sigmoid_q15(gi[1] + gh[1], p->gate_frac[1]);
        n = nn_tanh_q15(gi[2] + nn_mul_q15(r, gh[2]), p->gate_frac[2]);
        /* z in [0, 2^15] and h - n in [-2^16, 2^16 - 1]: the product lies in
         * [-2^31, 2^31 - 2^15] and fits int32, so its rounding needs no 64-bit piece (the same
         * value as nn_mul_q15) */
        h_new[j] = nn_sat16(n + nn_round_shift32(z * ((int32_t)h[j] - n), 15));
    }
    memcpy(h, h_new, sizeof(int16_t) * (unsigned)H);
}
