/*
 * nn_fixed.h - the integer helpers every int8-scheme op shares (header-only, static inline).
 *
 * The Python reference (export/reference.py) performs the same operations on numpy int64 in
 * the same order, so the C and Python integer pipelines agree bit for bit.
 */
#ifndef NN_FIXED_H
#define NN_FIXED_H

#include <stdint.h>

/* C99 leaves the right shift of a negative value implementation-defined.  Every compiler this
 * project targets (gcc and clang for x86-64, Cortex-M, RISC-V, Xtensa) shifts arithmetically,
 * which is what the Python reference's floor-shift does; refuse to build anywhere else. */
typedef char nn_require_arithmetic_shift[((-8) >> 1) == -4 ? 1 : -1];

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

/* round(x / 2^s) for s >= 1, halves rounded up (towards +inf). */
static inline int32_t nn_round_shift64(int64_t x, int s)
{
    return (int32_t)((x + ((int64_t)1 << (s - 1))) >> s);
}

/* x * 2^s for any sign of s: rescale between two Q formats.  A left shift of a negative value is
 * undefined in C99, so scale up by multiplying. */
static inline int32_t nn_rescale(int32_t x, int s)
{
    if (s > 0) {
        return x * ((int32_t)1 << s);
    }
    if (s < 0) {
        return nn_round_shift64(x, -s);
    }
    return x;
}

/* Requantize an int32 accumulator: round(acc * mult / 2^shift), shift in [1, 62].  mult carries
 * the real multiplier's 31 significant bits (2^30 <= mult < 2^31); the exporter checked that the
 * result of every channel fits int32 for any input. */
static inline int32_t nn_requant(int32_t acc, int32_t mult, int shift)
{
    return nn_round_shift64((int64_t)acc * mult, shift);
}

/* round(a * b / 2^15): a Q15 factor applied to a fixed-point value. */
static inline int32_t nn_mul_q15(int32_t a, int32_t b)
{
    return nn_round_shift64((int64_t)a * b, 15);
}

#endif /* NN_FIXED_H */
