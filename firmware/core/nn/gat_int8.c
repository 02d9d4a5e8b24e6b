/*
 * gat_int8.c - the receiver's half of one edge-aware attention layer in integers, folded form
 * (gat_f32.c): scores from a_dst . m_own + a_src . m_j + u_a . e_j, then h = elu(m_own +
 * sum_j alpha_j m_j + U ebar) with ebar = sum_j alpha_j e_j.
 *
 * Formats: messages and U ebar share Q msg_frac (a plain int32 add), scores are Q score_frac,
 * attention weights Q15, the elu input/output Q out_frac.  Edge features are int32 at Q
 * edge_frac, EDGE_BITS (19) wide: the spring features the policy steers by are small, and int16
 * edges cost as much action error as all the weights (export/README.md).  The three score dot
 * products carry different weight scales, so each is requantized into the score format on its
 * own before they are added; the exporter bounds each below 2^29 so the sum cannot overflow.
 */
#include "nn.h"
#include "nn_fixed.h"

/* The per-neighbour sums run through four small kernels: the score dot products of four
 * neighbours at a time (each attention weight is loaded once for four neighbours), and the
 * attention-weighted sums over a list of (alpha_j, row of neighbour j) terms, several columns a
 * pass.  On the Cortex-M0+ they are in assembly (gcc spills the accumulators and re-materialises
 * register offsets: 9 to 17 cycles a term, measured, against 4.75 to 10 by hand); the C versions
 * below the assembly are the same functions for every other target. */
typedef struct {
    int32_t coef;                            /* alpha_j, never 0 but in the terminating entry */
    const void *row;                         /* neighbour j's row: int16 message or int32 edge */
} nn_term;

/* out[t] = sum_i a[i] rows[t][i], t < 4 (int16 or int32 rows).  The exporter bounds
 * sum |a| |x| below 2^31 over the input ranges, as for every weight row, so the int32 sums are
 * exact in any order. */
void nn_gat_dot4_s16(const int8_t *a, const int16_t *const rows[4], int n, int32_t out[4]);
void nn_gat_dot4_s32(const int8_t *a, const int32_t *const rows[4], int n, int32_t out[4]);
/* out[c] = sum over the terms of coef row[off + c], c < 8, int16 rows (off in bytes) */
void nn_gat_wsum8_s16(const nn_term *terms, int off, int32_t out[8]);
/* the split sums of int32 rows, c < 4: out[c] = sum coef (row[c] >> 8), out[4 + c] =
 * sum coef (row[c] & 255) (off in bytes) */
void nn_gat_wsum4_s32(const nn_term *terms, int off, int32_t out[8]);

#if defined(__thumb__) && defined(__ARM_ARCH_6M__) && !defined(NN_PORTABLE_C)
/* Cortex-M0+.  dot4: r0 a, r4-r7 the four rows, r1 a[i], r2 product, r8-r11 the sums; a block
 * of 4 columns is 3 + 4 x 5 cycles a column (LDRB + SXTB, then LDRH + SXTH, MULS, ADD a row; an
 * int32 row LDR, MULS, ADD) and 8 of pointer steps and loop.  wsum: the terms are walked with
 * LDM (coef and row in 3 cycles) until the 0 coef; lr holds the column offset. */
#define NN_GAT_DOT4(name, rload, rstep)                                                           \
    NN_ASM_ENTRY(name)                                                                            \
    "    ldr r4, [r1, #0]\n"                                                                      \
    "    ldr r5, [r1, #4]\n"                                                                      \
    "    ldr r6, [r1, #8]\n"                                                                      \
    "    ldr r7, [r1, #12]\n"                                                                     \
    "    adds r1, r0, r2\n"                                                                       \
    "    push {r1, r3}\n"                /* the end of a, out */                                  \
    "    movs r1, #3\n"                                                                           \
    "    bics r2, r1\n"                                                                           \
    "    adds r2, r0, r2\n"                                                                       \
    "    mov ip, r2\n"                   /* the end of the whole 4-column blocks */               \
    "    movs r1, #0\n"                                                                           \
    "    mov r8, r1\n"                                                                            \
    "    mov r9, r1\n"                                                                            \
    "    mov r10, r1\n"                                                                           \
    "    mov r11, r1\n"                                                                           \
    "    cmp r0, ip\n"                                                                            \
    "    beq 2f\n"                                                                                \
    "1:\n"                                                                                        \
    "    nn_gcol " rload ", 0\n"                                                                  \
    "    nn_gcol " rload ", 1\n"                                                                  \
    "    nn_gcol " rload ", 2\n"                                                                  \
    "    nn_gcol " rload ", 3\n"                                                                  \
    "    adds r0, #4\n"                                                                           \
    "    adds r4, #4*" rstep "\n"                                                                 \
    "    adds r5, #4*" rstep "\n"                                                                 \
    "    adds r6, #4*" rstep "\n"                                                                 \
    "    adds r7, #4*" rstep "\n"                                                                 \
    "    cmp r0, ip\n"                                                                            \
    "    bne 1b\n"                                                                                \
    "2:\n"                                                                                        \
    "    ldr r2, [sp]\n"                                                                          \
    "    mov ip, r2\n"                                                                            \
    "    cmp r0, ip\n"                                                                            \
    "    beq 4f\n"                                                                                \
    "3:\n"                                                                                        \
    "    nn_gcol " rload ", 0\n"                                                                  \
    "    adds r0, #1\n"                                                                           \
    "    adds r4, #" rstep "\n"                                                                   \
    "    adds r5, #" rstep "\n"                                                                   \
    "    adds r6, #" rstep "\n"                                                                   \
    "    adds r7, #" rstep "\n"                                                                   \
    "    cmp r0, ip\n"                                                                            \
    "    bne 3b\n"                                                                                \
    "4:\n"                                                                                        \
    "    pop {r1, r3}\n"                                                                          \
    "    mov r2, r8\n"                                                                            \
    "    str r2, [r3, #0]\n"                                                                      \
    "    mov r2, r9\n"                                                                            \
    "    str r2, [r3, #4]\n"                                                                      \
    "    mov r2, r10\n"                                                                           \
    "    str r2, [r3, #8]\n"                                                                      \
    "    mov r2, r11\n"                                                                           \
    "    str r2, [r3, #12]\n"                                                                     \
    NN_ASM_EXIT(name)

__asm__(
    "    .pushsection .text.nn_gat_kernels,\"ax\",%progbits\n"
    "    .syntax unified\n"
    "    .thumb\n"
    "    .balign 4\n"
    /* dot4, one column c: a[c] sign-extended into r1, then row k's element c into the sum of k */
    "    .macro nn_gcol rload, c\n"
    "    ldrb r1, [r0, #\\c]\n"
    "    sxtb r1, r1\n"
    "    nn_grow_\\rload r4, r8, \\c\n"
    "    nn_grow_\\rload r5, r9, \\c\n"
    "    nn_grow_\\rload r6, r10, \\c\n"
    "    nn_grow_\\rload r7, r11, \\c\n"
    "    .endm\n"
    "    .macro nn_grow_h16 row, acc, c\n"   /* LDRH has the immediate offset LDRSH lacks */
    "    ldrh r2, [\\row, #2*\\c]\n"
    "    sxth r2, r2\n"
    "    muls r2, r1, r2\n"
    "    add \\acc, r2\n"
    "    .endm\n"
    "    .macro nn_grow_w32 row, acc, c\n"
    "    ldr r2, [\\row, #4*\\c]\n"
    "    muls r2, r1, r2\n"
    "    add \\acc, r2\n"
    "    .endm\n"
    NN_GAT_DOT4("nn_gat_dot4_s16", "h16", "2")
    NN_GAT_DOT4("nn_gat_dot4_s32", "w32", "4")

    /* wsum8_s16: r0 terms, r2 coef, r3 row, r1 element, r4-r7 and r8-r11 the 8 sums: per term
     * 3 (LDM) + 2 (end) + 2 (offset) + 8 x 5 + 2 (branch) = 49 cycles, 6.1 a product */
    "    .macro nn_wcol c, add, acc\n"
    "    ldrh r1, [r3, #2*\\c]\n"
    "    sxth r1, r1\n"
    "    muls r1, r2, r1\n"
    "    \\add \\acc, r1\n"
    "    .endm\n"
    NN_ASM_ENTRY("nn_gat_wsum8_s16")
    "    push {r2}\n"                    /* out */
    "    mov lr, r1\n"                   /* the column offset */
    "    movs r4, #0\n"
    "    movs r5, #0\n"
    "    movs r6, #0\n"
    "    movs r7, #0\n"
    "    mov r8, r4\n"
    "    mov r9, r4\n"
    "    mov r10, r4\n"
    "    mov r11, r4\n"
    "1:\n"
    "    ldm r0!, {r2, r3}\n"
    "    cmp r2, #0\n"
    "    beq 2f\n"
    "    mov r1, lr\n"
    "    adds r3, r3, r1\n"
    "    nn_wcol 0, adds, r4\n"
    "    nn_wcol 1, adds, r5\n"
    "    nn_wcol 2, adds, r6\n"
    "    nn_wcol 3, adds, r7\n"
    "    nn_wcol 4, add, r8\n"
    "    nn_wcol 5, add, r9\n"
    "    nn_wcol 6, add, r10\n"
    "    nn_wcol 7, add, r11\n"
    "    b 1b\n"
    "2:\n"
    "    pop {r3}\n"
    "    str r4, [r3, #0]\n"
    "    str r5, [r3, #4]\n"
    "    str r6, [r3, #8]\n"
    "    str r7, [r3, #12]\n"
    "    mov r2, r8\n"
    "    str r2, [r3, #16]\n"
    "    mov r2, r9\n"
    "    str r2, [r3, #20]\n"
    "    mov r2, r10\n"
    "    str r2, [r3, #24]\n"
    "    mov r2, r11\n"
    "    str r2, [r3, #28]\n"
    NN_ASM_EXIT("nn_gat_wsum8_s16")

    /* wsum4_s32: r1 element (its low byte), r4 its high part, the hi sums in r5-r7, r8, the lo
     * sums in r9-r12: per term 9 + 4 x 8 = 41 cycles, 10.3 an element */
    "    .macro nn_ecol c, addh, hi, lo\n"
    "    ldr r1, [r3, #4*\\c]\n"
    "    asrs r4, r1, #8\n"
    "    uxtb r1, r1\n"
    "    muls r4, r2, r4\n"
    "    muls r1, r2, r1\n"
    "    \\addh \\hi, r4\n"
    "    add \\lo, r1\n"
    "    .endm\n"
    NN_ASM_ENTRY("nn_gat_wsum4_s32")
    "    push {r2}\n"                    /* out */
    "    mov lr, r1\n"                   /* the column offset */
    "    movs r5, #0\n"
    "    movs r6, #0\n"
    "    movs r7, #0\n"
    "    mov r8, r5\n"
    "    mov r9, r5\n"
    "    mov r10, r5\n"
    "    mov r11, r5\n"
    "    mov r12, r5\n"
    "1:\n"
    "    ldm r0!, {r2, r3}\n"
    "    cmp r2, #0\n"
    "    beq 2f\n"
    "    mov r1, lr\n"
    "    adds r3, r3, r1\n"
    "    nn_ecol 0, adds, r5, r9\n"
    "    nn_ecol 1, adds, r6, r10\n"
    "    nn_ecol 2, adds, r7, r11\n"
    "    nn_ecol 3, add, r8, r12\n"
    "    b 1b\n"
    "2:\n"
    "    pop {r3}\n"
    "    str r5, [r3, #0]\n"
    "    str r6, [r3, #4]\n"
    "    str r7, [r3, #8]\n"
    "    mov r2, r8\n"
    "    str r2, [r3, #12]\n"
    "    mov r2, r9\n"
    "    str r2, [r3, #16]\n"
    "    mov r2, r10\n"
    "    str r2, [r3, #20]\n"
    "    mov r2, r11\n"
    "    str r2, [r3, #24]\n"
    "    mov r2, r12\n"
    "    str r2, [r3, #28]\n"
    NN_ASM_EXIT("nn_gat_wsum4_s32")
    "    .popsection\n");

#else

/* one int8 row a against four rows of int16 (messages) or int32 (edges) elements */
#define NN_GAT_DOT4_C(name, elem)                                                                 \
    void name(const int8_t *a, const elem *const rows[4], int n, int32_t out[4])                  \
    {                                                                                             \
        int32_t s0 = 0, s1 = 0, s2 = 0, s3 = 0;                                                   \
        int i;                                                                                    \
        for (i = 0; i < n; ++i) {                                                                 \
            const int32_t ai = a[i];                                                              \
            s0 += ai * rows[0][i];                                                                \
            s1 += ai * rows[1][i];                                                                \
            s2 += ai * rows[2][i];                                                                \
            s3 += ai * rows[3][i];                                                                \
        }                                                                                         \
        out[0] = s0;                                                                              \
        out[1] = s1;                                                                              \
        out[2] = s2;                                                                              \
        out[3] = s3;                                                                              \
    }

NN_GAT_DOT4_C(nn_gat_dot4_s16, int16_t)
NN_GAT_DOT4_C(nn_gat_dot4_s32, int32_t)

void nn_gat_wsum8_s16(const nn_term *terms, int off, int32_t out[8])
{
    int c;
    for (c = 0; c < 8; ++c) {
        out[c] = 0;
    }
    for (; terms->coef != 0; ++terms) {
        const int16_t *m = (const int16_t *)((const char *)terms->row + off);
        for (c = 0; c < 8; ++c) {
            out[c] += terms->coef * m[c];
        }
    }
}

void nn_gat_wsum4_s32(const nn_term *terms, int off, int32_t out[8])
{
    int c;
    for (c = 0; c < 8; ++c) {
        out[c] = 0;
    }
    for (; terms->coef != 0; ++terms) {
        const int32_t *e = (const int32_t *)((const char *)terms->row + off);
        for (c = 0; c < 4; ++c) {
            out[c] += terms->coef * (e[c] >> 8);
            out[4 + c] += terms->coef * (int32_t)((uint32_t)e[c] & 0xFFu);
        }
    }
}

#endif

/* sum_i a[i] x[i] of an int8 row and an int16 vector (the receiver's own score term) */
static int32_t dot_q(const int8_t *a, const int16_t *x, int n)
{
    int32_t acc = 0;
    int i;
    for (i = 0; i < n; ++i) {
        acc += (int32_t)a[i] * x[i];
    }
    return acc;
}

/* The attention-weighted sums.  Terms with alpha_j = 0 are left out of the lists, which is exact
 * (the term is 0) and reads no masked-out row (alpha is 0 there).  The softmax rounds each alpha_j
 * up by at most 1/2, so sum_j alpha_j <= 2^15 + k/2 (k <= NN_GAT_K_MAX), which bounds them:
 *   messages, |m| <= 32767: |sum_j alpha_j m_j| <= (2^15 + k/2) 32767 < 2^31, partial sums
 *     included, so the int32 sums are exact;
 *   edges, |e| < 2^18: a term can need 34 bits, so e = 2^8 hi + lo (0 <= lo < 256) is summed in
 *     two parts, |sum alpha hi| < 2^26, sum alpha lo < 2^24, recombined by round_q15_split. */

/* round(total / 2^15) of total = 2^8 hi + lo = 2^15 (hi >> 7) + 2^8 (hi & 127) + lo, without
 * forming the 2^34-wide total */
static int32_t round_q15_split(int32_t hi, int32_t lo)
{
    return (hi >> 7) + ((((hi & 127) << 8) + lo + ((int32_t)1 << 14)) >> 15);
}

/* terms: the neighbours j < k_end with alpha_j != 0, row = rows[j] (the messages, by pointer) or,
 * rows NULL, base + j stride (the edges, one array); closed by a 0 */
static void make_terms(nn_term *terms, const int32_t *alpha, int k_end, const int16_t *const *rows,
                       const void *base, long stride_bytes)
{
    int j;
    for (j = 0; j < k_end; ++j) {
        if (alpha[j] != 0) {
            terms->coef = alpha[j];
            terms->row = rows ? (const void *)rows[j] : (const void *)((const char *)base + j * stride_bytes);
            ++terms;
        }
    }
    terms->coef = 0;
}

/* the score of neighbours rows[0..n) (n <= 4; the kernels' unused slots repeat rows[0]) */
static void scores(const nn_gat_int8_params *p, int32_t s_dst, const int16_t *mrow[4],
                   const int32_t *erow[4], const int *jrow, int n, int32_t *alpha)
{
    int32_t d16[4], d32[4];
    int t;
    for (t = n; t < 4; ++t) {
        mrow[t] = mrow[0];
        erow[t] = erow[0];
    }
    nn_gat_dot4_s16(p->a_src, mrow, p->hidden, d16);
    nn_gat_dot4_s32(p->u_a, erow, p->edge_dim, d32);
    for (t = 0; t < n; ++t) {
        /* each of the three terms is below 2^29 (the exporter): the sum cannot overflow */
        const int32_t s = s_dst + nn_requant(d16[t], p->a_mult[1], p->a_shift[1])
                          + nn_requant(d32[t], p->a_mult[2], p->a_shift[2]);
        alpha[jrow[t]] = nn_leaky_relu_q(s);
    }
}

void nn_gat_receive_int8(const nn_gat_int8_params *p, const int16_t *m_own, const int16_t *const *m_nbr,
                         const int32_t *edge, const uint8_t *mask, int k_max, int16_t *h,
                         int32_t *ebar, int32_t *alpha)
{
    const int H = p->hidden, E = p->edge_dim, shift_out = p->out_frac - p->msg_frac;
    const int32_t s_dst = nn_requant(dot_q(p->a_dst, m_own, H), p->a_mult[0], p->a_shift[0]);
    const int16_t *mrow[4];
    const int32_t *erow[4];
    int jrow[4], n = 0, j, c, k_end = 0; /* one past the last neighbour present */
    nn_term terms[NN_GAT_K_MAX + 1];
    int32_t out[NN_PACK_ROWS], uq[NN_PACK_ROWS];
    nn_rq q;

    if (k_max > NN_GAT_K_MAX) {
        k_max = NN_GAT_K_MAX; /* outside the contract (nn.h): never past the term list */
    }
    /* the scores, four present neighbours at a time */
    for (j = 0; j < k_max; ++j) {
        alpha[j] = 0;
        if (mask[j]) {
            k_end = j + 1;
            mrow[n] = m_nbr[j];
            erow[n] = edge + (long)j * E;
            jrow[n++] = j;
            if (n == 4) {
                scores(p, s_dst, mrow, erow, jrow, n, alpha);
                n = 0;
            }
        }
    }
    if (n > 0) {
        scores(p, s_dst, mrow, erow, jrow, n, alpha);
    }
    /* alpha (score_buf) from here on: the attention weights, Q15, 0 where masked */
    nn_softmax_masked_q15(alpha, mask, k_max, p->score_frac, alpha);

    /* ebar = round(sum_j alpha_j e_j / 2^15), four columns a pass */
    make_terms(terms, alpha, k_end, (const int16_t *const *)0, edge, (long)E * (long)sizeof(int32_t));
    for (c = 0; c < E; c += 4) {
        int r;
        if (c + 4 <= E) {
            nn_gat_wsum4_s32(terms, c * (int)sizeof(int32_t), out);
        } else { /* the last edge_dim % 4 columns */
            for (r = 0; c + r < E; ++r) {
                const nn_term *t;
                int32_t hi = 0, lo = 0;
                for (t = terms; t->coef != 0; ++t) {
                    const int32_t v = ((const int32_t *)t->row)[c + r];
                    hi += t->coef * (v >> 8);
                    lo += t->coef * (int32_t)((uint32_t)v & 0xFFu);
                }
                out[r] = hi;
                out[4 + r] = lo;
            }
        }
        for (r = 0; r < 4 && c + r < E; ++r) {
            ebar[c + r] = round_q15_split(out[r], out[4 + r]);
        }
    }

    /* h = elu(m_own + U ebar + round(sum_j alpha_j m_j / 2^15)): a packed group of U's rows (U
     * ebar requantized, no bias) and the same 8 columns of the weighted sum at a time */
    make_terms(terms, alpha, k_end, m_nbr, (const void *)0, 0);
    q.corr = nn_corr32(ebar, E);
    q.bias = (const int32_t *)0;
    q.y = uq;
    for (c = 0; c < H; c += NN_PACK_ROWS) {
        const int rows = H - c < NN_PACK_ROWS ? H - c : NN_PACK_ROWS;
        int r;
        q.mult = p->u_mult + c;
        q.shift = p->u_shift + c;
        nn_group_q32(p->u + NN_PACK_AT(c, E), ebar, E, rows, &q);
        if (rows == NN_PACK_ROWS) {
            nn_gat_wsum8_s16(terms, c * (int)sizeof(int16_t), out);
        } else { /* the last hidden % 8 columns */
            const nn_term *t;
            for (r = 0; r < rows; ++r) {
                out[r] = 0;
                for (t = terms; t->coef != 0; ++t) {
                    out[r] += t->coef * ((const int16_t *)t->row)[c + r];
                }
            }
        }
        for (r = 0; r < rows; ++r) {
            /* |out| < 2^30 + 2^20: adding the rounding half cannot overflow */
            const int32_t pre = (int32_t)m_own[c + r] + nn_sat16(uq[r])
                                + ((out[r] + ((int32_t)1 << 14)) >> 15);
            h[c + r] = nn_sat16(nn_elu_q_inline(nn_rescale(pre, shift_out), p->out_frac));
        }
    }
}
