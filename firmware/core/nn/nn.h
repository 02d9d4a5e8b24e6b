/*
 * nn.h - the neural-network operations of the per-board policy step, in three schemes.
 *
 *   f32    plain float (the reference; cores with an FPU: RP2350, ESP32)
 *   w8a32  int8 weights, one float scale per output channel; float activations
 *   int8   integer only (cores without an FPU: RP2040, ESP32-C3): int8 weights, int16 fixed-point
 *          activations, int32 accumulators, requantization by an integer multiplier and shift
 *
 * Every op is a plain loop over caller-owned buffers: no malloc, no recursion, no static state.
 * Matrices are row-major [out][in], as torch stores nn.Linear weights, except in the int8 scheme
 * (below: packed).  Neighbour inputs are padded to k_max rows with a mask; a masked-out row is
 * never read.
 *
 * The exporter (export/ in the Python package) generates only the data these functions read; the
 * Python reference of every op (export/reference.py) is held to them by tests/test_export_ops.py.
 */
#ifndef NN_H
#define NN_H

#include <stdint.h>

#include "nn_consts.h" /* generated: constants shared with the Python model (the attention slope) */

/* ---- int8 scheme: fixed-point conventions ------------------------------------------------------
 * A fixed-point tensor holds x_real = x / 2^frac ("Q frac").  Stored activations are int16
 * saturated to +-32767 (never -32768, so negation is always defined); values that feed a
 * nonlinearity directly stay int32.  Probabilities and the GRU state are Q15 (32768 = 1.0).   */
#define NN_Q15_ONE 32768
#define NN_ACT_MAX 32767

/* int8 matrices are "packed" uint32 words (written by export/codegen.py with toolchain/host.py
 * pack_int8): the rows split into groups of 8 (the last group of a matrix holds the rest, n_out
 * mod 8 rows), each group stored column by column, a column as ceil(rows / 4) words of four rows
 * (row 4k + b of the group in bits 8b..8b+7 of word k), each weight as the byte w + 128 (a
 * missing row's byte is 128, weight 0).  The GRU packs each gate's block of rows (r, z, n) on its
 * own.  Why: one pass of the kernel (dense_int8.c) loads each input once for eight rows and four
 * weights with one word load, and the offset binary makes every byte's sum share one correction
 * (nn_fixed.h). */

/* ---- activations (act_f32.c: used by the f32 and w8a32 schemes) ---------------------------- */
void nn_elu_f32(float *x, int n);                       /* in place: x > 0 ? x : expm1(x) */
float nn_sigmoid_f32(float x);
float nn_tanh_f32(float x);
/* softmax over the masked entries of s[0..k); masked-out entries (and all, when none is set) get 0 */
void nn_softmax_masked_f32(float *s, const uint8_t *mask, int k);

/* ---- activations (act_int8.c) ---------------------------------------------------------------
 * x is Q frac (0 <= frac <= 24); results are Q15 unless stated.  Maximum errors, measured over
 * every int16 input at frac 8..15 by tests/test_export_intmath.py, are in export/README.md.    */
int32_t nn_exp_q15(int32_t x, int frac);                /* exp(x) for x <= 0; 1.0 for x >= 0 */
int32_t nn_sigmoid_q15(int32_t x, int frac);
int32_t nn_tanh_q15(int32_t x, int frac);
int32_t nn_elu_q(int32_t x, int frac);                  /* elu(x), result in the input's Q frac */
int32_t nn_leaky_relu_q(int32_t x);                     /* slope NN_LEAKY_SLOPE_Q15 below 0, same format */
/* alpha[j] = softmax over masked j of s (Q frac), in Q15; alpha[j] = 0 where mask[j] == 0 */
void nn_softmax_masked_q15(const int32_t *s, const uint8_t *mask, int k, int frac, int32_t *alpha);

/* ---- dense: y = W x + b  (dense_*.c) ---------------------------------------------------------- */
void nn_dense_f32(const float *w, const float *b, int n_out, int n_in, const float *x, float *y);
/* y[o] = scale[o] * sum_i w[o][i] x[i] + b[o]; b may be NULL */
void nn_dense_w8a32(const int8_t *w, const float *scale, const float *b, int n_out, int n_in,
                    const float *x, float *y);
/* acc = b[o] + sum_i w[o][i] x[i] (int32; the exporter proved it cannot overflow), then
 * y[o] = round(acc * mult[o] / 2^shift[o]) in the output Q format; w packed; b may be NULL */
void nn_dense_int8(const uint32_t *w, const int32_t *b, const int32_t *mult, const uint8_t *shift,
                   int n_out, int n_in, const int16_t *x, int32_t *y);

/* ---- graph attention: the receiver's half of one EdgeGAT layer (gat_*.c) -----------------------
 * h = elu(m_own + sum_j alpha_j m_nbr[j] + U ebar),  ebar = sum_j alpha_j e[j],
 * alpha = softmax_j over masked j of leaky_relu(a_dst.m_own + a_src.m_nbr[j] + u_a.e[j]), with
 * slope NN_LEAKY_SLOPE_F32 below zero (NN_LEAKY_SLOPE_Q15 in the int8 scheme).
 * This is trainer/actor.py's EdgeGAT folded at export: sum_j alpha_j U e_j = U ebar (one H x E
 * projection per layer instead of one per neighbour) and a_edge.(U e_j) = u_a.e_j, u_a = U^T a_edge.
 * m_nbr holds k_max row pointers, m_nbr[j] neighbour j's message ([hidden]), read only where mask[j]
 * (a board points them into its message cache: no gathered copy); edge is [k_max][edge_dim]; ebar
 * ([edge_dim]) and score_buf ([k_max]) are scratch.  The int8 op takes k_max <= NN_GAT_K_MAX (it lists the neighbours on its stack). */
#define NN_GAT_K_MAX 16 /* the contract's K_MAX; policy.c checks it */
typedef struct {
    int hidden, edge_dim;
    const float *u;                          /* [hidden][edge_dim] edge projection, no bias */
    const float *a_dst, *a_src;              /* [hidden] */
    const float *u_a;                        /* [edge_dim] U^T a_edge */
} nn_gat_f32_params;

typedef struct {
    int hidden, edge_dim;
    const int8_t *u;
    const float *u_scale;                    /* [hidden] per output channel */
    const int8_t *a_dst, *a_src, *u_a;
    const float *a_scale;                    /* [3] one scale per attention row: dst, src, u_a */
} nn_gat_w8a32_params;

typedef struct {
    int hidden, edge_dim;
    const uint32_t *u;                       /* packed */
    const int32_t *u_mult;                   /* U ebar requantized into the message format */
    const uint8_t *u_shift;
    const int8_t *a_dst, *a_src, *u_a;
    const int32_t *a_mult;                   /* [3] the three dot products into the score format */
    const uint8_t *a_shift;                  /* [3] */
    int msg_frac;                            /* messages and U ebar: Q msg_frac */
    int score_frac;                          /* attention scores: Q score_frac */
    int out_frac;                            /* elu input and output: Q out_frac */
} nn_gat_int8_params;                        /* edges: int32, Q POLICY_Q_EDGE, |e| < 2^18 */

/* acc[c] += sum over masked j < k of alpha[j] rows[j][c] (c < n), in j order: the attention-weighted
 * sums of the float schemes' GAT (gat_f32.c) */
void nn_weighted_sum_f32(const float *alpha, const uint8_t *mask, int k, const float *rows, int n, float *acc);
/* the same over row pointers: acc[c] += sum over masked j < k of alpha[j] rows[j][c] */
void nn_weighted_rows_f32(const float *alpha, const uint8_t *mask, int k, const float *const *rows, int n,
                          float *acc);
void nn_gat_receive_f32(const nn_gat_f32_params *p, const float *m_own, const float *const *m_nbr,
                        const float *edge, const uint8_t *mask, int k_max, float *h,
                        float *ebar, float *score_buf);
void nn_gat_receive_w8a32(const nn_gat_w8a32_params *p, const float *m_own, const float *const *m_nbr,
                          const float *edge, const uint8_t *mask, int k_max, float *h,
                          float *ebar, float *score_buf);
void nn_gat_receive_int8(const nn_gat_int8_params *p, const int16_t *m_own, const int16_t *const *m_nbr,
                         const int32_t *edge, const uint8_t *mask, int k_max, int16_t *h,
                         int32_t *ebar, int32_t *score_buf);

/* ---- GRU cell, torch.nn.GRUCell semantics, gate order (r, z, n) (gru_*.c) ------------------------
 * r = sig(Wir x + bir + Whr h + bhr), z = sig(Wiz x + biz + Whz h + bhz),
 * n = tanh(Win x + bin + r (Whn h + bhn)), h' = (1 - z) n + z h.
 * h is updated in place; h_new ([hidden]) is scratch. */
typedef struct {
    int hidden, in_dim;
    const float *w_ih, *w_hh;                /* [3 hidden][in_dim], [3 hidden][hidden] */
    const float *b_ih, *b_hh;                /* [3 hidden] */
} nn_gru_f32_params;

typedef struct {
    int hidden, in_dim;
    const int8_t *w_ih, *w_hh;
    const float *s_ih, *s_hh;                /* [3 hidden] per-row scales */
    const float *b_ih, *b_hh;
} nn_gru_w8a32_params;

typedef struct {
    int hidden, in_dim;
    const uint32_t *w_ih, *w_hh;             /* packed, each gate's rows on their own */
    const int32_t *b_ih, *b_hh;              /* at the scale of their accumulators */
    const int32_t *m_ih, *m_hh;              /* requantization into the gate formats */
    const uint8_t *s_ih, *s_hh;
    int gate_frac[3];                        /* pre-activation Q formats of r, z, n */
} nn_gru_int8_params;                        /* x: any Q format (folded into m_ih); h: Q15 */

void nn_gru_f32(const nn_gru_f32_params *p, const float *x, float *h, float *h_new);
void nn_gru_w8a32(const nn_gru_w8a32_params *p, const float *x, float *h, float *h_new);
void nn_gru_int8(const nn_gru_int8_params *p, const int16_t *x, int16_t *h, int16_t *h_new);

#endif /* NN_H */
