/*
 * host_ops.c - host-only harness: the scalar integer activations applied over arrays, so that
 * tests/test_export_intmath.py can sweep every int16 input through the C in one call each.
 */
#include "nn/nn.h"

void host_exp_q15(const int32_t *x, int n, int frac, int32_t *y)
{
    int i;
    for (i = 0; i < n; ++i) {
        y[i] = nn_exp_q15(x[i], frac);
    }
}

void host_sigmoid_q15(const int32_t *x, int n, int frac, int32_t *y)
{
    int i;
    for (i = 0; i < n; ++i) {
        y[i] = nn_sigmoid_q15(x[i], frac);
    }
}

void host_tanh_q15(const int32_t *x, int n, int frac, int32_t *y)
{
    int i;
    for (i = 0; i < n; ++i) {
        y[i] = nn_tanh_q15(x[i], frac);
    }
}

void host_elu_q(const int32_t *x, int n, int frac, int32_t *y)
{
    int i;
    for (i = 0; i < n; ++i) {
        y[i] = nn_elu_q(x[i], frac);
    }
}

void host_leaky_relu_q(const int32_t *x, int n, int32_t *y)
{
    int i;
    for (i = 0; i < n; ++i) {
        y[i] = nn_leaky_relu_q(x[i]);
    }
}
