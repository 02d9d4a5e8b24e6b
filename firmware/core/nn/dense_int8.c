/*
 * dense_int8.c - y = W x + b in integers: int8 weights (stored packed, nn.h), int16 inputs,
 * int32 accumulator; and the multiply-accumulate kernels every int8 op shares (nn_fixed.h).
 *
 * The bias is stored at the accumulator's scale (weight scale x input scale), so it is added
 * before the single requantization into the output format.  The exporter bounds
 * |b| + sum |w| * 32767 below 2^31 for every row, so the accumulator cannot overflow whatever
 * the input.
 *
 * The word trick.  A packed word W holds four rows' offset-binary weights u_b = w_b + 128 (byte b),
 * W = sum_b u_b 2^(8b).  Multiplying whole shifted words, W >> 8k (k = 0..3: the bytes k..3, no
 * masking), by x and summing over the columns i gives, modulo 2^32,
 *     A'_k = sum_i (W_i >> 8k) x_i = sum_{b >= k} 2^(8(b-k)) A_b,   A_b = sum_i u_b,i x_i,
 * from which each row's sum comes back exactly: A_3 = A'_3, A_k = A'_k - 2^8 A'_(k+1) (mod 2^32).
 * Four multiplies and three shifts per word, where extracting each byte would cost a masking
 * instruction (or a byte load) more per weight.  Everything is linear modulo 2^32, so the rows'
 * starting values c_b = bias_b - corr enter the same way (v_3 = c_3, v_k = c_k + 2^8 v_(k+1)),
 * and A_b + c_b = bias_b + sum_i w_b,i x_i is the true accumulator, exact once back in int32.
 */
#include "nn.h"
#include "nn_fixed.h"

/* acc[r] = sum_i w[i][r] x[i] + bias[r] for a group of `rows` rows (packed: ceil(rows / 4) words a
 * column), then y[r] = nn_requant(acc[r]): the portable form of the kernels (nn_fixed.h), for
 * int16 (x32 = 0) or int32 x; one pass per word of four rows, with the word trick above (the
 * bytes of missing rows, 128, only feed sums that are dropped). */
static void dot_rows(const uint32_t *w, const void *x, int x32, int n, int rows, const nn_rq *q)
{
    const int words = (rows + 3) / 4;
    uint32_t acc[NN_PACK_ROWS];
    int r, i;
    for (r = 0; r < NN_PACK_ROWS; r += 4) {
        uint32_t a0 = 0, a1 = 0, a2 = 0, a3 = 0;
        const uint32_t *col = w + r / 4;
        if (r >= rows) {
            break;
        }
        for (i = 0; i < n; ++i, col += words) {
            /* x modulo 2^32 (nn_fixed.h) */
            const uint32_t xi = x32 ? (uint32_t)((const int32_t *)x)[i]
                                    : (uint32_t)(int32_t)((const int16_t *)x)[i];
            a0 += *col * xi;
            a1 += (*col >> 8) * xi;
            a2 += (*col >> 16) * xi;
            a3 += (*col >> 24) * xi;
        }
        acc[r] = a0 - (a1 << 8);
        acc[r + 1] = a1 - (a2 << 8);
        acc[r + 2] = a2 - (a3 << 8);
        acc[r + 3] = a3;
    }
    for (r = 0; r < rows; ++r) {
        acc[r] += (q->bias ? (uint32_t)q->bias[r] : 0u) - q->corr;
        q->y[r] = nn_requant((int32_t)acc[r], q->mult[r], q->shift[r]);
    }
}

int32_t nn_requant_call(int32_t acc, int32_t mult, int shift)
{
    return nn_requant(acc, mult, shift);
}

#if defined(__thumb__) && defined(__ARM_ARCH_6M__) && !defined(NN_PORTABLE_C)
/* ---- Cortex-M0+ (RP2040): nn_dot_q and nn_dot_q32 in assembly ---------------------------------
 * gcc (-Os and -O3 alike) does not keep eight accumulators, the two pointers and the loaded x in
 * registers: it spills, or re-materialises the register offset of LDRSH/LDRSB for every load.
 * By hand a column of eight rows is 3 cycles for x (LDRH with an immediate offset and SXTH;
 * LDR for an int32 x) and 2 x 13 for the two words of weights (LDR; then LSRS, MULS, ADD for
 * bytes 3, 2, 1 and MULS, ADD for byte 0, the word trick above): 29 cycles, 3.6 a MAC, where one
 * LDRB, MULS and ADD a weight would be 4.4; plus 6 cycles of pointer steps and loop a block of
 * 8 columns (4 for int32 x; the rest one column at a time).  Registers: r0 w, r1 x, r2 the word,
 * r3 x[i], r4 the product, r5-r8 the sums A'_0..3 of rows 0-3, r9-r12 those of rows 4-7, lr the
 * end of the whole blocks; q and the end of x wait on the stack.  The requantization
 * (nn_requant's shift > 32 case, nn_mul_hi_pos in 17 instructions) follows for the eight sums,
 * unrolled, and calls nn_requant_call for the rare shift <= 32.  The C below is the same
 * function for every other target (and for NN_PORTABLE_C). */
typedef char nn_require_rq_layout[sizeof(void *) == 4 && sizeof(nn_rq) == 20 ? 1 : -1];

#define NN_DOT_ASM(name, xload, xstep, body, cols)                                               \
    NN_ASM_ENTRY(name)                                                                            \
    "    lsls r2, r2, #" xstep "\n"      /* n in bytes of x */                                    \
    "    adds r4, r1, r2\n"                                                                       \
    "    push {r3, r4}\n"                /* q, the end of x */                                    \
    "    lsrs r2, r2, #" xstep "+" cols "\n"                                                      \
    "    lsls r2, r2, #" xstep "+" cols "\n"                                                      \
    "    adds r2, r1, r2\n"                                                                       \
    "    mov lr, r2\n"                   /* the end of the whole blocks of columns */             \
    "    nn_init\n"                                                                               \
    "    cmp r1, lr\n"                                                                            \
    "    bne 1f\n"                                                                                \
    "    b 2f\n"                                                                                  \
    "1:\n"                                                                                        \
    body                                                                                          \
    "    adds r0, #8<<" cols "\n"                                                                 \
    "    adds r1, #1<<(" xstep "+" cols ")\n"                                                     \
    "    cmp r1, lr\n"                                                                            \
    "    beq 2f\n"                      /* B, not BNE: the block is beyond BNE's reach */        \
    "    b 1b\n"                                                                                  \
    "2:\n"                                                                                        \
    "    ldr r2, [sp, #4]\n"                                                                      \
    "    mov lr, r2\n"                                                                            \
    "    cmp r1, lr\n"                                                                            \
    "    beq 4f\n"                                                                                \
    "3:\n"                                                                                        \
    "    nn_col " xload ", 0\n"                                                                   \
    "    adds r0, #8\n"                                                                           \
    "    adds r1, #1<<" xstep "\n"                                                                \
    "    cmp r1, lr\n"                                                                            \
    "    bne 3b\n"                                                                                \
    "4:\n"                                                                                        \
    "    b nn_dot_requant\n"                                                                      \
    "    .size " name ", . - " name "\n"

__asm__(
    "    .pushsection .text.nn_dot_q,\"ax\",%progbits\n"
    "    .syntax unified\n"
    "    .thumb\n"
    "    .balign 4\n"
    /* one word of four weights (byte offset o of the group) into the sums s0..s3 (A'_0..3):
     * add0..add3: ADDS for a low register, ADD (no flags, same cycle) for a high one */
    "    .macro nn_word o, s0, s1, s2, s3, add0, add1, add2, add3\n"
    "    ldr r2, [r0, #\\o]\n"
    "    lsrs r4, r2, #24\n"
    "    muls r4, r3, r4\n"
    "    \\add3 \\s3, r4\n"
    "    lsrs r4, r2, #16\n"
    "    muls r4, r3, r4\n"
    "    \\add2 \\s2, r4\n"
    "    lsrs r4, r2, #8\n"
    "    muls r4, r3, r4\n"
    "    \\add1 \\s1, r4\n"
    "    muls r2, r3, r2\n"
    "    \\add0 \\s0, r2\n"
    "    .endm\n"
    /* one column c: x[c] into r3, then its two words */
    "    .macro nn_col xload, c\n"
    "    nn_x_\\xload \\c\n"
    "    nn_word 8*\\c, r5, r6, r7, r8, adds, adds, adds, add\n"
    "    nn_word 8*\\c+4, r9, r10, r11, r12, add, add, add, add\n"
    "    .endm\n"
    "    .macro nn_x_h16 c\n"            /* int16 x: LDRH has the immediate offset LDRSH lacks */
    "    ldrh r3, [r1, #2*\\c]\n"
    "    sxth r3, r3\n"
    "    .endm\n"
    "    .macro nn_x_w32 c\n"
    "    ldr r3, [r1, #4*\\c]\n"
    "    .endm\n"
    /* the sums start at v_k = c_k + 2^8 v_(k+1), c_r = bias[r] - corr (or -corr without a bias),
     * for each half; r3 = q on entry */
    "    .macro nn_init\n"
    "    ldr r2, [r3, #16]\n"            /* corr */
    "    ldr r3, [r3, #4]\n"             /* bias */
    "    cmp r3, #0\n"
    "    beq 5f\n"
    "    ldr r4, [r3, #28]\n"
    "    subs r4, r4, r2\n"
    "    mov r12, r4\n"                  /* v7 */
    "    ldr r5, [r3, #24]\n"
    "    subs r5, r5, r2\n"
    "    lsls r4, r4, #8\n"
    "    adds r4, r4, r5\n"
    "    mov r11, r4\n"                  /* v6 */
    "    ldr r5, [r3, #20]\n"
    "    subs r5, r5, r2\n"
    "    lsls r4, r4, #8\n"
    "    adds r4, r4, r5\n"
    "    mov r10, r4\n"                  /* v5 */
    "    ldr r5, [r3, #16]\n"
    "    subs r5, r5, r2\n"
    "    lsls r4, r4, #8\n"
    "    adds r4, r4, r5\n"
    "    mov r9, r4\n"                   /* v4 */
    "    ldr r4, [r3, #12]\n"
    "    subs r4, r4, r2\n"
    "    mov r8, r4\n"                   /* v3 */
    "    ldr r7, [r3, #8]\n"
    "    subs r7, r7, r2\n"
    "    lsls r4, r4, #8\n"
    "    adds r7, r7, r4\n"              /* v2 */
    "    ldr r6, [r3, #4]\n"
    "    subs r6, r6, r2\n"
    "    lsls r4, r7, #8\n"
    "    adds r6, r6, r4\n"              /* v1 */
    "    ldr r5, [r3, #0]\n"
    "    subs r5, r5, r2\n"
    "    lsls r4, r6, #8\n"
    "    adds r5, r5, r4\n"              /* v0 */
    "    b 6f\n"
    "5:\n"
    "    negs r2, r2\n"                  /* c = -corr */
    "    mov r8, r2\n"
    "    mov r12, r2\n"
    "    lsls r4, r2, #8\n"
    "    adds r7, r4, r2\n"
    "    mov r11, r7\n"
    "    lsls r4, r7, #8\n"
    "    adds r6, r4, r2\n"
    "    mov r10, r6\n"
    "    lsls r4, r6, #8\n"
    "    adds r5, r4, r2\n"
    "    mov r9, r5\n"
    "6:\n"
    "    .endm\n"
    /* int16 x: blocks of 8 columns (64 bytes of weights, within LDR's offset range); the int32
     * x of nn_dot_q32 (20 columns, the attention's U) blocks of 4 */
    NN_DOT_ASM("nn_dot_q", "h16", "1",
               "    nn_col h16, 0\n    nn_col h16, 1\n    nn_col h16, 2\n    nn_col h16, 3\n"
               "    nn_col h16, 4\n    nn_col h16, 5\n    nn_col h16, 6\n    nn_col h16, 7\n", "3")
    NN_DOT_ASM("nn_dot_q32", "w32", "2",
               "    nn_col w32, 0\n    nn_col w32, 1\n    nn_col w32, 2\n    nn_col w32, 3\n", "2")
    /* The shared tail.  The rows' sums A_k = A'_k - 2^8 A'_(k+1) are recovered and pushed
     * (acc[0] lowest), then y[r] = nn_requant(acc[r], mult[r], shift[r]) for r = 0..7, unrolled
     * (the immediate offsets of r spare the pointer steps): each result overwrites its sum on
     * the stack and the eight are copied to y with POP/STM.  Per row: 6 cycles of loads, 2 to
     * test shift > 32 (SUBS sets the sign), 17 for nn_mul_hi_pos's hi, 3 for the rounding and 2
     * to store: 30.  The rounding: floor((hi + 2^k) / 2^(k+1)) = (floor(hi / 2^k) + 1) >> 1 for
     * k = shift - 33 (floors by powers of two compose), three instructions. */
    "    .macro nn_rq_row r\n"
    "    ldr r4, [sp, #4*\\r]\n"          /* acc */
    "    ldr r5, [r6, #4*\\r]\n"          /* mult, 2^30 <= mult < 2^31 */
    "    ldrb r3, [r7, #\\r]\n"           /* shift */
    "    subs r3, #33\n"
    "    bpl 1f\n"
    "    adds r3, #33\n"                 /* shift <= 32: in C */
    "    movs r0, r4\n"
    "    movs r1, r5\n"
    "    movs r2, r3\n"
    "    bl nn_requant_call\n"
    "    movs r4, r0\n"
    "    b 2f\n"
    "1:\n"
    /* hi = floor(acc mult / 2^32), nn_mul_hi_pos's steps */
    "    uxth r0, r4\n"                  /* a0 */
    "    asrs r4, r4, #16\n"             /* a1 */
    "    uxth r1, r5\n"                  /* b0 */
    "    lsrs r5, r5, #16\n"             /* b1 */
    "    movs r2, r0\n"
    "    muls r2, r1, r2\n"              /* a0 b0 */
    "    lsrs r2, r2, #16\n"
    "    muls r0, r5, r0\n"              /* a0 b1 */
    "    adds r0, r0, r2\n"              /* u */
    "    uxth r2, r0\n"
    "    lsrs r0, r0, #16\n"
    "    muls r1, r4, r1\n"              /* a1 b0 */
    "    adds r1, r1, r2\n"              /* v */
    "    asrs r1, r1, #16\n"
    "    muls r4, r5, r4\n"              /* a1 b1 */
    "    adds r4, r4, r0\n"
    "    adds r4, r4, r1\n"              /* hi */
    "    asrs r4, r3\n"
    "    adds r4, #1\n"
    "    asrs r4, r4, #1\n"
    "2:\n"
    "    str r4, [sp, #4*\\r]\n"
    "    .endm\n"
    /* four sums A'_0..3 in r0-r3 to A_0..3 (r4 scratch) */
    "    .macro nn_unword\n"
    "    lsls r4, r1, #8\n"
    "    subs r0, r0, r4\n"
    "    lsls r4, r2, #8\n"
    "    subs r1, r1, r4\n"
    "    lsls r4, r3, #8\n"
    "    subs r2, r2, r4\n"
    "    .endm\n"
    "    .type nn_dot_requant, %function\n"
    "    .thumb_func\n"
    "nn_dot_requant:\n"
    "    mov r0, r9\n"
    "    mov r1, r10\n"
    "    mov r2, r11\n"
    "    mov r3, r12\n"
    "    nn_unword\n"
    "    ldr r4, [sp, #0]\n"             /* q */
    "    mov r9, r4\n"
    "    add sp, #8\n"
    "    push {r0, r1, r2, r3}\n"        /* acc[4..7] */
    "    movs r0, r5\n"
    "    movs r1, r6\n"
    "    movs r2, r7\n"
    "    mov r3, r8\n"
    "    nn_unword\n"
    "    push {r0, r1, r2, r3}\n"        /* acc[0..3] */
    "    mov r3, r9\n"
    "    ldr r6, [r3, #8]\n"             /* mult */
    "    ldr r7, [r3, #12]\n"            /* shift */
    "    nn_rq_row 0\n"
    "    nn_rq_row 1\n"
    "    nn_rq_row 2\n"
    "    nn_rq_row 3\n"
    "    nn_rq_row 4\n"
    "    nn_rq_row 5\n"
    "    nn_rq_row 6\n"
    "    nn_rq_row 7\n"
    "    mov r3, r9\n"
    "    ldr r3, [r3, #0]\n"             /* y */
    "    pop {r0, r1, r2, r4}\n"
    "    stm r3!, {r0, r1, r2, r4}\n"
    "    pop {r0, r1, r2, r4}\n"
    "    stm r3!, {r0, r1, r2, r4}\n"
    NN_ASM_EXIT("nn_dot_requant")
    "    .popsection\n");

#else

void nn_dot_q(const uint32_t *w, const int16_t *x, int n, const nn_rq *q)
{
    dot_rows(w, x, 0, n, NN_PACK_ROWS, q);
}

void nn_dot_q32(const uint32_t *w, const int32_t *x, int n, const nn_rq *q)
{
    dot_rows(w, x, 1, n, NN_PACK_ROWS, q);
}

#endif

void nn_dot_rows_q(const uint32_t *w, const int16_t *x, int n, int rows, const nn_rq *q)
{
    dot_rows(w, x, 0, n, rows, q);
}

void nn_dot_rows_q32(const uint32_t *w, const int32_t *x, int n, int rows, const nn_rq *q)
{
    dot_rows(w, x, 1, n, rows, q);
}

void nn_dense_int8(const uint32_t *w, const int32_t *b, const int32_t *mult, const uint8_t *shift,
                   int n_out, int n_in, const int16_t *x, int32_t *y)
{
    nn_rq q;
    int o;
    q.corr = nn_corr16(x, n_in);
    for (o = 0; o < n_out; o += NN_PACK_ROWS) {
        const int rows = n_out - o < NN_PACK_ROWS ? n_out - o : NN_PACK_ROWS;
        q.y = y + o;
        q.bias = b ? b + o : (const int32_t *)0;
        q.mult = mult + o;
        q.shift = shift + o;
        nn_group_q(w + NN_PACK_AT(o, n_in), x, n_in, rows, &q);
    }
}
