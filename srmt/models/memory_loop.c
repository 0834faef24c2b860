/* The recurrent loop of the memory cores (SRMT, RMT) in one call: T steps of the memory token and the
 * current token through the transformer block, forward, and the whole loop's backward.
 *
 * Why C: at width 16 the loop is bound by the number of framework calls, not by arithmetic (each
 * step is ~840 ATen calls of ~9 us; docs/design.md). This file does the same maths as
 * MemoryTransformerCore's eager loop (cores.py), which stays the reference: tests compare both.
 *
 * Layout: float32, C-contiguous. Per step t, environment b, agent n: the memory m (after the reset),
 * the L-1 tokens that do not depend on the memory (history, then current, position added: `tokens`;
 * their keys and values are computed here, and their gradients are this loop's), masks as bytes
 * (1 = may not attend / reset / active). A part
 * handles environments [b0, b1); environments are independent, so parts run in parallel (parts.h)
 * with separate parameter-gradient buffers and add them up.
 *
 * Nothing here allocates per step: one scratch buffer per call. */
#include <math.h>

/* The widths are compile-time constants (memory_loop.py builds one library per model size), so that the
 * products over them unroll and stay in registers: with run-time widths the forward's products spent
 * most of their time storing and reloading partial sums. */
#if !defined(WIDTH) || !defined(HEADS) || !defined(KEYS) || !defined(MLP)
#error "build with -DWIDTH=<model width> -DHEADS=<heads> -DKEYS=<tokens per sequence> -DMLP=<MLP width>"
#endif
#if 4 * (10 * WIDTH + 2 * MLP) > 256 * 1024
#error "the per-agent stack arrays would pass 256 KB (memory_loop.py STACK_LIMIT)"
#endif
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "parts.h"

enum {
    LN_SELF_W, LN_SELF_B, SA_Q_W, SA_Q_B, SA_KV_W, SA_KV_B, SA_OUT_W, SA_OUT_B,
    LN_CROSS_W, LN_CROSS_B, LN_MEM_W, LN_MEM_B, CA_Q_W, CA_Q_B, CA_KV_W, CA_KV_B, CA_OUT_W, CA_OUT_B,
    LN_MLP_W, LN_MLP_B, MLP1_W, MLP1_B, MLP2_W, MLP2_B, LN_F_W, LN_F_B, MH_W, MH_B, POS0, INIT,
    NPARAMS
};

typedef struct {
    int T, B, N, D, heads, L, F, shared, detach;
    const float *memory0; /* (B, N, D) */
    const float *tokens;  /* (T, B, N, L-1, D): history tokens, then the current one */
    const uint8_t *blocked; /* (T, B, N, 2, L) */
    const uint8_t *pool_blocked; /* (T, B, N) */
    const uint8_t *reset, *active; /* (T, B, N) */
    const float *const *p;  /* NPARAMS parameters */
} Loop;

/* Per-agent and per-row intermediates of one step, kept for the backward: views of one block of
 * floats per (step, environment) (bind), so the forward can leave them where the backward reads them. */
typedef struct {
    float *m, *mt, *x0h, *x0o, *kvm, *lmh, *lmo, *pk, *keys;
    float *x0r, *lmr; /* the LayerNorms' 1/std */
} Agent;

typedef struct {
    float *r, *ah, *ao, *qv, *ps, *att, *u, *ch, *co, *qc, *pc, *attc, *v, *lh, *lo, *h1, *g, *w, *fh, *f;
    float *ar, *cr, *lr, *fr;
} Row;

typedef struct {
    Agent *agents; /* N */
    Row *rows;     /* N * 2 */
    float *mem;    /* N * D, the running memory */
    float *wt[NPARAMS]; /* the weight matrices transposed (in, out), for the forward's products */
    float *step;   /* one step's intermediates, where none are kept for a backward */
    float *buf;
} Scratch;

/* The weight matrices: index, rows (out) and columns (in). */
static void weight_shape(const Loop *c, int i, int *out, int *in) {
    const int D = WIDTH, F = MLP;
    *out = (i == SA_KV_W || i == CA_KV_W) ? 2 * D : i == MLP1_W ? F : D;
    *in = i == MLP2_W ? F : D;
}
static const int WEIGHTS[] = {SA_Q_W, SA_KV_W, SA_OUT_W, CA_Q_W, CA_KV_W, CA_OUT_W, MLP1_W, MLP2_W, MH_W};
enum { NWEIGHTS = sizeof(WEIGHTS) / sizeof(WEIGHTS[0]) };

static size_t agent_floats(void) { return (size_t)WIDTH * 6 + 4 * (size_t)WIDTH + (size_t)KEYS * 2 * WIDTH + 2; }
static size_t row_floats(const Loop *c) {
    return (size_t)WIDTH * 16 + (size_t)HEADS * KEYS + (size_t)HEADS * c->N + 2 * (size_t)MLP + 4;
}

/* Floats of one (step, environment)'s intermediates: the backward's saved block per environment and step. */
size_t memory_loop_step_floats(const Loop *c) { return (size_t)c->N * (agent_floats() + 2 * row_floats(c)); }

/* Points the agents and rows of s at the intermediates in base (memory_loop_step_floats of them). */
static void bind(Scratch *s, const Loop *c, float *q) {
    const size_t n = (size_t)c->N, D = (size_t)WIDTH;
#define TAKE(ptr, count) do { (ptr) = q; q += (count); } while (0)
    for (size_t i = 0; i < n; i++) { /* agent_floats */
        Agent *a = &s->agents[i];
        TAKE(a->m, D); TAKE(a->mt, D); TAKE(a->x0h, D); TAKE(a->x0o, D); TAKE(a->lmh, D); TAKE(a->lmo, D);
        TAKE(a->kvm, 2 * D); TAKE(a->pk, 2 * D); TAKE(a->keys, (size_t)KEYS * 2 * D);
        TAKE(a->x0r, 1); TAKE(a->lmr, 1);
    }
    for (size_t i = 0; i < 2 * n; i++) { /* row_floats */
        Row *r = &s->rows[i];
        TAKE(r->r, D); TAKE(r->ah, D); TAKE(r->ao, D); TAKE(r->qv, D); TAKE(r->att, D); TAKE(r->u, D);
        TAKE(r->ch, D); TAKE(r->co, D); TAKE(r->qc, D); TAKE(r->attc, D); TAKE(r->v, D); TAKE(r->lh, D);
        TAKE(r->lo, D); TAKE(r->w, D); TAKE(r->fh, D); TAKE(r->f, D);
        TAKE(r->ps, (size_t)HEADS * KEYS); TAKE(r->pc, (size_t)HEADS * c->N);
        TAKE(r->h1, (size_t)MLP); TAKE(r->g, (size_t)MLP);
        TAKE(r->ar, 1); TAKE(r->cr, 1); TAKE(r->lr, 1); TAKE(r->fr, 1);
    }
#undef TAKE
}

static int scratch_init(Scratch *s, const Loop *c) {
    const size_t n = (size_t)c->N, D = (size_t)WIDTH;
    size_t weights = 0;
    for (int k = 0; k < NWEIGHTS; k++) {
        int out, in;
        weight_shape(c, WEIGHTS[k], &out, &in);
        weights += (size_t)out * in;
    }
    s->buf = malloc((memory_loop_step_floats(c) + n * D + weights) * sizeof(float));
    s->agents = malloc(n * sizeof(Agent));
    s->rows = malloc(2 * n * sizeof(Row));
    if (!s->buf || !s->agents || !s->rows) return -1;
    s->step = s->buf;
    s->mem = s->buf + memory_loop_step_floats(c);
    float *q = s->mem + n * D;
    for (int k = 0; k < NWEIGHTS; k++) {
        int out, in, i = WEIGHTS[k];
        weight_shape(c, i, &out, &in);
        if (!c->shared && (i == CA_Q_W || i == CA_KV_W || i == CA_OUT_W)) { s->wt[i] = NULL; continue; }
        s->wt[i] = q;
        q += (size_t)out * in;
        for (int o = 0; o < out; o++)
            for (int j = 0; j < in; j++) s->wt[i][(size_t)j * out + o] = c->p[i][(size_t)o * in + j];
    }
    return 0;
}

static void scratch_free(Scratch *s) { free(s->buf); free(s->agents); free(s->rows); }

/* Eight floats at a time (GCC/Clang vector extensions: AVX where built with it, SSE pairs elsewhere);
 * aligned(4) makes every load and store an unaligned one, so rows need no padding. The widths are
 * multiples of 8 (memory_loop.py checks). */
typedef float v8 __attribute__((vector_size(32), aligned(4)));
#define V(ptr) (*(v8 *)(ptr))

/* The sum of a vector's eight floats, as a tree (a sequential sum would be a chain of seven adds). */
static inline __attribute__((always_inline)) float hsum(v8 v) {
    return ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]));
}

/* y = init + sum_k s[k] * M[k, :] for a row-major M (K, J), J a multiple of 8: a sum of rows,
 * vectorised over j (a dot product per output would end in a horizontal sum each, most of the cost
 * at these widths). Four partial sums per output vector: one chain of dependent multiply-adds would
 * wait on each add's latency (at 16 or 32 outputs there are only two or four vectors to interleave).
 * y may be init. */
static inline __attribute__((always_inline)) void sum_rows(const float *M, const float *s, const float *init,
                                                           float *y, int K, int J) {
    for (int j = 0; j < J; j += 8) {
        v8 a0 = V(init + j), a1 = {0}, a2 = {0}, a3 = {0};
        int k = 0;
        for (; k + 4 <= K; k += 4) {
            a0 += s[k] * V(M + (size_t)k * J + j);
            a1 += s[k + 1] * V(M + (size_t)(k + 1) * J + j);
            a2 += s[k + 2] * V(M + (size_t)(k + 2) * J + j);
            a3 += s[k + 3] * V(M + (size_t)(k + 3) * J + j);
        }
        for (; k < K; k++) a0 += s[k] * V(M + (size_t)k * J + j);
        V(y + j) = (a0 + a1) + (a2 + a3);
    }
}

/* y = W x + b from Wt = W^T (in, out): the rows of Wt weighted by x. */
static inline __attribute__((always_inline)) void linear(const float *Wt, const float *b, const float *x, float *y,
                                                         int out, int in) {
    sum_rows(Wt, x, b, y, in, out);
}

/* dW += dy x^T, db += dy, dx += W^T dy (dx may be NULL): the input gradient is the rows of W (out, in)
 * weighted by dy. */
static inline __attribute__((always_inline)) void linear_back(const float *W, const float *x, const float *dy,
                                                              float *dW, float *db, float *dx, int out, int in) {
    for (int o = 0; o < out; o++) {
        const float g = dy[o];
        float *dw = dW + (size_t)o * in;
        db[o] += g;
        for (int i = 0; i < in; i += 8) V(dw + i) += g * V(x + i);
    }
    if (dx) sum_rows(W, dy, dx, dx, out, in);
}

/* LayerNorm of x (D, a multiple of 8), eight features per vector op: y, the normalised xh and 1/std. */
static inline __attribute__((always_inline)) void layernorm(const float *x, const float *w, const float *b, float *xh, float *rstd, float *y, int D) {
    v8 sum = {0}, sq = {0};
    for (int i = 0; i < D; i += 8) sum += V(x + i);
    const float mean = hsum(sum) / D;
    for (int i = 0; i < D; i += 8) {
        const v8 d = V(x + i) - mean;
        sq += d * d;
    }
    const float r = 1.0f / sqrtf(hsum(sq) / D + 1e-5f);
    for (int i = 0; i < D; i += 8) {
        const v8 h = (V(x + i) - mean) * r;
        V(xh + i) = h;
        V(y + i) = h * V(w + i) + V(b + i);
    }
    *rstd = r;
}

/* dx += the LayerNorm input gradient; dw, db accumulate. */
static inline __attribute__((always_inline)) void layernorm_back(const float *dy, const float *xh, float rstd, const float *w, float *dw, float *db,
                           float *dx, int D) {
    v8 sum_g = {0}, sum_gx = {0};
    for (int i = 0; i < D; i += 8) {
        const v8 g = V(dy + i) * V(w + i);
        sum_g += g;
        sum_gx += g * V(xh + i);
        V(dw + i) += V(dy + i) * V(xh + i);
        V(db + i) += V(dy + i);
    }
    const float mean_g = hsum(sum_g) / D, mean_gx = hsum(sum_gx) / D;
    for (int i = 0; i < D; i += 8) V(dx + i) += rstd * (V(dy + i) * V(w + i) - mean_g - V(xh + i) * mean_gx);
}

typedef int32_t v8i __attribute__((vector_size(32), aligned(4)));

static inline __attribute__((always_inline)) v8 v8_splat(float x) { return (v8){x, x, x, x, x, x, x, x}; }
/* mask ? a : b, mask from a vector comparison (all bits set or none) */
static inline __attribute__((always_inline)) v8 v8_select(v8i mask, v8 a, v8 b) {
    return (v8)(((v8i)a & mask) | ((v8i)b & ~mask));
}

/* e^x for x in [-87, 88]: x = n ln2 + r with |r| <= ln2 / 2, e^r by its degree-6 Taylor polynomial
 * (relative error below 2e-7), 2^n put into the exponent bits. n is rounded by truncating
 * x log2(e) + 128.5, positive over the whole range. */
static inline __attribute__((always_inline)) v8 v8_exp(v8 x) {
    x = v8_select(x < -87.0f, v8_splat(-87.0f), x);
    x = v8_select(x > 88.0f, v8_splat(88.0f), x);
    const v8i n = __builtin_convertvector(x * 1.44269504088896341f + 128.5f, v8i) - 128;
    const v8 nf = __builtin_convertvector(n, v8);
    const v8 r = (x - nf * 0.693359375f) + nf * 2.12194440e-4f; /* ln 2 in two parts, exact products */
    v8 p = v8_splat(1.0f / 720.0f);
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    return p * (v8)((n + 127) << 23);
}

/* Softmax attention of one query q (D) over n keys [k | v] (each 2D wide), per head; blocked[j] = 1:
 * key j may not attend. p (heads, n) gets the weights; a row with every key blocked gets uniform
 * weights, as the eager code gives (callers never read it). Scores below the row's max by more than 80
 * get weight e^-80 relative, as the eager softmax's clamp. The exponentials of all heads go through
 * v8_exp together, and masking is a multiplication: the scalar expf calls and branches were a quarter
 * of the forward. */
static inline __attribute__((always_inline)) void attend(const float *q, const float *keys, int n,
                                                         const uint8_t *blocked, int heads, int D, float *p,
                                                         float *out) {
    const int dh = D / heads, total = heads * n;
    const float scale = 1.0f / sqrtf((float)dh);
    float open[n]; /* 1: may attend */
    int any = 0;
    for (int j = 0; j < n; j++) {
        open[j] = blocked && blocked[j] ? 0.0f : 1.0f;
        any |= open[j] != 0.0f;
    }
    for (int h = 0; h < heads; h++) {
        float *ph = p + (size_t)h * n, max = -INFINITY;
        for (int j = 0; j < n; j++) {
            const float *k = keys + (size_t)j * 2 * D + h * dh;
            float s = 0;
            for (int d = 0; d < dh; d++) s += q[h * dh + d] * k[d];
            ph[j] = s * scale;
            max = open[j] != 0.0f && ph[j] > max ? ph[j] : max;
        }
        for (int j = 0; j < n; j++) { /* shifted and clamped; a fully blocked row: all 0, uniform below */
            const float s = any ? ph[j] - max : 0.0f;
            ph[j] = s < -80.0f ? -80.0f : s;
        }
    }
    int i = 0;
    for (; i + 8 <= total; i += 8) V(p + i) = v8_exp(V(p + i));
    for (; i < total; i++) p[i] = expf(p[i]);
    for (int h = 0; h < heads; h++) {
        float *ph = p + (size_t)h * n, sum = 0;
        if (any)
            for (int j = 0; j < n; j++) ph[j] *= open[j];
        for (int j = 0; j < n; j++) sum += ph[j];
        const float inv = 1.0f / sum;
        for (int j = 0; j < n; j++) ph[j] *= inv;
        for (int d = 0; d < dh; d++) {
            float acc = 0;
            for (int j = 0; j < n; j++) acc += ph[j] * keys[(size_t)j * 2 * D + D + h * dh + d];
            out[h * dh + d] = acc;
        }
    }
}

/* dq = the query gradient (set), dkeys += the keys' and values' gradients. */
static inline __attribute__((always_inline)) void attend_back(const float *q, const float *keys, int n, int heads, int D, const float *p, const float *dout,
                        float *dq, float *dkeys) {
    const int dh = D / heads;
    const float scale = 1.0f / sqrtf((float)dh);
    for (int i = 0; i < D; i++) dq[i] = 0;
    for (int h = 0; h < heads; h++) {
        const float *ph = p + (size_t)h * n;
        const float *go = dout + h * dh;
        float dot = 0, dp[n];
        for (int j = 0; j < n; j++) {
            const float *v = keys + (size_t)j * 2 * D + D + h * dh;
            float *dv = dkeys + (size_t)j * 2 * D + D + h * dh;
            float s = 0;
            for (int d = 0; d < dh; d++) { s += go[d] * v[d]; dv[d] += ph[j] * go[d]; }
            dp[j] = s;
            dot += ph[j] * s;
        }
        for (int j = 0; j < n; j++) {
            const float ds = ph[j] * (dp[j] - dot) * scale;
            if (ds == 0) continue;
            const float *k = keys + (size_t)j * 2 * D + h * dh;
            float *dk = dkeys + (size_t)j * 2 * D + h * dh;
            for (int d = 0; d < dh; d++) { dq[h * dh + d] += ds * k[d]; dk[d] += ds * q[h * dh + d]; }
        }
    }
}

/* erf by Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7), the form ATen's vectorised CPU GELU uses, so
 * both round alike. */
static inline __attribute__((always_inline)) v8 v8_erf(v8 x) {
    const v8i sign = (v8i)x & (int32_t)0x80000000, a_bits = (v8i)x & 0x7fffffff;
    const v8 a = (v8)a_bits, t = 1.0f / (1.0f + 0.3275911f * a);
    const v8 r = (((1.061405429f * t - 1.453152027f) * t + 1.421413741f) * t - 0.284496736f) * t + 0.254829592f;
    return (v8)((v8i)(1.0f - r * t * v8_exp(-a * a)) | sign);
}

/* g = gelu(h) (the exact, erf form: nn.GELU's default), n a multiple of 8 */
static inline __attribute__((always_inline)) void gelu(const float *h, float *g, int n) {
    for (int i = 0; i < n; i += 8) {
        const v8 x = V(h + i);
        V(g + i) = 0.5f * x * (1.0f + v8_erf(x * 0.70710678118654752f));
    }
}

/* d = dg * gelu'(h) */
static inline __attribute__((always_inline)) void gelu_back(const float *h, const float *dg, float *d, int n) {
    for (int i = 0; i < n; i += 8) {
        const v8 x = V(h + i);
        const v8 grad = 0.5f * (1.0f + v8_erf(x * 0.70710678118654752f)) + x * 0.39894228040143268f * v8_exp(-0.5f * x * x);
        V(d + i) = V(dg + i) * grad;
    }
}

/* The self-attention keys and values [k | v] (L-1, 2D) of one agent's L-1 tokens (L-1, D), wt_kv the
 * transposed kv weight: LayerNorm, then the kv projection, per token. */
static inline __attribute__((always_inline)) void token_keys(const float *tokens, const float *wt_kv,
                                                             const float *const *p, float *keys) {
    const int D = WIDTH;
    float xh[WIDTH], out[WIDTH], rstd;
    for (int j = 0; j < KEYS - 1; j++) {
        layernorm(tokens + (size_t)j * D, p[LN_SELF_W], p[LN_SELF_B], xh, &rstd, out, D);
        linear(wt_kv, p[SA_KV_B], out, keys + (size_t)j * 2 * D, 2 * D, D);
    }
}

/* One step of environment b: every agent's memory row and current row through the block. `m` in each
 * agent must hold the step's memory (after the reset). Fills the scratch. */
static void step_forward(const Loop *c, Scratch *s, int t, int b) {
    const int N = c->N, D = WIDTH, L = KEYS, F = MLP, H = HEADS;
    const float *const *p = c->p;
    const size_t tbn = ((size_t)t * c->B + b) * N;
    for (int n = 0; n < N; n++) {
        Agent *a = &s->agents[n];
        for (int i = 0; i < D; i++) a->mt[i] = a->m[i] + p[POS0][i];
        layernorm(a->mt, p[LN_SELF_W], p[LN_SELF_B], a->x0h, a->x0r, a->x0o, D);
        linear(s->wt[SA_KV_W], p[SA_KV_B], a->x0o, a->kvm, 2 * D, D);
        memcpy(a->keys, a->kvm, sizeof(float) * 2 * D);
        token_keys(c->tokens + (tbn + n) * (size_t)(L - 1) * D, s->wt[SA_KV_W], p, a->keys + 2 * D);
        if (c->shared) {
            layernorm(a->m, p[LN_MEM_W], p[LN_MEM_B], a->lmh, a->lmr, a->lmo, D);
            linear(s->wt[CA_KV_W], p[CA_KV_B], a->lmo, a->pk, 2 * D, D);
        }
    }
    /* the pool's keys and values side by side, N x 2D, for the cross-attention */
    float pool[N * 2 * D];
    if (c->shared)
        for (int n = 0; n < N; n++) memcpy(pool + (size_t)n * 2 * D, s->agents[n].pk, sizeof(float) * 2 * D);
    for (int n = 0; n < N; n++) {
        Agent *a = &s->agents[n];
        for (int q = 0; q < 2; q++) {
            Row *r = &s->rows[2 * n + q];
            memcpy(r->r, q == 0 ? a->mt : c->tokens + ((tbn + n) * (L - 1) + L - 2) * D, sizeof(float) * D);
            layernorm(r->r, p[LN_SELF_W], p[LN_SELF_B], r->ah, r->ar, r->ao, D);
            linear(s->wt[SA_Q_W], p[SA_Q_B], r->ao, r->qv, D, D);
            attend(r->qv, a->keys, L, c->blocked + ((tbn + n) * 2 + q) * L, H, D, r->ps, r->att);
            linear(s->wt[SA_OUT_W], p[SA_OUT_B], r->att, r->u, D, D);
            for (int i = 0; i < D; i++) r->u[i] += r->r[i];
            if (c->shared) {
                layernorm(r->u, p[LN_CROSS_W], p[LN_CROSS_B], r->ch, r->cr, r->co, D);
                linear(s->wt[CA_Q_W], p[CA_Q_B], r->co, r->qc, D, D);
                attend(r->qc, pool, N, c->pool_blocked + tbn, H, D, r->pc, r->attc);
                linear(s->wt[CA_OUT_W], p[CA_OUT_B], r->attc, r->v, D, D);
                for (int i = 0; i < D; i++) r->v[i] += r->u[i];
            } else {
                memcpy(r->v, r->u, sizeof(float) * D);
            }
            layernorm(r->v, p[LN_MLP_W], p[LN_MLP_B], r->lh, r->lr, r->lo, D);
            linear(s->wt[MLP1_W], p[MLP1_B], r->lo, r->h1, F, D);
            gelu(r->h1, r->g, F);
            linear(s->wt[MLP2_W], p[MLP2_B], r->g, r->w, D, F);
            for (int i = 0; i < D; i++) r->w[i] += r->v[i];
            layernorm(r->w, p[LN_F_W], p[LN_F_B], r->fh, r->fr, r->f, D);
        }
    }
}

/* The step's memory of each agent of environment b: the running memory, or the learned initial one
 * after a reset. */
static void take_memory(const Loop *c, Scratch *s, int t, int b) {
    const size_t tbn = ((size_t)t * c->B + b) * c->N;
    for (int n = 0; n < c->N; n++)
        memcpy(s->agents[n].m, c->reset[tbn + n] ? c->p[INIT] : s->mem + (size_t)n * WIDTH, sizeof(float) * WIDTH);
}

/* Forward over environments [b0, b1): y (T, B, N, D) and the memory (B, N, D) after the last step;
 * saved ((T, B) blocks of memory_loop_step_floats) keeps every step's intermediates for the backward,
 * or is NULL (no gradient wanted). */
static int memory_loop_forward(const Loop *c, int b0, int b1, float *y, float *memory, float *saved) {
    if (c->D != WIDTH || c->heads != HEADS || c->L != KEYS || c->F != MLP) return -2;
    Scratch s;
    if (scratch_init(&s, c)) { scratch_free(&s); return -1; }
    const int N = c->N, D = WIDTH;
    const size_t block = memory_loop_step_floats(c);
    for (int b = b0; b < b1; b++) {
        memcpy(s.mem, c->memory0 + (size_t)b * N * D, sizeof(float) * N * D);
        for (int t = 0; t < c->T; t++) {
            const size_t tbn = ((size_t)t * c->B + b) * N;
            bind(&s, c, saved ? saved + ((size_t)t * c->B + b) * block : s.step);
            take_memory(c, &s, t, b);
            step_forward(c, &s, t, b);
            for (int n = 0; n < N; n++) {
                Agent *a = &s.agents[n];
                memcpy(y + (tbn + n) * D, s.rows[2 * n + 1].f, sizeof(float) * D);
                float *next = s.mem + (size_t)n * D;
                if (c->active[tbn + n])
                    linear(s.wt[MH_W], c->p[MH_B], s.rows[2 * n].f, next, D, D);
                else
                    memcpy(next, a->m, sizeof(float) * D);
            }
        }
        memcpy(memory + (size_t)b * N * D, s.mem, sizeof(float) * N * D);
    }
    scratch_free(&s);
    return 0;
}

/* Backward over environments [b0, b1). dy (T, B, N, D), dmemory (B, N, D): the gradients of the
 * outputs. Writes dmemory0 (B, N, D) and dtokens (T, B, N, L-1, D) for these environments and adds
 * the parameters' gradients into grads[i] (same shapes as the parameters). */
static int memory_loop_backward(const Loop *c, int b0, int b1, float *saved, const float *dy,
                         const float *dmemory, float *dmemory0, float *dtokens, float *const *grads) {
    if (c->D != WIDTH || c->heads != HEADS || c->L != KEYS || c->F != MLP) return -2;
    Scratch s;
    if (scratch_init(&s, c)) { scratch_free(&s); return -1; }
    const int N = c->N, D = WIDTH, L = KEYS, F = MLP, H = HEADS;
    const float *const *p = c->p;
    float *const *g = grads;
    float dm[N * D], gm[N * D], dpool[N * 2 * D], pool[N * 2 * D], dkeys[L * 2 * D];
    float df[D], dw[D], dv[D], du[D], dx[D], dq[D], dmt[D], dh1[F], dcur[D];
    for (int b = b0; b < b1; b++) {
        memcpy(dm, dmemory + (size_t)b * N * D, sizeof(float) * N * D);
        for (int t = c->T - 1; t >= 0; t--) {
            const size_t tbn = ((size_t)t * c->B + b) * N;
            bind(&s, c, saved + ((size_t)t * c->B + b) * memory_loop_step_floats(c));
            if (c->shared)
                for (int n = 0; n < N; n++) memcpy(pool + (size_t)n * 2 * D, s.agents[n].pk, sizeof(float) * 2 * D);
            memset(dpool, 0, sizeof(dpool));
            memset(gm, 0, sizeof(gm));
            for (int n = 0; n < N; n++) {
                Agent *a = &s.agents[n];
                float *gmn = gm + (size_t)n * D;
                const float *dmn = dm + (size_t)n * D;
                memset(dkeys, 0, sizeof(dkeys));
                memset(dmt, 0, sizeof(dmt));
                for (int q = 1; q >= 0; q--) {
                    Row *r = &s.rows[2 * n + q];
                    memset(df, 0, sizeof(df));
                    if (q == 1) {
                        memcpy(df, dy + (tbn + n) * D, sizeof(float) * D);
                    } else if (c->active[tbn + n]) {
                        linear_back(p[MH_W], r->f, dmn, g[MH_W], g[MH_B], df, D, D);
                    } else {
                        for (int i = 0; i < D; i++) gmn[i] += dmn[i]; /* an inactive agent keeps its memory */
                    }
                    /* final LayerNorm, MLP, residual */
                    memset(dw, 0, sizeof(dw));
                    layernorm_back(df, r->fh, *r->fr, p[LN_F_W], g[LN_F_W], g[LN_F_B], dw, D);
                    float dg[F];
                    memset(dg, 0, sizeof(dg));
                    linear_back(p[MLP2_W], r->g, dw, g[MLP2_W], g[MLP2_B], dg, D, F);
                    gelu_back(r->h1, dg, dh1, F);
                    memset(dx, 0, sizeof(dx));
                    linear_back(p[MLP1_W], r->lo, dh1, g[MLP1_W], g[MLP1_B], dx, F, D);
                    memcpy(dv, dw, sizeof(dv));
                    layernorm_back(dx, r->lh, *r->lr, p[LN_MLP_W], g[LN_MLP_W], g[LN_MLP_B], dv, D);
                    /* cross-attention to the pool, residual */
                    memcpy(du, dv, sizeof(du));
                    if (c->shared) {
                        memset(dx, 0, sizeof(dx));
                        linear_back(p[CA_OUT_W], r->attc, dv, g[CA_OUT_W], g[CA_OUT_B], dx, D, D);
                        attend_back(r->qc, pool, N, H, D, r->pc, dx, dq, dpool);
                        memset(dx, 0, sizeof(dx));
                        linear_back(p[CA_Q_W], r->co, dq, g[CA_Q_W], g[CA_Q_B], dx, D, D);
                        layernorm_back(dx, r->ch, *r->cr, p[LN_CROSS_W], g[LN_CROSS_W], g[LN_CROSS_B], du, D);
                    }
                    /* self-attention over the agent's tokens, residual */
                    memset(dx, 0, sizeof(dx));
                    linear_back(p[SA_OUT_W], r->att, du, g[SA_OUT_W], g[SA_OUT_B], dx, D, D);
                    attend_back(r->qv, a->keys, L, H, D, r->ps, dx, dq, dkeys);
                    memset(dx, 0, sizeof(dx));
                    linear_back(p[SA_Q_W], r->ao, dq, g[SA_Q_W], g[SA_Q_B], dx, D, D);
                    float *dr = q == 0 ? dmt : dcur;
                    if (q == 1) memset(dr, 0, sizeof(float) * D);
                    for (int i = 0; i < D; i++) dr[i] += du[i];
                    layernorm_back(dx, r->ah, *r->ar, p[LN_SELF_W], g[LN_SELF_W], g[LN_SELF_B], dr, D);
                }
                /* the memory token's own key and value, then its input m + pos */
                memset(dx, 0, sizeof(dx));
                linear_back(p[SA_KV_W], a->x0o, dkeys, g[SA_KV_W], g[SA_KV_B], dx, 2 * D, D);
                layernorm_back(dx, a->x0h, *a->x0r, p[LN_SELF_W], g[LN_SELF_W], g[LN_SELF_B], dmt, D);
                /* the other tokens' keys and values, recomputed up to the LayerNorm, then their inputs;
                 * the current token's also gets its row's gradient */
                const float *tok = c->tokens + (tbn + n) * (size_t)(L - 1) * D;
                float *dtok = dtokens + (tbn + n) * (size_t)(L - 1) * D;
                memset(dtok, 0, sizeof(float) * (size_t)(L - 1) * D);
                for (int j = 0; j < L - 1; j++) {
                    float xh[D], out[D], rstd;
                    layernorm(tok + (size_t)j * D, p[LN_SELF_W], p[LN_SELF_B], xh, &rstd, out, D);
                    memset(dx, 0, sizeof(dx));
                    linear_back(p[SA_KV_W], out, dkeys + (size_t)(j + 1) * 2 * D, g[SA_KV_W], g[SA_KV_B], dx, 2 * D, D);
                    layernorm_back(dx, xh, rstd, p[LN_SELF_W], g[LN_SELF_W], g[LN_SELF_B], dtok + (size_t)j * D, D);
                }
                for (int i = 0; i < D; i++) dtok[(size_t)(L - 2) * D + i] += dcur[i];
                for (int i = 0; i < D; i++) { g[POS0][i] += dmt[i]; gmn[i] += dmt[i]; }
            }
            if (c->shared)
                for (int n = 0; n < N; n++) {
                    Agent *a = &s.agents[n];
                    memset(dx, 0, sizeof(dx));
                    linear_back(p[CA_KV_W], a->lmo, dpool + (size_t)n * 2 * D, g[CA_KV_W], g[CA_KV_B], dx, 2 * D, D);
                    layernorm_back(dx, a->lmh, *a->lmr, p[LN_MEM_W], g[LN_MEM_W], g[LN_MEM_B], gm + (size_t)n * D, D);
                }
            /* through the reset: to the learned initial memory, or to the previous step's memory.
             * detach: the memory enters each step as a constant (after the reset), so neither. */
            for (int n = 0; n < N; n++) {
                float *dmn = dm + (size_t)n * D;
                const float *gmn = gm + (size_t)n * D;
                if (c->detach) { memset(dmn, 0, sizeof(float) * D); continue; }
                if (c->reset[tbn + n]) {
                    for (int i = 0; i < D; i++) g[INIT][i] += gmn[i];
                    memset(dmn, 0, sizeof(float) * D);
                } else {
                    memcpy(dmn, gmn, sizeof(float) * D);
                }
            }
        }
        memcpy(dmemory0 + (size_t)b * N * D, dm, sizeof(float) * N * D);
    }
    scratch_free(&s);
    return 0;
}

/* The entry points: parts of the environments on OpenMP threads (parts.h). Forward args: y, memory,
 * saved (or NULL); backward args: saved, dy, dmemory, dmemory0, dtokens, then one gradient pointer
 * array per part. */
static int forward_part(const void *c, int b0, int b1, void *const *a, int part) {
    (void)part;
    return memory_loop_forward(c, b0, b1, a[0], a[1], a[2]);
}
static int backward_part(const void *c, int b0, int b1, void *const *a, int part) {
    return memory_loop_backward(c, b0, b1, a[0], a[1], a[2], a[3], a[4], a[5 + part]);
}
int memory_loop_forward_parts(const Loop *c, int parts, const int *bounds, void *const *args) {
    return run_parts(forward_part, c, parts, bounds, args);
}
int memory_loop_backward_parts(const Loop *c, int parts, const int *bounds, void *const *args) {
    return run_parts(backward_part, c, parts, bounds, args);
}
