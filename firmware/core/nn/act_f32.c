/*
 * act_f32.c - float activations, shared by the f32 and w8a32 schemes (w8a32 quantizes weights
 * only; its activations are float by definition).
 */
#include <math.h>

#include "nn.h"

void nn_elu_f32(float *x, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        /* expm1f, not expf - 1: torch's elu uses expm1, and near 0 the difference is the whole value */
        if (x[i] <= 0.0f) {
            x[i] = expm1f(x[i]);
        }
    }
}

float nn_sigmoid_f32(float x)
{
    /* split by sign so expf never overflows */
    if (x >= 0.0f) {
        return 1.0f / (1.0f + expf(-x));
    } else {
        float e = expf(x);
        return e / (1.0f + e);
    }
}

float nn_tanh_f32(float x)
{
    return tanhf(x);
}

void nn_softmax_masked_f32(float *s, const uint8_t *mask, int k)
{
    int j, any = 0;
    float top = 0.0f, sum = 0.0f;
    for (j = 0; j < k; ++j) {
        if (mask[j] && (!any || s[j] > top)) {
            top = s[j];
            any = 1;
        }
    }
    for (j = 0; j < k; ++j) {
        /* subtracting the maximum keeps every exponent <= 0: no overflow, and the sum is >= 1 */
        s[j] = mask[j] ? expf(s[j] - top) : 0.0f;
        sum += s[j];
    }
    if (!any) {
        return; /* a robot alone attends to no one: every alpha is 0 (torch: softmax * mask) */
    }
    for (j = 0; j < k; ++j) {
        s[j] /= sum;
    }
}
