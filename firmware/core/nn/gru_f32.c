/*
 * gru_f32.c - one GRUCell step, float, torch.nn.GRUCell semantics (gate rows r, z, n).
 *
 * Unit by unit: the six dot products of unit j, then its new state into h_new; h is overwritten
 * only at the end because every unit reads all of the old h.
 */
#include <string.h>

#include "nn.h"

static float dot_f32(const float *a, const float *b, int n)
{
    int i;
    float acc = 0.0f;
    for (i = 0; i < n; ++i) {
        acc += a[i] * b[i];
    }
    return acc;
}

void nn_gru_f32(const nn_gru_f32_params *p, const float *x, float *h, float *h_new)
{
    const int H = p->hidden, D = p->in_dim;
    int j;
    for (j = 0; j < H; ++j) {
        float gi[3], gh[3], r, z, n;
        int g;
        for (g = 0; g < 3; ++g) {
            const int row = g * H + j;
            gi[g] = p->b_ih[row] + dot_f32(p->w_ih + (long)row * D, x, D);
            gh[g] = p->b_hh[row] + dot_f32(p->w_hh + (long)row * H, h, H);
        }
        r = nn_sigmoid_f32(gi[0] + gh[0]);
        z = nn_sigmoid_f32(gi[1] + gh[1]);
        n = nn_tanh_f32(gi[2] + r * gh[2]);
        h_new[j] = (1.0f - z) * n + z * h[j];
    }
    memcpy(h, h_new, sizeof(float) * (unsigned)H);
}
