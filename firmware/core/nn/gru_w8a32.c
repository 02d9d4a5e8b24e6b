/*
 * gru_w8a32.c - one GRUCell step with int8 weights (one float scale per gate row), float
 * activations and state.
 */
#include <string.h>

#include "nn.h"

static float dot_w8(const int8_t *a, const float *x, int n)
{
    int i;
    float acc = 0.0f;
    for (i = 0; i < n; ++i) {
        acc += (float)a[i] * x[i];
    }
    return acc;
}

void nn_gru_w8a32(const nn_gru_w8a32_params *p, const float *x, float *h, float *h_new)
{
    const int H = p->hidden, D = p->in_dim;
    int j;
    for (j = 0; j < H; ++j) {
        float gi[3], gh[3], r, z, n;
        int g;
        for (g = 0; g < 3; ++g) {
            const int row = g * H + j;
            gi[g] = p->s_ih[row] * dot_w8(p->w_ih + (long)row * D, x, D) + p->b_ih[row];
            gh[g] = p->s_hh[row] * dot_w8(p->w_hh + (long)row * H, h, H) + p->b_hh[row];
        }
        r = nn_sigmoid_f32(gi[0] + gh[0]);
        z = nn_sigmoid_f32(gi[1] + gh[1]);
        n = nn_tanh_f32(gi[2] + r * gh[2]);
        h_new[j] = (1.0f - z) * n + z * h[j];
    }
    memcpy(h, h_new, sizeof(float) * (unsigned)H);
}
