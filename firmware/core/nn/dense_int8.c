/*
 * dense_int8.c - y = W x + b in integers: int8 weights, int16 inputs, int32 accumulator.
 *
 * The bias is stored at the accumulator's scale (weight scale x input scale), so it is added
 * before the single requantization into the output format.  The exporter bounds
 * |b| + sum |w| * 32767 below 2^31 for every row, so the accumulator cannot overflow whatever
 * the input.
 */
#include "nn.h"
#include "nn_fixed.h"

void nn_dense_int8(const int8_t *w, const int32_t *b, const int32_t *mult, const uint8_t *shift,
                   int n_out, int n_in, const int16_t *x, int32_t *y)
{
    int o;
    for (o = 0; o < n_out; ++o) {
        const int32_t acc = (b ? b[o] : 0) + nn_dot_q(w + (long)o * n_in, x, n_in);
        y[o] = nn_requant(acc, mult[o], shift[o]);
    }
}
