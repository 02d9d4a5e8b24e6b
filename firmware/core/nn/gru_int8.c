/*
 * gru_int8.c - one GRUCell step in integers.
 *
 * The state h is Q15 (it is a convex mix of tanh outputs, so |h| <= 1 always and needs no
 * calibration).  Each gate's two halves (input and hidden) are requantized into that gate's
 * calibrated format, so r and z add them as integers and n applies r (Q15) to the hidden half.
 * h' = (1 - z) n + z h is computed as n + z (h - n): one multiplication, and exact at z = 0 or 1.
 *
 * The weights are packed per gate (nn.h), so the state is updated NN_PACK_ROWS units at a time:
 * one packed group of each gate's input and hidden rows (six kernel passes), then the gates.
 */
#include <string.h>

#include "nn.h"
#include "nn_fixed.h"

void nn_gru_int8(const nn_gru_int8_params *p, const int16_t *x, int16_t *h, int16_t *h_new)
{
    const int H = p->hidden, D = p->in_dim;
    /* 128 sum x and 128 sum h: the offset-binary corrections, shared by all 3H rows of each */
    const uint32_t corr_x = nn_corr16(x, D), corr_h = nn_corr16(h, H);
    int j0, r;
    for (j0 = 0; j0 < H; j0 += NN_PACK_ROWS) {
        const int rows = H - j0 < NN_PACK_ROWS ? H - j0 : NN_PACK_ROWS;
        int32_t gi[3][NN_PACK_ROWS], gh[3][NN_PACK_ROWS];
        int g;
        for (g = 0; g < 3; ++g) {
            const int row = g * H + j0; /* the group's first row; gate blocks are packed apart */
            const long w_ih = g * NN_PACK_WORDS(H, D) + NN_PACK_AT(j0, D);
            const long w_hh = g * NN_PACK_WORDS(H, H) + NN_PACK_AT(j0, H);
            const nn_rq qi = {gi[g], p->b_ih + row, p->m_ih + row, p->s_ih + row, corr_x};
            const nn_rq qh = {gh[g], p->b_hh + row, p->m_hh + row, p->s_hh + row, corr_h};
            nn_group_q(p->w_ih + w_ih, x, D, rows, &qi);
            nn_group_q(p->w_hh + w_hh, h, H, rows, &qh);
        }
        for (r = 0; r < rows; ++r) {
            const int j = j0 + r;
            const int32_t rg = nn_sigmoid_q15(gi[0][r] + gh[0][r], p->gate_frac[0]);
            const int32_t z = nn_sigmoid_q15(gi[1][r] + gh[1][r], p->gate_frac[1]);
            /* r in [0, 2^15]: the two-multiply form of nn_mul_q15 */
            const int32_t n = nn_tanh_q15(gi[2][r] + nn_mul_q15_pos(gh[2][r], rg), p->gate_frac[2]);
            /* z in [0, 2^15] and h - n in [-2^16, 2^16 - 1]: the product lies in
             * [-2^31, 2^31 - 2^15] and fits int32, so its rounding needs no 64-bit piece (the same
             * value as nn_mul_q15) */
            h_new[j] = nn_sat16(n + nn_round_shift32(z * ((int32_t)h[j] - n), 15));
        }
    }
    memcpy(h, h_new, sizeof(int16_t) * (unsigned)H);
}
