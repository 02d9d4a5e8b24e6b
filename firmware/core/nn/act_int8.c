/*
 * act_int8.c - exp, sigmoid, tanh, elu, leaky relu and softmax in integer arithmetic.
 *
 * Everything is built on one primitive, exp(x) for x <= 0: write exp(x) = 2^-(n + r) with
 * y = -x log2(e), n = floor(y) and r in [0, 1); 2^-r comes from a 65-entry Q30 table with linear
 * interpolation (interpolation error <= (ln2/64)^2/8 = 1.5e-5 relative), 2^-n is a shift.  That
 * covers the whole input range with one small table, with no cut-off at the table's end.
 * sigmoid and tanh are rational in exp(-|x|) (one integer division each); softmax shares a single
 * division by its sum.  Inputs are Q frac with 0 <= frac <= 24.
 */
#include "nn.h"
#include "nn_fixed.h"

#define NN_LOG2E_Q30 1549082005 /* round(log2(e) * 2^30) */

/* round(2^30 * 2^(-i/64)), i = 0..64 */
static const int32_t nn_exp2_q30[65] = {
    1073741824, 1062175491, 1050733751, 1039415261, 1028218693, 1017142735,
    1006186087, 995347464, 984625594, 974019220, 963527098, 953147997,
    942880699, 932724001, 922676710, 912737649, 902905651, 893179563,
    883558244, 874040567, 864625413, 855311680, 846098274, 836984114,
    827968132, 819049271, 810226483, 801498734, 792865000, 784324269,
    775875538, 767517817, 759250125, 751071493, 742980960, 734977579,
    727060411, 719228525, 711481005, 703816941, 696235434, 688735596,
    681316545, 673977412, 666717336, 659535466, 652430958, 645402981,
    638450708, 631573326, 624770026, 618040012, 611382493, 604796689,
    598281827, 591837143, 585461881, 579155293, 572916640, 566745190,
    560640218, 554601009, 548626854, 542717053, 536870912,
};

int32_t nn_exp_q15(int32_t x, int frac)
{
    int32_t n, r16, idx, w, lo, v, d;
    if (x >= 0) {
        return NN_Q15_ONE;
    }
    if (frac <= 26) {
        /* The same value in 32-bit pieces (no int64 multiply or variable 64-bit shift, which the
         * M0+ and rv32 do in library calls).  -x >= 2^(frac+4) makes y >= 2^(frac+20) x log2(e):
         * n >= 16, a 0 in the plain formula below too.  Otherwise -x < 2^30, and
         * Y = y >> frac = floor((-x L + 2^13) / 2^(14 + frac)) < 2^21 (two floors by powers of
         * two compose), whose bits 16.. are n and bits 0..15 r16. */
        uint32_t plo, lo2;
        int32_t phi, Y;
        const int s = 14 + frac;
        if (x <= -((int32_t)1 << (frac + 4))) {
            return 0;
        }
        phi = nn_mul64_hi(-x, NN_LOG2E_Q30, &plo);
        lo2 = plo + ((uint32_t)1 << 13);
        phi += lo2 < plo; /* carry */
        if (s < 32) {
            Y = (int32_t)(((uint32_t)phi << (32 - s)) | (lo2 >> s));
        } else if (s == 32) {
            Y = phi;
        } else {
            Y = phi >> (s - 32);
        }
        n = Y >> 16;
        r16 = Y & 0xFFFF;
    } else {
        /* y = -x log2(e) in Q(frac + 16): 16 guard bits, so that the rounding of y costs nothing
         * even at coarse input formats; -x is formed in 64 bits so x = INT32_MIN is fine */
        const int64_t y = (-(int64_t)x * NN_LOG2E_Q30 + ((int64_t)1 << 13)) >> 14;
        n = (int32_t)((y >> (frac + 16)) < 16 ? (y >> (frac + 16)) : 16);
        r16 = (int32_t)((y - ((int64_t)n << (frac + 16))) >> frac); /* fractional part of y, Q16 */
    }
    if (n >= 16) {
        return 0; /* exp(x) < 2^-16: below half a Q15 step */
    }
    idx = r16 >> 10;   /* 6 bits index the table */
    w = r16 & 1023;    /* 10 bits interpolate */
    lo = nn_exp2_q30[idx];
    /* 2^-r, Q30: lo - round(d w / 2^10) for d = lo - next < 2^24, w < 2^10, with d split as
     * 2^10 dh + dl so that no product leaves int32 (exactly the int64 rounding) */
    d = lo - nn_exp2_q30[idx + 1];
    v = lo - ((d >> 10) * w + (((d & 1023) * w + 512) >> 10));
    return (v + ((int32_t)1 << (14 + n))) >> (15 + n); /* 2^-n 2^-r, rounded to Q15 */
}

/* |x| clamped to limit * 2^frac; sigmoid and tanh are flat to within a Q15 step beyond it */
static int32_t nn_abs_clamped(int32_t x, int limit, int frac)
{
    int32_t top = (int32_t)limit << frac;
    if (x >= top || x <= -top) {
        return top;
    }
    return x < 0 ? -x : x;
}

int32_t nn_sigmoid_q15(int32_t x, int frac)
{
    /* sigmoid(|x|) = 1 / (1 + e), e = exp(-|x|) in (0, 1]; sigmoid(-x) = 1 - sigmoid(x) */
    int32_t e = nn_exp_q15(-nn_abs_clamped(x, 16, frac), frac);
    int32_t d = NN_Q15_ONE + e;
    int32_t s = (((int32_t)1 << 30) + d / 2) / d;
    return x < 0 ? NN_Q15_ONE - s : s;
}

int32_t nn_tanh_q15(int32_t x, int frac)
{
    /* tanh(|x|) = (1 - e) / (1 + e), e = exp(-2|x|); tanh is odd */
    int32_t e = nn_exp_q15(-2 * nn_abs_clamped(x, 8, frac), frac);
    int32_t d = NN_Q15_ONE + e;
    int32_t t = ((NN_Q15_ONE - e) * NN_Q15_ONE + d / 2) / d;
    return x < 0 ? -t : t;
}

int32_t nn_elu_q(int32_t x, int frac)
{
    if (x >= 0) {
        return x;
    }
    /* exp(x) - 1 in Q15, in (-1, 0], then into the input's format */
    return nn_rescale(nn_exp_q15(x, frac) - NN_Q15_ONE, frac - 15);
}

int32_t nn_leaky_relu_q(int32_t x)
{
    return x >= 0 ? x : nn_mul_q15(x, NN_LEAKY_SLOPE_Q15);
}

void nn_softmax_masked_q15(const int32_t *s, const uint8_t *mask, int k, int frac, int32_t *alpha)
{
    int j, any = 0;
    int32_t top = 0, sum = 0;
    int64_t floor_ = -((int64_t)32 << frac); /* exp(-32) is 0 in Q15 */
    for (j = 0; j < k; ++j) {
        if (mask[j] && (!any || s[j] > top)) {
            top = s[j];
            any = 1;
        }
    }
    for (j = 0; j < k; ++j) {
        int64_t d = (int64_t)s[j] - top; /* <= 0; 64 bits: two int32 scores may differ by > 2^31 */
        alpha[j] = mask[j] ? nn_exp_q15((int32_t)(d < floor_ ? floor_ : d), frac) : 0;
        sum += alpha[j]; /* <= k * 2^15: no overflow for k < 2^16 */
    }
    if (!any) {
        return; /* no neighbour: every alpha is already 0 */
    }
    for (j = 0; j < k; ++j) {
        /* the maximum contributes exactly 2^15, so sum >= 2^15 > 0 */
        if (alpha[j] != 0) { /* 0 stays 0 (sum / 2 < sum): no division for an absent row */
            alpha[j] = (alpha[j] * NN_Q15_ONE + sum / 2) / sum;
        }
    }
}
