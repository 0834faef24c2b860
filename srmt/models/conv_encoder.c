/* The spatial encoder (encoder.py: 3x3 stem, residual blocks, ReLU, Linear, ReLU) on small windows,
 * forward and backward, one sample at a time.
 *
 * Why C: on the Bottleneck's 5x5 windows the convolutions run as dense 200x200 matrix products
 * (encoder.py's dense_conv), of which 64% are structural zeros, and the encoder was a third of a
 * training update. Here each output cell adds up its nine neighbours on a zero-padded map, eight
 * output channels per vector instruction, a row of cells per weight load: 1.8x faster forward and
 * backward on 2048 windows, 1 thread (12.6 against 22.3 ms, idle). encoder.py stays the reference:
 * tests compare both.
 *
 * Layout: activations cell-major, (S*S cells, channels), one sample after another. The weights come
 * rearranged by conv_encoder.py: convolutions as [tap][in channel][out channel] (and the blocks' also
 * as [8 - tap][out][in], for the input gradients), the projection as [cell][channel][out] plus its own
 * (out, channel * S*S) matrix, channel-major as Tensor.flatten orders it. */
#include <stddef.h>
#include <string.h>

#include "parts.h"

#if !defined(CHANNELS) || !defined(WINDOW) || !defined(FILTERS) || !defined(OUT)
#error "build with -DCHANNELS=<input channels> -DWINDOW=<window side> -DFILTERS=<filters> -DOUT=<output width>"
#endif
#if FILTERS % 8 || OUT % 8
#error "FILTERS and OUT must be multiples of 8"
#endif

#define CELLS (WINDOW * WINDOW)
#define ACT (CELLS * FILTERS) /* floats of one activation map */
#define INLINE static inline __attribute__((always_inline))

typedef float v8 __attribute__((vector_size(32), aligned(4)));
#define V(ptr) (*(v8 *)(ptr))

typedef struct {
    int M, blocks;
    const float *obs;                  /* (M, CELLS, CHANNELS) */
    const float *stem_w, *stem_b;      /* (9, CHANNELS, FILTERS), (FILTERS) */
    const float *block_w, *block_wt;   /* (blocks, 2, 9, FILTERS, FILTERS): [tap][in][out], [8 - tap][out][in] */
    const float *block_b;              /* (blocks, 2, FILTERS) */
    const float *proj_w, *proj_wc;     /* (CELLS, FILTERS, OUT); (OUT, FILTERS * CELLS) */
    const float *proj_b;               /* (OUT) */
} Encoder;

INLINE float relu(float x) { return x > 0 ? x : 0; }

/* Independent partial sums for the projection: one chain of dependent multiply-adds runs at a
 * quarter of the FMA units' rate. */
#define CHAINS 4

/* A map with a ring of zeros around it, (WINDOW + 2)^2 cells: every tap of every cell is then a read
 * at a fixed offset, with no bounds checks, and the ReLU before a convolution is applied once here. */
#define SIDE (WINDOW + 2)
INLINE void pad(const float *in, int cin, int relu_in, float *out) {
    memset(out, 0, sizeof(float) * SIDE * SIDE * cin);
    for (int r = 0; r < WINDOW; r++)
        for (int c = 0; c < WINDOW; c++)
            for (int i = 0; i < cin; i++) {
                const float v = in[(r * WINDOW + c) * cin + i];
                out[((r + 1) * SIDE + c + 1) * cin + i] = relu_in ? relu(v) : v;
            }
}

/* Rows r0 .. r0 + ROWS - 1 of conv's output (ROWS a constant at each call, so the sums stay in
 * registers): each weight vector is loaded once and feeds ROWS * WINDOW independent sums. */
INLINE void conv_rows(const float *in, int cin, const float *w, const float *b, float *out, int r0, const int ROWS) {
    v8 acc[2][WINDOW][FILTERS / 8];
    for (int q = 0; q < ROWS; q++)
        for (int c = 0; c < WINDOW; c++)
            for (int o = 0; o < FILTERS / 8; o++) acc[q][c][o] = b ? V(b + 8 * o) : (v8){0};
    for (int k = 0; k < 9; k++) {
        const float *tap = in + ((r0 + k / 3) * SIDE + k % 3) * cin; /* tap k of cell (r0, 0) */
        for (int i = 0; i < cin; i++) {
            const float *wk = w + ((size_t)k * cin + i) * FILTERS;
            for (int o = 0; o < FILTERS / 8; o++) {
                const v8 wv = V(wk + 8 * o);
                for (int q = 0; q < ROWS; q++)
                    for (int c = 0; c < WINDOW; c++) acc[q][c][o] += tap[(q * SIDE + c) * cin + i] * wv;
            }
        }
    }
    for (int q = 0; q < ROWS; q++)
        for (int c = 0; c < WINDOW; c++)
            for (int o = 0; o < FILTERS / 8; o++) V(out + ((r0 + q) * WINDOW + c) * FILTERS + 8 * o) = acc[q][c][o];
}

/* out = b + the 3x3 convolution of the padded map in (SIDE^2, cin) with w [9][cin][FILTERS]
 * (b NULL: no bias), out (CELLS, FILTERS). Two rows of cells at a time where their sums fit the 16
 * vector registers (8 filters): one row's WINDOW sums were too few to hide the multiply-adds' latency. */
INLINE void conv(const float *in, int cin, const float *w, const float *b, float *out) {
    int r = 0;
    if (FILTERS == 8)
        for (; r + 2 <= WINDOW; r += 2) conv_rows(in, cin, w, b, out, r, 2);
    for (; r < WINDOW; r++) conv_rows(in, cin, w, b, out, r, 1);
}

/* dw [9][cin][FILTERS] += the weight gradient of conv over the padded map in, db += the bias's. One
 * partial sum per column of cells, added up at the end: with one or two chains of dependent
 * multiply-adds per weight vector the sums waited on each add's latency. */
INLINE void conv_weight_grad(const float *in, int cin, const float *dout, float *dw, float *db) {
    for (int p = 0; p < CELLS; p++)
        for (int o = 0; o < FILTERS / 8; o++) V(db + 8 * o) += V(dout + p * FILTERS + 8 * o);
    for (int k = 0; k < 9; k++)
        for (int i = 0; i < cin; i++) {
            v8 acc[WINDOW][FILTERS / 8];
            for (int c = 0; c < WINDOW; c++)
                for (int o = 0; o < FILTERS / 8; o++) acc[c][o] = (v8){0};
            for (int r = 0; r < WINDOW; r++) {
                const float *row = in + ((r + k / 3) * SIDE + k % 3) * cin + i;
                const float *g = dout + r * WINDOW * FILTERS;
                for (int c = 0; c < WINDOW; c++)
                    for (int o = 0; o < FILTERS / 8; o++) acc[c][o] += row[c * cin] * V(g + c * FILTERS + 8 * o);
            }
            float *dwk = dw + ((size_t)k * cin + i) * FILTERS;
            for (int o = 0; o < FILTERS / 8; o++) {
                v8 sum = acc[0][o];
                for (int c = 1; c < WINDOW; c++) sum += acc[c][o];
                V(dwk + 8 * o) += sum;
            }
        }
}

/* Per sample, what the backward reads: x0, then for each block h (conv1's output) and x (its output). */
static size_t saved_floats(const Encoder *e) { return (size_t)ACT * (1 + 2 * (size_t)e->blocks); }

static void forward_one(const Encoder *e, int m, float *y, float *keep) {
    float padded[SIDE * SIDE * (CHANNELS > FILTERS ? CHANNELS : FILTERS)];
    float *x = keep;
    pad(e->obs + (size_t)m * CELLS * CHANNELS, CHANNELS, 0, padded);
    conv(padded, CHANNELS, e->stem_w, e->stem_b, x);
    for (int b = 0; b < e->blocks; b++) {
        const float *w = e->block_w + (size_t)b * 2 * 9 * FILTERS * FILTERS, *bias = e->block_b + (size_t)b * 2 * FILTERS;
        float *h = x + ACT, *next = x + 2 * ACT;
        pad(x, FILTERS, 1, padded);
        conv(padded, FILTERS, w, bias, h);
        pad(h, FILTERS, 1, padded);
        conv(padded, FILTERS, w + 9 * FILTERS * FILTERS, bias + FILTERS, next);
        for (int i = 0; i < ACT; i++) next[i] += x[i];
        x = next;
    }
    v8 acc[CHAINS][OUT / 8];
    for (int j = 0; j < CHAINS; j++)
        for (int o = 0; o < OUT / 8; o++) acc[j][o] = j ? (v8){0} : V(e->proj_b + 8 * o);
    for (int i = 0; i < ACT; i += CHAINS) /* ACT is a multiple of 8 */
        for (int j = 0; j < CHAINS; j++) {
            const float a = relu(x[i + j]);
            const float *w = e->proj_w + (size_t)(i + j) * OUT;
            for (int o = 0; o < OUT / 8; o++) acc[j][o] += a * V(w + 8 * o);
        }
    for (int o = 0; o < OUT / 8; o++) V(y + 8 * o) = (acc[0][o] + acc[1][o]) + (acc[2][o] + acc[3][o]);
    for (int o = 0; o < OUT; o++) y[o] = relu(y[o]);
}

/* y (M, OUT) for samples [m0, m1); saved (M, saved_floats) keeps the activations for the backward, or
 * NULL (no gradient wanted: one sample's worth of scratch on the stack is used instead). */
static int encoder_forward(const Encoder *e, int m0, int m1, float *y, float *saved) {
    if (e->blocks > 16) return -2;
    float scratch[ACT * 33];
    for (int m = m0; m < m1; m++)
        forward_one(e, m, y + (size_t)m * OUT, saved ? saved + (size_t)m * saved_floats(e) : scratch);
    return 0;
}

/* Adds the parameters' gradients of samples [m0, m1) into the grads (same layouts as the weights:
 * stem_w, stem_b, block_w ([tap][in][out]), block_b, proj_w ([cell][channel][out]), proj_b). */
static int encoder_backward(const Encoder *e, int m0, int m1, const float *y, const float *dy, const float *saved,
                     float *const *grads) {
    float *d_stem_w = grads[0], *d_stem_b = grads[1], *d_block_w = grads[2], *d_block_b = grads[3];
    float *d_proj_w = grads[4], *d_proj_b = grads[5];
    float dx[ACT], dh[ACT], dflat[ACT];
    for (int m = m0; m < m1; m++) {
        const float *keep = saved + (size_t)m * saved_floats(e);
        const float *ym = y + (size_t)m * OUT, *dym = dy + (size_t)m * OUT;
        const float *x = keep + 2 * (size_t)e->blocks * ACT; /* the last block's output */
        /* projection, through both ReLUs */
        float dz[OUT];
        for (int o = 0; o < OUT; o++) dz[o] = ym[o] > 0 ? dym[o] : 0;
        for (int o = 0; o < OUT / 8; o++) V(d_proj_b + 8 * o) += V(dz + 8 * o);
        memset(dflat, 0, sizeof(dflat));
        for (int o = 0; o < OUT; o++) {
            if (dz[o] == 0) continue;
            const float *w = e->proj_wc + (size_t)o * ACT;
            for (int j = 0; j + 8 <= ACT; j += 8) V(dflat + j) += dz[o] * V(w + j);
            for (int j = ACT - ACT % 8; j < ACT; j++) dflat[j] += dz[o] * w[j];
        }
        for (int p = 0; p < CELLS; p++)
            for (int c = 0; c < FILTERS; c++) {
                const int i = p * FILTERS + c;
                const float a = relu(x[i]);
                dx[i] = a > 0 ? dflat[c * CELLS + p] : 0;
                if (a > 0) {
                    float *dw = d_proj_w + (size_t)i * OUT;
                    for (int o = 0; o < OUT / 8; o++) V(dw + 8 * o) += a * V(dz + 8 * o);
                }
            }
        /* residual blocks, last first: dx is the gradient at the block's output. The input gradient of
         * a convolution is the convolution of the padded output gradient with the kernel turned
         * around, block_wt ([8 - tap][out][in]). */
        float padded[SIDE * SIDE * (CHANNELS > FILTERS ? CHANNELS : FILTERS)], gpad[SIDE * SIDE * FILTERS];
        for (int b = e->blocks - 1; b >= 0; b--) {
            const float *xin = keep + 2 * (size_t)b * ACT, *h = xin + ACT;
            const size_t wo = (size_t)b * 2 * 9 * FILTERS * FILTERS;
            const float *wt = e->block_wt + wo;
            float *dw = d_block_w + wo, *db = d_block_b + (size_t)b * 2 * FILTERS;
            pad(h, FILTERS, 1, padded);
            conv_weight_grad(padded, FILTERS, dx, dw + 9 * FILTERS * FILTERS, db + FILTERS);
            pad(dx, FILTERS, 0, gpad);
            conv(gpad, FILTERS, wt + 9 * FILTERS * FILTERS, NULL, dh);
            for (int i = 0; i < ACT; i++) dh[i] = h[i] > 0 ? dh[i] : 0;
            pad(xin, FILTERS, 1, padded);
            conv_weight_grad(padded, FILTERS, dh, dw, db);
            float dxin[ACT];
            pad(dh, FILTERS, 0, gpad);
            conv(gpad, FILTERS, wt, NULL, dxin);
            for (int i = 0; i < ACT; i++) dx[i] += xin[i] > 0 ? dxin[i] : 0; /* plus the skip connection */
        }
        pad(e->obs + (size_t)m * CELLS * CHANNELS, CHANNELS, 0, padded);
        conv_weight_grad(padded, CHANNELS, dx, d_stem_w, d_stem_b);
    }
    return 0;
}

/* The entry points: parts of the samples on OpenMP threads (parts.h). Forward args: y, saved (or
 * NULL); backward args: y, dy, saved, then one gradient pointer array per part. */
static int forward_part(const void *e, int m0, int m1, void *const *a, int part) {
    (void)part;
    return encoder_forward(e, m0, m1, a[0], a[1]);
}
static int backward_part(const void *e, int m0, int m1, void *const *a, int part) {
    return encoder_backward(e, m0, m1, a[0], a[1], a[2], a[3 + part]);
}
int encoder_forward_parts(const Encoder *e, int parts, const int *bounds, void *const *args) {
    return run_parts(forward_part, e, parts, bounds, args);
}
int encoder_backward_parts(const Encoder *e, int parts, const int *bounds, void *const *args) {
    return run_parts(backward_part, e, parts, bounds, args);
}
