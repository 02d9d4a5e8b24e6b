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

/* Requantize an int32 accumulator: round(acc * mult / 2^shift), shift in [1, 62], computed as the
 * exact 64-bit product and rounding shift (in 32-bit pieces: same result as doing it in int64).
 * mult carries the real multiplier's 31 significant bits (2^30 <= mult < 2^31); the exporter
 * checked that the result of every channel fits int32 for any input. */
static inline int32_t nn_requant(int32_t acc, int32_t mult, int shift)
{
    uint32_t lo;
    const int32_t hi = nn_mul64_hi(acc, mult, &lo);
    if (shift > 32) {
        /* the usual case: the rounding bit 2^(shift-1) lies in the high word and the low word
         * cannot carry into the result; |hi| <= 2^30 (|acc mult| < 2^62), so adding the
         * rounding bit cannot overflow */
        return (hi + ((int32_t)1 << (shift - 33))) >> (shift - 32);
    }
    return nn_round_shift_hilo(hi, lo, shift);
}

/* round(a * b / 2^15): a Q15 factor applied to a fixed-point value. */
static inline int32_t nn_mul_q15(int32_t a, int32_t b)
{
    uint32_t lo;
    const int32_t hi = nn_mul64_hi(a, b, &lo);
    return nn_round_shift_hilo(hi, lo, 15);
}

/* sum_i a[i] x[i] of an int8 row and an int16 vector into int32.  The exporter bounds
 * |bias| + sum |a| x 32767 below 2^31, so no partial sum overflows in whatever order it is added.
 * Unrolled by hand (-Os does not): eight terms a step, then four, then one at a time, with
 * post-incremented pointers, which is the form gcc compiles for the Cortex-M0+ without spilling
 * (about 6.6 instructions per term against 9 for the indexed loop). */
static inline int32_t nn_dot_q(const int8_t *a, const int16_t *x, int n)
{
    int32_t acc = 0;
    const int8_t *const end = a + n;
    /* the n mod 8 leading terms first (4 + 2 + 1), then eight a step */
    if (n & 1) {
        acc += (int32_t)*a++ * *x++;
    }
    if (n & 2) {
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
    }
    if (n & 4) {
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
    }
    while (a != end) {
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
        acc += (int32_t)*a++ * *x++;
    }
    return acc;
}

/* sum_i a[i] x[i] for int32 inputs (the int8 scheme's edge features, EDGE_BITS wide): the
 * exporter bounds sum |a| x 2^(EDGE_BITS-1) below 2^31, so the int32 sum cannot overflow. */
static inline int32_t nn_dot_q32(const int8_t *a, const int32_t *x, int n)
{
    int32_t acc = 0;
    int i;
    for (i = 0; i < n; ++i) {
        acc += (int32_t)a[i] * x[i];
    }
    return acc;
}

#endif /* NN_FIXED_H */
