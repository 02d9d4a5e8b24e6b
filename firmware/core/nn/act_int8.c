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
#define NN_LOG2E_HI 23637u      /* NN_LOG2E_Q30 = 2^16 NN_LOG2E_HI + NN_LOG2E_LO */
#define NN_LOG2E_LO 7573u
typedef char nn_require_log2e_split[NN_LOG2E_HI * 65536u + NN_LOG2E_LO == (uint32_t)NN_LOG2E_Q30
                                    ? 1 : -1];

#if defined(__thumb__) && defined(__ARM_ARCH_6M__) && !defined(NN_PORTABLE_C)
/* Cortex-M0+: nn_exp_q15 is the assembly below, which takes the common case (the two-multiply
 * fast path of the C and the table) and hands every other input to the C, nn_exp_q15_c */
#define NN_EXP_ASM 1
#define NN_EXP_C nn_exp_q15_c
#define NN_USED __attribute__((used))
int32_t nn_exp_q15_c(int32_t x, int frac);
#else
#define NN_EXP_C nn_exp_q15
#define NN_USED
#endif

/* round(2^30 * 2^(-i/64)), i = 0..64 */
static NN_USED const int32_t nn_exp2_q30[65] = {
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

int32_t NN_EXP_C(int32_t x, int frac)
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
        if (frac >= 2 && (x > -((int32_t)1 << 17) || frac <= 18)) {
            /* The common cases in two or four multiplies.  With L = 2^16 L1 + L0 (L1 = 23637,
             * L0 = 7573) and X = -x < 2^17: -x L + 2^13 = 2^16 X L1 + (X L0 + 2^13), so
             * P = floor((-x L + 2^13) / 2^16) = X L1 + floor((X L0 + 2^13) / 2^16), where
             * X L1 < 2^17 x 23637 < 2^32 and X L0 + 2^13 < 2^30 (uint32), and
             * Y = floor(P / 2^k), k = frac - 2 (s = 16 + k).
             * Larger X (below 2^(frac+4) <= 2^22 here, frac <= 18: k <= 16) as 2^16 Xh + Xl:
             * P = 2^16 Xh L1 + Xh L0 + Q, Q = Xl L1 + floor((Xl L0 + 2^13) / 2^16) < 2^31, so
             * Y = Xh L1 2^(16-k) + floor((Xh L0 + Q) / 2^k), Xh < 2^6 keeping both sums small. */
            const uint32_t X = (uint32_t)-x;
            const int k = frac - 2;
            uint32_t l1 = NN_LOG2E_HI, l0 = NN_LOG2E_LO;
            NN_OPAQUE(l1);
            NN_OPAQUE(l0);
            if (X < ((uint32_t)1 << 17)) {
                Y = (int32_t)((X * l1 + ((X * l0 + 8192u) >> 16)) >> k);
            } else {
                const uint32_t xh = X >> 16, xl = X & 0xFFFFu;
                const uint32_t Q = xl * l1 + ((xl * l0 + 8192u) >> 16);
                Y = (int32_t)(((xh * l1) << (16 - k)) + ((xh * l0 + Q) >> k));
            }
            n = Y >> 16;
            r16 = Y & 0xFFFF;
            goto table;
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
table:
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
    /* 2^-n 2^-r, rounded to Q15: floor((v + 2^(14+n)) / 2^(15+n)) = ((v >> (14 + n)) + 1) >> 1
     * (floors by powers of two compose), without forming the rounding constant */
    return ((v >> (14 + n)) + 1) >> 1;
}

#ifdef NN_EXP_ASM
/* The C's steps, instruction for instruction, for 2 <= frac <= 26: x >= 0, the zero beyond
 * 2^(frac+4), the two-multiply form for -x < 2^17 and the Xh/Xl form for frac <= 18 (every
 * sigmoid, tanh, elu and softmax input of the n10 export but a few softmax tails), then the
 * table; anything else goes to nn_exp_q15_c with its arguments restored.  gcc -O3 inlined the C
 * into sigmoid, tanh and elu at some 70 cycles (constants rebuilt, high registers juggled, and
 * the callers' register saves); this is about 55 and saves no register.  The order of the tests
 * does not change the result: every path computes the C's value.
 * r0 x, r1 frac; r2 X = -x, then the table entries; r3 frac - 2, then n; ip n; all caller-saved. */
__asm__(
    "    .pushsection .text.nn_exp_q15,\"ax\",%progbits\n"
    "    .syntax unified\n"
    "    .thumb\n"
    "    .balign 4\n"
    "    .global nn_exp_q15\n"
    "    .type nn_exp_q15, %function\n"
    "    .thumb_func\n"
    "nn_exp_q15:\n"
    "    cmp r0, #0\n"
    "    bge 8f\n"                       /* x >= 0: 1.0 */
    "    subs r3, r1, #2\n"
    "    bmi 9f\n"                       /* frac < 2: the C */
    "    cmp r1, #26\n"
    "    bgt 9f\n"                       /* frac > 26: the C */
    "    negs r2, r0\n"                  /* X */
    "    adds r1, r1, #4\n"
    "    movs r0, r2\n"
    "    lsrs r0, r1\n"
    "    bne 7f\n"                       /* X >= 2^(frac+4): 0 (as in the C) */
    "    lsrs r0, r2, #17\n"
    "    bne 11f\n"                      /* X >= 2^17: Xh, Xl below */
    /* P = X L1 + ((X L0 + 2^13) >> 16), Y = P >> (frac - 2) */
    "    ldr r0, =7573\n"
    "    muls r0, r2, r0\n"
    "    movs r1, #1\n"
    "    lsls r1, r1, #13\n"
    "    adds r0, r0, r1\n"
    "    lsrs r0, r0, #16\n"
    "    ldr r1, =23637\n"
    "    muls r1, r2, r1\n"
    "    adds r0, r0, r1\n"
    "    lsrs r0, r3\n"                  /* Y */
    "12:\n"
    "    lsrs r3, r0, #16\n"             /* n */
    "    cmp r3, #16\n"
    "    bge 7f\n"                       /* below half a Q15 step: 0 */
    "    uxth r0, r0\n"                  /* r16 */
    "    lsrs r2, r0, #10\n"             /* idx */
    "    lsls r1, r2, #10\n"
    "    subs r0, r0, r1\n"              /* w */
    "    lsls r2, r2, #2\n"
    "    ldr r1, =nn_exp2_q30\n"
    "    adds r1, r1, r2\n"
    "    ldr r2, [r1, #4]\n"             /* next */
    "    ldr r1, [r1, #0]\n"             /* lo */
    "    subs r2, r1, r2\n"              /* d, 0 < d < 2^24 */
    "    mov ip, r3\n"
    "    asrs r3, r2, #10\n"
    "    muls r3, r0, r3\n"              /* (d >> 10) w */
    "    lsls r2, r2, #22\n"
    "    lsrs r2, r2, #22\n"
    "    muls r2, r0, r2\n"              /* (d & 1023) w */
    "    movs r0, #2\n"
    "    lsls r0, r0, #8\n"
    "    adds r2, r2, r0\n"
    "    lsrs r2, r2, #10\n"
    "    adds r3, r3, r2\n"
    "    subs r1, r1, r3\n"              /* v */
    "    mov r3, ip\n"
    "    adds r3, #14\n"
    "    asrs r1, r3\n"
    "    adds r1, #1\n"
    "    asrs r0, r1, #1\n"              /* ((v >> (14 + n)) + 1) >> 1 */
    "    bx lr\n"
    "7:\n"
    "    movs r0, #0\n"
    "    bx lr\n"
    "8:\n"
    "    movs r0, #128\n"
    "    lsls r0, r0, #8\n"
    "    bx lr\n"
    "11:\n"                           /* 2^17 <= X < 2^(frac+4): frac >= 14 */
    "    cmp r3, #16\n"
    "    bgt 10f\n"                      /* frac > 18: the C */
    "    lsrs r0, r2, #16\n"
    "    mov ip, r0\n"                   /* Xh */
    "    uxth r2, r2\n"                  /* Xl */
    "    ldr r1, =7573\n"
    "    muls r1, r2, r1\n"
    "    movs r0, #1\n"
    "    lsls r0, r0, #13\n"
    "    adds r1, r1, r0\n"
    "    lsrs r1, r1, #16\n"
    "    ldr r0, =23637\n"
    "    muls r0, r2, r0\n"
    "    adds r1, r1, r0\n"              /* Q */
    "    mov r2, ip\n"
    "    ldr r0, =7573\n"
    "    muls r0, r2, r0\n"
    "    adds r1, r1, r0\n"
    "    lsrs r1, r3\n"                  /* (Xh L0 + Q) >> k */
    "    ldr r0, =23637\n"
    "    muls r0, r2, r0\n"
    "    movs r2, #16\n"
    "    subs r2, r2, r3\n"
    "    lsls r0, r2\n"                  /* Xh L1 2^(16-k) */
    "    adds r0, r0, r1\n"              /* Y */
    "    b 12b\n"
    "10:\n"
    "    negs r0, r2\n"                  /* x, frac back */
    "    subs r1, r1, #4\n"
    "9:\n"
    "    ldr r2, =nn_exp_q15_c\n"
    "    bx r2\n"
    "    .ltorg\n"
    "    .size nn_exp_q15, . - nn_exp_q15\n"
    "    .popsection\n");
#endif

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
    int32_t s = (((int32_t)1 << 30) + (d >> 1)) / d; /* d > 0: d / 2 = d >> 1 */
    return x < 0 ? NN_Q15_ONE - s : s;
}

int32_t nn_tanh_q15(int32_t x, int frac)
{
    /* tanh(|x|) = (1 - e) / (1 + e), e = exp(-2|x|); tanh is odd */
    int32_t e = nn_exp_q15(-2 * nn_abs_clamped(x, 8, frac), frac);
    int32_t d = NN_Q15_ONE + e;
    int32_t t = ((NN_Q15_ONE - e) * NN_Q15_ONE + (d >> 1)) / d;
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

/* nn_mul_q15_pos needs the slope in [0, 2^15] */
typedef char nn_require_slope_q15[NN_LEAKY_SLOPE_Q15 >= 0 && NN_LEAKY_SLOPE_Q15 <= NN_Q15_ONE
                                  ? 1 : -1];

int32_t nn_leaky_relu_q(int32_t x)
{
    /* the slope is in [0, 2^15]: the two-multiply form of nn_mul_q15 */
    return x >= 0 ? x : nn_mul_q15_pos(x, NN_LEAKY_SLOPE_Q15);
}

void nn_softmax_masked_q15(const int32_t *s, const uint8_t *mask, int k, int frac, int32_t *alpha)
{
    int j, any = 0;
    int32_t top = 0, sum = 0;
    const uint32_t lim = (uint32_t)32 << frac; /* exp(-32) is 0 in Q15; <= 2^29 for frac <= 24 */
    for (j = 0; j < k; ++j) {
        if (mask[j] && (!any || s[j] > top)) {
            top = s[j];
            any = 1;
        }
    }
    for (j = 0; j < k; ++j) {
        if (mask[j]) {
            /* the argument max(s - top, -lim): two int32 scores may differ by more than 2^31, but
             * top - s in [0, 2^32) is exact as a uint32 difference, and below lim it fits int32 */
            const uint32_t d = (uint32_t)top - (uint32_t)s[j];
            alpha[j] = nn_exp_q15(d >= lim ? -(int32_t)lim : -(int32_t)d, frac);
        } else {
            alpha[j] = 0;
        }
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
