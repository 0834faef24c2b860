// One PIBT step of one environment, decision for decision ``scripted.pibt_step`` (the Python reference):
// the same priority order, the same candidate order (distance to the goal, ties by a uniform draw from the
// environment's numpy PCG64 stream, drawn in the same order; with ``random_ties`` 0 ties keep the move
// order and nothing is drawn), the same recursion. The stream's state comes
// in and goes back out, so the Python generator continues exactly where this step left it. With ``pref``
// (a learned policy's ranking of its five moves, CS-PIBT's collision shield) the candidates are ordered by
// it instead of by distance, and nothing is drawn either. With ``first`` (an agent's cell to try before all
// others, Follower's waypoint for ``pibt-follower``; -1: none) that cell comes first, the rest by distance.
#include <stdint.h>
#include <stdlib.h>

typedef unsigned __int128 u128;

// numpy's PCG64: a 128-bit LCG advanced before each output, XSL-RR output; random() takes the top 53 bits.
static const u128 PCG_MULT = ((u128)2549297995355413924ULL << 64) | (u128)4865540595714422341ULL;

typedef struct {
    u128 state, inc;
} Pcg;

static double next_double(Pcg* g) {
    g->state = g->state * PCG_MULT + g->inc;
    uint64_t hi = (uint64_t)(g->state >> 64), lo = (uint64_t)g->state;
    unsigned rot = (unsigned)(g->state >> 122);
    uint64_t x = hi ^ lo;
    uint64_t out = (x >> rot) | (x << ((-rot) & 63));
    return (double)(out >> 11) * (1.0 / 9007199254740992.0);
}

typedef struct {
    const int64_t* pos;      // (N,) canvas cell of each agent
    const uint8_t* free;     // (cells,) 1 where free
    const int32_t* const* dist;  // (N,) each planned agent's distance field (cells,), NULL for the others
    const int64_t* steps;    // the 5 moves as canvas offsets, pogema's order
    int64_t* target;         // (N,) next cell, -1 while unplanned
    int64_t* taken;          // (cells,) agent that claimed a cell, -1 if none
    int64_t* here;           // (cells,) agent standing on a cell, -1 if none
    const double* pref;      // (N, 5) rank key of each move (lower first), or NULL: by distance
    const int64_t* first;    // (N,) the cell each agent tries first, -1 for none; or NULL
    Pcg rng;
    int random_ties;
} Step;

static int plan(Step* s, int64_t i, int64_t asker) {
    int64_t cur = s->pos[i];
    int64_t cells[5];
    int32_t d[5];
    double r[5];
    int n = 0;
    for (int k = 0; k < 5; k++) {  // the free cells in move order, each with its draw (Python's sort key)
        int64_t c = cur + s->steps[k];
        if (!s->free[c]) continue;
        cells[n] = c;
        if (s->pref) {  // the key alone; a distance of 0 for every cell leaves the sort to it
            d[n] = 0;
            r[n] = s->pref[5 * i + k];
        } else {
            d[n] = (s->first && c == s->first[i]) ? -1 : s->dist[i][c];
            r[n] = s->random_ties ? next_double(&s->rng) : 0.0;
        }
        n++;
    }
    for (int a = 1; a < n; a++) {  // stable insertion sort by (distance, draw)
        int64_t c = cells[a];
        int32_t dc = d[a];
        double rc = r[a];
        int b = a - 1;
        while (b >= 0 && (d[b] > dc || (d[b] == dc && r[b] > rc))) {
            cells[b + 1] = cells[b], d[b + 1] = d[b], r[b + 1] = r[b];
            b--;
        }
        cells[b + 1] = c, d[b + 1] = dc, r[b + 1] = rc;
    }
    for (int a = 0; a < n; a++) {
        int64_t c = cells[a];
        if (s->taken[c] >= 0 || (asker >= 0 && c == s->pos[asker])) continue;
        s->target[i] = c;
        s->taken[c] = i;
        int64_t k = s->here[c];
        if (k >= 0 && k != i && s->target[k] < 0 && !plan(s, k, i)) continue;  // k stays: try the next cell
        return 1;
    }
    s->target[i] = cur;
    s->taken[cur] = i;
    return 0;
}

// ``order``: the planned agents by falling priority (ties by index, as Python's stable sort). ``taken`` and
// ``here`` come in filled with -1 and go back so; ``rng`` is {state_hi, state_lo, inc_hi, inc_lo}; ``pref``
// (N, 5) or NULL; ``first`` (N,) or NULL.
int pibt_step(const int64_t* pos, const uint8_t* free, const int32_t* const* dist, const int64_t* order,
              int64_t n_order, const int64_t* steps, int64_t* target, int64_t* taken, int64_t* here,
              uint64_t* rng, int64_t random_ties, const double* pref, const int64_t* first) {
    Step s = {pos, free, dist, steps, target, taken, here, pref, first,
              {((u128)rng[0] << 64) | rng[1], ((u128)rng[2] << 64) | rng[3]}, (int)random_ties};
    for (int64_t j = 0; j < n_order; j++) here[pos[order[j]]] = order[j];
    for (int64_t j = 0; j < n_order; j++)
        if (target[order[j]] < 0) plan(&s, order[j], -1);
    for (int64_t j = 0; j < n_order; j++) {
        int64_t i = order[j];
        here[pos[i]] = -1;
        taken[target[i]] = -1;
    }
    rng[0] = (uint64_t)(s.rng.state >> 64), rng[1] = (uint64_t)s.rng.state;
    return 0;
}

// Distance fields for PIBT: for each of ``n`` goals (canvas cells of environment rows ``env``), the moves
// from every canvas cell to it over that environment's free cells (``free``: (B, cells)), BIG where
// unreachable or blocked; out: (n, cells + 1), the last cell the canvas's sink. What ``bfs_distances``
// gives, placed on the canvas, without the PyTorch wavefront: one queue pass per goal.
int bfs_fields(const uint8_t* free, int64_t cells, int64_t W, const int64_t* env, const int64_t* goals, int64_t n,
               int32_t* out, int64_t* queue) {
    const int32_t BIG = 1 << 30;
    const int64_t steps[4] = {-W, W, -1, 1};
    for (int64_t g = 0; g < n; g++) {
        const uint8_t* f = free + env[g] * cells;
        int32_t* d = out + g * (cells + 1);
        for (int64_t c = 0; c <= cells; c++) d[c] = BIG;
        int64_t head = 0, tail = 0;
        d[goals[g]] = 0;
        queue[tail++] = goals[g];
        while (head < tail) {
            int64_t c = queue[head++];
            for (int k = 0; k < 4; k++) {
                int64_t q = c + steps[k];
                if (q < 0 || q >= cells || !f[q] || d[q] != BIG) continue;
                d[q] = d[c] + 1;
                queue[tail++] = q;
            }
        }
    }
    return 0;
}

// ``pibt_step`` for B environments of N agents at once: agent (b, i) is planned where ``active`` is set, in
// the order of falling ``priority`` (ties by index); ``dist`` holds each planned agent's field address,
// ``rng`` each environment's stream (B, 4), ``target`` (B, N) comes out (-1 for the agents not planned);
// ``pref`` (B, N, 5) or NULL, ``first`` (B, N) or NULL.
int pibt_batch(int64_t B, int64_t N, int64_t cells, int64_t random_ties, const int64_t* pos, const uint8_t* free,
               const uint8_t* active,
               const int32_t* const* dist, const double* priority, const int64_t* steps, uint64_t* rng,
               int64_t* target, int64_t* taken, int64_t* here, int64_t* order, const double* pref,
               const int64_t* first) {
    for (int64_t b = 0; b < B; b++) {
        const double* p = priority + b * N;
        int64_t n = 0;
        for (int64_t i = 0; i < N; i++) {  // stable insertion by falling priority: Python's sorted(key=-p)
            if (!active[b * N + i]) continue;
            int64_t j = n++;
            while (j > 0 && -p[order[j - 1]] > -p[i]) {
                order[j] = order[j - 1];
                j--;
            }
            order[j] = i;
        }
        for (int64_t i = 0; i < N; i++) target[b * N + i] = -1;
        pibt_step(pos + b * N, free + b * cells, dist + b * N, order, n, steps, target + b * N, taken, here,
                  rng + 4 * b, random_ties, pref ? pref + 5 * N * b : NULL, first ? first + N * b : NULL);
    }
    return 0;
}
