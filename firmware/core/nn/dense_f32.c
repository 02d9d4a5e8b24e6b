/* dense_f32.c - y = W x + b, float. */
#include "nn.h"

void nn_dense_f32(const float *w, const float *b, int n_out, int n_in, const float *x, float *y)
{
    int o, i;
    for (o = 0; o < n_out; ++o) {
        const float *row = w + (long)o * n_in;
        float acc = b ? b[o] : 0.0f;
        for (i = 0; i < n_in; ++i) {
            acc += row[i] * x[i];
        }
        y[o] = acc;
    }
}
