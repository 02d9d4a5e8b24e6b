/*
 * nn_fixed.h - the integer helpers every int8-scheme op shares (header-only, static inline).
 *
 * The Python reference (export/reference.py) performs the same operations on numpy int64, so
 * the C and Python integer pipelines agree bit for bit.  The C is free to compute a value another
 * way only where the result is provably the same: sums that cannot overflow added in another
 * order, and 64-bit products and shifts done in 32-bit pieces (below), because the Cortex-M0+
 * and rv32 do int64 arithmetic in slow library calls.
 */
#ifndef NN_FIXED_H
#define NN_FIXED_H

#include <stdint.h>

/* C99 leaves the right shift of a negative value implementation-defined.  Every compiler this
 * project targets (gcc and clang for x86-64, Cortex-M, RISC-V, Xtensa) shifts arithmetically,
 * which is what the Python reference's floor-shift does; refuse to build anywhere else. */
typedef char nn_require_arithmetic_shift[((-8) >> 1) == -4 ? 1 : -1];

/* The few helpers whose call overhead is a large part of their cost (they run once per output
 * row, hundreds of times a tick) are inlined even at -Os where the compiler allows asking. */
#if defined(__GNUC__)
#define NN_INLINE static inline __attribute__((always_inline))
#else
#define NN_INLINE static inline
#endif

/* Loops that gcc compiles well alone but spills registers in once inlined into a larger body
 * (Thumb-1 has eight low registers) are kept out of line. */
#if defined(__GNUC__)
#define NN_NOINLINE __attribute__((noinline))
#else
#define NN_NOINLINE
#endif

/* gcc's Cortex-M0+ cost model prices MULS as the slow (32-cycle) multiplier the core can be built
 * with, so at -O2/-O3 it expands a multiplication by a constant into a chain of shifts and adds
 * (two dozen instructions for 23637); the RP2040's M0+ has the single-cycle multiplier.  Hiding
 * the constant's value from the optimiser (an empty asm that "changes" the register) keeps the
 * one MULS.  It emits no instruction, and elsewhere it is nothing. */
#if defined(__GNUC__) && defined(__thumb__) && defined(__ARM_ARCH_6M__)
#define NN_OPAQUE(v) __asm__("" : "+l"(v))
#else
#define NN_OPAQUE(v) ((void)0)
#endif

/* The entry of a Thumb-1 assembly function (dense_int8.c, gat_int8.c) as a string: its symbol, then
 * every callee-saved register pushed, r8-r11 through r4-r7 (Thumb-1 PUSH takes low registers only).
 * NN_ASM_EXIT is the matching exit: pop {r4-r7}, move them back to r8-r11, pop {r4-r7, pc}. */
#define NN_ASM_ENTRY(name)                                                                        \
    "    .global " name "\n"                                                                      \
    "    .type " name ", %function\n"                                                             \
    "    .thumb_func\n"                                                                           \
    name ":\n"                                                                                    \
    "    push {r4, r5, r6, r7, lr}\n"                                                             \
    "    mov r4, r8\n"                                                                            \
    "    mov r5, r9\n"                                                                            \
    "    mov r6, r10\n"                                                                           \
    "    mov r7, r11\n"                                                                           \
    "    push {r4, r5, r6, r7}\n"

#define NN_ASM_EXIT(name)                                                                         \
    "    pop {r4, r5, r6, r7}\n"                                                                  \
    "    mov r8, r4\n"                                                                            \
    "    mov r9, r5\n"                                                                            \
    "    mov r10, r6\n"                                                                           \
    "    mov r11, r7\n"                                                                           \
    "    pop {r4, r5, r6, r7, pc}\n"                                                              \
    "    .size " name ", . - " name "\n"

/* Saturate to the stored-activation range +-32767. */
static inline int16_t nn_sat16(int32_t x)
{
    if (x > 32767) {
        return 32767;
    }
    if (x < -32767) {
        return -32767;
    }
    return (int16_t)x;
}

/* Converting a uint32_t above INT32_MAX to int32_t is implementation-defined in C99 too; every
 * target compiler wraps modulo 2^32, which the helpers below rely on to return the low 32 bits of
 * a result (the same bits the int64 -> int32 conversion of the plain formula gives). */
typedef char nn_require_wrapping_conversion[(int32_t)(uint32_t)0xFFFFFFFFu == -1 ? 1 : -1];

/* round(x / 2^s) for s >= 1, halves rounded up (towards +inf). */
static inline int32_t nn_round_shift64(int64_t x, int s)
{
    return (int32_t)((x + ((int64_t)1 << (s - 1))) >> s);
}

/* The same rounding for an int32 x and s in [1, 31], without 64-bit arithmetic (which the
 * Cortex-M0+ and rv32 do in library calls): x = q 2^s + r with 0 <= r < 2^s rounds to q + 1
 * exactly when r >= 2^(s-1), i.e. when bit s-1 of x is set.  Equal to nn_round_shift64(x, s). */
static inline int32_t nn_round_shift32(int32_t x, int s)
{
    return (x >> s) + ((x >> (s - 1)) & 1);
}

/* The exact 64-bit product a * b as a high word (signed) and a low word, from four 16 x 16 -> 32
 * multiplies: the M0+ has only a 32 x 32 -> 32 multiply (libgcc's __muldi3 is the slow way round)
 * and rv32im needs mulh.  a = a1 2^16 + a0 with a1 = a >> 16 signed, a0 in [0, 2^16), likewise
 * b; every partial product then fits int32 (|a0 b1| <= 65535 x 32768 < 2^31). */
NN_INLINE int32_t nn_mul64_hi(int32_t a, int32_t b, uint32_t *lo)
{
    const uint32_t a0 = (uint32_t)a & 0xFFFFu, b0 = (uint32_t)b & 0xFFFFu;
    const int32_t a1 = a >> 16, b1 = b >> 16;
    const uint32_t ll = a0 * b0;
    const int32_t lh = (int32_t)a0 * b1, hl = a1 * (int32_t)b0;
    const uint32_t mid = (ll >> 16) + ((uint32_t)lh & 0xFFFFu) + ((uint32_t)hl & 0xFFFFu); /* < 3 x 2^16 */
    *lo = (mid << 16) | (ll & 0xFFFFu);
    /* |a b| <= 2^62, so the true high word is within +-2^30 and no partial sum overflows */
    return a1 * b1 + (lh >> 16) + (hl >> 16) + (int32_t)(mid >> 16);
}

/* round((hi 2^32 + lo) / 2^s), s in [1, 62], halves up: the low 32 bits of the result, bit for bit
 * what nn_round_shift64 returns for the same 64-bit value (so also where it does not fit int32).
 * The rounding bit is bit s-1 of the value, as in nn_round_shift32; the low word only matters
 * for s <= 32. */
static inline int32_t nn_round_shift_hilo(int32_t hi, uint32_t lo, int s)
{
    if (s > 32) {
        return (hi >> (s - 32)) + ((hi >> (s - 33)) & 1);
    }
    if (s == 32) {
        return (int32_t)((uint32_t)hi + (lo >> 31));
    }
    return (int32_t)((((uint32_t)hi << (32 - s)) | (lo >> s)) + ((lo >> (s - 1)) & 1u));
}

/* x * 2^s for any sign of s: rescale between two Q formats.  A left shift of a negative value is
 * undefined in C99, so scale up by multiplying. */
static inline int32_t nn_rescale(int32_t x, int s)
{
    if (s > 0) {
        return x * ((int32_t)1 << s);
    }
    if (s < 0) {
        return s > -32 ? nn_round_shift32(x, -s) : nn_round_shift64(x, -s);
    }
    return x;
}

/* floor(a b / 2^32), the high word of the exact 64-bit product, for 0 <= b < 2^31 (a
 * requantization multiplier) and any int32 a: four 16 x 16 multiplies like nn_mul64_hi, with the
 * carries of the middle terms folded in two steps instead of three and no low word.
 * a b = a1 b1 2^32 + (a1 b0 + a0 b1) 2^16 + a0 b0 (a1 = a >> 16 signed, b1 = b >> 16 in [0, 2^15),
 * a0, b0 in [0, 2^16)), and floor((X 2^16 + Y) / 2^32) = floor((X + floor(Y / 2^16)) / 2^16) for
 * Y >= 0 (floors by powers of two compose).  So with u = a0 b1 + floor(a0 b0 / 2^16), in
 * [0, 2^31 - 2^15) (65535 x 32767 + 65535), and v = a1 b0 + (u & 0xFFFF), in
 * [-32768 x 65535, 32767 x 65535 + 65535] (inside int32 both ways):
 * hi = a1 b1 + (u >> 16) + (v >> 16), each term and sum well inside int32 (|a1 b1| <= 2^30). */
NN_INLINE int32_t nn_mul_hi_pos(int32_t a, int32_t b)
{
    const uint32_t a0 = (uint32_t)a & 0xFFFFu, b0 = (uint32_t)b & 0xFFFFu;
    const int32_t a1 = a >> 16, b1 = b >> 16;
    const uint32_t u = a0 * (uint32_t)b1 + ((a0 * b0) >> 16);
    const int32_t v = a1 * (int32_t)b0 + (int32_t)(u & 0xFFFFu);
    return a1 * b1 + (int32_t)(u >> 16) + (v >> 16);
}

/* Requantize an int32 accumulator: round(acc * mult / 2^shift), shift in [1, 62], computed as the
 * exact 64-bit product and rounding shift (in 32-bit pieces: same result as doing it in int64).
 * mult carries the real multiplier's 31 significant bits (2^30 <= mult < 2^31); the exporter
 * checked that the result of every channel fits int32 for any input. */
NN_INLINE int32_t nn_requant(int32_t acc, int32_t mult, int shift)
{
    uint32_t lo;
    int32_t hi;
    if (shift > 32) {
        /* the usual case (nearly every row of the models/n10.pt export; shifts 30..47): the
         * rounding bit 2^(shift-1) lies in the high word, so the low word cannot change the
         * result, round((hi 2^32 + lo) / 2^shift) = floor((hi + 2^(shift-33)) / 2^(shift-32));
         * |hi| <= 2^30 (|acc mult| < 2^62), so adding the rounding bit cannot overflow */
        return (nn_mul_hi_pos(acc, mult) + ((int32_t)1 << (shift - 33))) >> (shift - 32);
    }
    hi = nn_mul64_hi(acc, mult, &lo);
    return nn_round_shift_hilo(hi, lo, shift);
}

/* round(a * b / 2^15): a Q15 factor applied to a fixed-point value. */
static inline int32_t nn_mul_q15(int32_t a, int32_t b)
{
    uint32_t lo;
    const int32_t hi = nn_mul64_hi(a, b, &lo);
    return nn_round_shift_hilo(hi, lo, 15);
}

/* The same for a factor 0 <= b <= 2^15 (a probability, the attention slope), in two multiplies:
 * with a = a1 2^16 + a0 (a1 = a >> 16 signed, 0 <= a0 < 2^16), a b + 2^14 = (2 a1 b) 2^15 +
 * (a0 b + 2^14), so the rounded quotient is 2 a1 b + floor((a0 b + 2^14) / 2^15) exactly.
 * a0 b + 2^14 <= 65535 x 32768 + 16384 < 2^31; 2 a1 b lies in [-2^31, 2^31 - 2^16] and the sum
 * is the true result, |result| <= |a|.  Equal to nn_mul_q15(a, b). */
NN_INLINE int32_t nn_mul_q15_pos(int32_t a, int32_t b)
{
    NN_OPAQUE(b);
    return 2 * ((a >> 16) * b) + (int32_t)((((uint32_t)a & 0xFFFFu) * (uint32_t)b + 16384u) >> 15);
}

/* nn_elu_q with its x >= 0 half (the identity) inline: the call, and the register saves the
 * negative half needs, only where exp is needed */
static inline int32_t nn_elu_q_inline(int32_t x, int frac)
{
    return x >= 0 ? x : nn_elu_q(x, frac);
}

/* ---- the multiply-accumulate kernels (dense_int8.c) -------------------------------------------
 * Matrices of the int8 scheme are stored packed (nn.h): rows in groups of NN_PACK_ROWS, each
 * group column by column, a column as words of four rows, every weight w as the byte w + 128.
 * One call computes one group of rows of y = requant(W x + b), the whole of a dense layer's work
 * for those rows:
 *     acc[r] = sum_i (w[i][r] + 128) x[i] - corr + bias[r],  corr = 128 sum_i x[i],
 *     y[r]   = nn_requant(acc[r], mult[r], shift[r]),
 * so acc[r] = sum_i w[i][r] x[i] + bias[r].  The offset-binary sum and the correction are formed
 * modulo 2^32 (uint32), where the order and the wrap of partial sums do not matter: the exporter
 * bounds |bias| + sum |w| |x| below 2^31, so the int32 the true sum is converted back to is exact.
 * corr is computed once per input vector (nn_corr16) and shared by all its rows.
 * Why: see dense_int8.c (the Cortex-M0+ kernel multiplies whole words of weights). */
#define NN_PACK_ROWS 8

/* the uint32 words of a packed block of `rows` rows of n columns, and the offset of the group
 * that starts at row o (a multiple of NN_PACK_ROWS) inside it */
#define NN_PACK_WORDS(rows, n) \
    ((long)((rows) / NN_PACK_ROWS) * 2 * (n) + (long)(((rows) % NN_PACK_ROWS + 3) / 4) * (n))
#define NN_PACK_AT(o, n) ((long)(o) / 4 * (n))

typedef struct {
    int32_t *y;                              /* [rows] the requantized outputs */
    const int32_t *bias;                     /* [rows] at the accumulator's scale, or NULL */
    const int32_t *mult;                     /* [rows] */
    const uint8_t *shift;                    /* [rows] */
    uint32_t corr;                           /* 128 sum_i x[i] (mod 2^32) */
} nn_rq;

/* one full group (NN_PACK_ROWS rows) of packed weights w, int16 or int32 inputs x[0..n) */
void nn_dot_q(const uint32_t *w, const int16_t *x, int n, const nn_rq *q);
void nn_dot_q32(const uint32_t *w, const int32_t *x, int n, const nn_rq *q);
/* the same for a short last group of rows < NN_PACK_ROWS rows */
void nn_dot_rows_q(const uint32_t *w, const int16_t *x, int n, int rows, const nn_rq *q);
void nn_dot_rows_q32(const uint32_t *w, const int32_t *x, int n, int rows, const nn_rq *q);
/* nn_requant out of line: the Cortex-M0+ kernels call it for a shift <= 32 */
int32_t nn_requant_call(int32_t acc, int32_t mult, int shift);

/* The group of rows [0, rows), rows <= NN_PACK_ROWS, whose packed words start at w */
static inline void nn_group_q(const uint32_t *w, const int16_t *x, int n, int rows, const nn_rq *q)
{
    if (rows == NN_PACK_ROWS) {
        nn_dot_q(w, x, n, q);
    } else {
        nn_dot_rows_q(w, x, n, rows, q);
    }
}

static inline void nn_group_q32(const uint32_t *w, const int32_t *x, int n, int rows, const nn_rq *q)
{
    if (rows == NN_PACK_ROWS) {
        nn_dot_q32(w, x, n, q);
    } else {
        nn_dot_rows_q32(w, x, n, rows, q);
    }
}

/* 128 sum_i x[i] modulo 2^32: the offset-binary correction of an input vector */
static inline uint32_t nn_corr16(const int16_t *x, int n)
{
    uint32_t s = 0;
    int i;
    for (i = 0; i < n; ++i) {
        s += (uint32_t)(int32_t)x[i];
    }
    return s << 7;
}

static inline uint32_t nn_corr32(const int32_t *x, int n)
{
    uint32_t s = 0;
    int i;
    for (i = 0; i < n; ++i) {
        s += (uint32_t)x[i];
    }
    return s << 7;
}

#endif /* NN_FIXED_H */
