/*
 * dense_w8a32.c - y = W x + b with int8 weights and one float scale per output row.
 *
 * The row's scale is applied once to the finished sum rather than to every weight: the same
 * result (up to float rounding) for n_in fewer multiplications.
 */
#include "nn.h"

void nn_dense_w8a32(const int8_t *w, const float *scale, const float *b, int n_out, int n_in,
                    const float *x, float *y)
{
    int o, i;
    for (o = 0; o < n_out; ++o) {
        const int8_t *row = w + (long)o * n_in;
        float acc = 0.0f;
        for (i = 0; i < n_in; ++i) {
            acc += (float)row[i] * x[i];
        }
        y[o] = scale[o] * acc + (b ? b[o] : 0.0f);
    }
}
