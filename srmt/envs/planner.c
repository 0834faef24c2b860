/* Follower's planner (Skrynnik et al., "Learn to Follow", AAAI 2024), batched over environments and
 * agents for the CPU: per agent, an A* path on the global static map from its cell to its goal, where
 * entering a cell costs that cell's static congestion penalty plus how often the agent has seen other
 * agents on it since its goal last changed. planner.py holds the Python reference of the same
 * algorithm, which tests compare against, and the description of every choice below.
 *
 * The open list is a binary heap operated exactly as libstdc++'s std::priority_queue (push_heap /
 * pop_heap with its hole-filling sift), and every cost is a float32 sum in the same order as the
 * published planner, so that ties between equally good paths fall the same way and our paths are the
 * published planner's paths, not merely paths of equal cost. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "parts.h"

#define INF_COST 1e9f /* the published planner's INF, as a float */

typedef struct {
    int64_t N;        /* agent slots per environment */
    int64_t W;        /* canvas width */
    int64_t cells;    /* canvas cells; a plane of the engine's storage is cells + 1 floats */
    int64_t R;        /* radius of the window the agent sees other agents in (the engine's) */
    int64_t L;        /* path prefix capacity: (2R + 1)^2 */
    int static_cost;  /* step cost: the entered cell's static penalty (else 1) ... */
    float dynamic_cost; /* ... plus this weight (0: none) times the agent's count of others seen on it */
} Planner;

typedef struct {
    float g, f;
    int32_t cell;
} Node;

/* std::greater<Node> of the published planner: f first, then g, with a tolerance of 1e-5 on f. */
static inline int greater(const Node *a, const Node *b) {
    return a->f > b->f || (fabsf(a->f - b->f) < 1e-5f && a->g > b->g);
}

typedef struct {
    Node *v;
    int64_t n, cap;
} Heap;

static int heap_reserve(Heap *h, int64_t n) {
    if (n <= h->cap) return 0;
    int64_t cap = h->cap ? 2 * h->cap : 1024;
    while (cap < n) cap *= 2;
    Node *v = realloc(h->v, sizeof(Node) * cap);
    if (!v) return -1;
    h->v = v;
    h->cap = cap;
    return 0;
}

/* libstdc++'s __push_heap: the hole moves up while its parent compares "less" (greater) than value. */
static void sift_up(Node *v, int64_t hole, int64_t top, Node value) {
    int64_t parent = (hole - 1) / 2;
    while (hole > top && greater(&v[parent], &value)) {
        v[hole] = v[parent];
        hole = parent;
        parent = (hole - 1) / 2;
    }
    v[hole] = value;
}

static int heap_push(Heap *h, Node value) {
    if (heap_reserve(h, h->n + 1)) return -1;
    h->n++;
    sift_up(h->v, h->n - 1, 0, value);
    return 0;
}

/* libstdc++'s pop_heap then pop_back: the last element fills a hole sifted down from the root along
 * the preferred children, then moves up. */
static Node heap_pop(Heap *h) {
    Node *v = h->v, top = v[0];
    const int64_t len = h->n - 1;
    if (len > 0) {
        const Node value = v[len];
        int64_t hole = 0, child = 0;
        while (child < (len - 1) / 2) {
            child = 2 * (child + 1);
            if (greater(&v[child], &v[child - 1])) child--;
            v[hole] = v[child];
            hole = child;
        }
        if ((len & 1) == 0 && child == (len - 2) / 2) {
            child = 2 * (child + 1);
            v[hole] = v[child - 1];
            hole = child - 1;
        }
        sift_up(v, hole, 0, value);
    }
    h->n = len;
    return top;
}

/* right, down, up, left: the published planner's neighbour order */
static inline void neighbours(int64_t W, int64_t out[4]) {
    out[0] = 1;
    out[1] = W;
    out[2] = -W;
    out[3] = -1;
}

static inline float step_cost(const Planner *c, const float *penalty, const float *seen, int64_t n) {
    float cost = c->static_cost ? penalty[n] : 1.0f;
    if (c->dynamic_cost != 0.0f) cost += c->dynamic_cost * seen[n]; /* 1 x seen: exact, as published */
    return cost;
}

/* Dijkstra from the goal (no stale-entry check, as published): h[x] = cheapest sum of the penalties of
 * the cells entered walking from the goal to x. */
static int goal_distances(const Planner *c, const float *obst, const float *penalty, int64_t goal, float *h,
                          Heap *heap) {
    int64_t d[4];
    neighbours(c->W, d);
    for (int64_t i = 0; i < c->cells; i++) h[i] = INF_COST;
    h[goal] = 0.0f;
    heap->n = 0;
    if (heap_push(heap, (Node){0.0f, 0.0f, (int32_t)goal})) return -1;
    while (heap->n) {
        const Node cur = heap_pop(heap);
        for (int k = 0; k < 4; k++) {
            const int64_t n = cur.cell + d[k];
            if (obst[n] != 0.0f) continue;
            const float g = cur.g + (c->static_cost ? penalty[n] : 1.0f);
            if (h[n] > g) {
                if (heap_push(heap, (Node){g, g, (int32_t)n})) return -1;
                h[n] = g;
            }
        }
    }
    return 0;
}

/* A* from start to goal; writes the path start..goal, cut where it first leaves the agent's window
 * (the observation marks no more), into path[0..L) and returns its length (0: no path), or -1. */
static int64_t plan(const Planner *c, const float *obst, const float *penalty, const float *seen, const float *h,
                    int64_t start, int64_t goal, float *g, int32_t *parent, int64_t *chain, Heap *heap, int64_t *path,
                    int64_t *waypoint) {
    int64_t d[4];
    neighbours(c->W, d);
    for (int64_t i = 0; i < c->cells; i++) g[i] = INF_COST;
    /* As published: the start's own g stays INF (only its heap entry has 0), so a neighbour may
     * relax it again; that entry takes part in the heap's order like any other. */
    heap->n = 0;
    if (heap_push(heap, (Node){0.0f, 0.0f + h[start], (int32_t)start})) return -1;
    int64_t cur_cell = -1;
    while (heap->n && cur_cell != goal) {
        const Node cur = heap_pop(heap);
        cur_cell = cur.cell;
        if (g[cur.cell] < cur.g) continue;
        for (int k = 0; k < 4; k++) {
            const int64_t n = cur.cell + d[k];
            if (obst[n] != 0.0f) continue;
            const float gn = cur.g + step_cost(c, penalty, seen, n);
            if (g[n] > gn) {
                if (heap_push(heap, (Node){gn, gn + h[n], (int32_t)n})) return -1;
                g[n] = gn;
                parent[n] = cur.cell;
            }
        }
    }
    *waypoint = goal; /* no path: the published wrapper's next goal is the goal itself */
    if (!(g[goal] < INF_COST) || goal == start) return 0;
    /* The path backwards from the goal into chain[], then forwards from the start until it first
     * leaves the window. */
    int64_t steps = 0;
    for (int64_t x = goal; x != start; x = parent[x]) chain[steps++] = x;
    *waypoint = chain[steps - 1];
    const int64_t R = c->R, W = c->W, prow = start / W, pcol = start % W;
    int64_t len = 1;
    path[0] = start;
    for (int64_t k = steps - 1; k >= 0 && len < c->L; k--) {
        const int64_t dr = chain[k] / W - prow, dc = chain[k] % W - pcol;
        if (dr < -R || dr > R || dc < -R || dc > R) break;
        path[len++] = chain[k];
    }
    return len;
}

/* args: storage (float: B pairs of planes, obstacles then POGEMA's agent board), penalty (float B*cells),
 * pos, goal (int64 B*N), update (uint8 B*N: agents to plan for), seen (float B*N*cells), h (float
 * B*N*cells), h_goal (int64 B*N: the goal h and seen belong to, -1 none), path (int64 B*N*L), path_len
 * (int64 B*N), waypoint (int64 B*N). */
static int planner_part(const void *ctx, int start, int stop, void *const *args, int part) {
    (void)part;
    const Planner *c = ctx;
    const float *storage = args[0], *penalty_all = args[1];
    const int64_t *pos = args[2], *goal = args[3];
    const uint8_t *update = args[4];
    float *seen_all = args[5], *h_all = args[6];
    int64_t *h_goal = args[7], *path_all = args[8], *path_len = args[9], *waypoint = args[10];
    const int64_t N = c->N, cells = c->cells, plane = cells + 1, W = c->W, R = c->R;
    float *g = malloc(sizeof(float) * cells);
    int32_t *parent = malloc(sizeof(int32_t) * cells);
    int64_t *chain = malloc(sizeof(int64_t) * cells);
    Heap heap = {0};
    int code = (g && parent && chain && !heap_reserve(&heap, cells)) ? 0 : -1;
    for (int64_t b = start; b < stop && !code; b++) {
        const float *obst = storage + b * 2 * plane, *board = obst + plane, *penalty = penalty_all + b * cells;
        for (int64_t i = b * N; i < (b + 1) * N && !code; i++) {
            if (!update[i]) continue;
            float *seen = seen_all + i * cells, *h = h_all + i * cells;
            const int64_t p = pos[i];
            if (h_goal[i] != goal[i]) { /* a new goal: new heuristic, forget the agents seen */
                memset(seen, 0, sizeof(float) * cells);
                if (goal_distances(c, obst, penalty, goal[i], h, &heap)) code = -1;
                h_goal[i] = goal[i];
            }
            for (int64_t dr = -R; dr <= R; dr++)
                for (int64_t dc = -R; dc <= R; dc++) {
                    const int64_t q = p + dr * W + dc;
                    if ((dr || dc) && board[q] != 0.0f) seen[q] += 1.0f;
                }
            const int64_t len = plan(c, obst, penalty, seen, h, p, goal[i], g, parent, chain, &heap,
                                     path_all + i * c->L, &waypoint[i]);
            if (len < 0) code = -1;
            path_len[i] = len;
        }
    }
    free(g);
    free(parent);
    free(chain);
    free(heap.v);
    return code;
}

int planner_parts(const Planner *ctx, int parts, const int *bounds, void *const *args) {
    return run_parts(planner_part, ctx, parts, bounds, args);
}

/* Static congestion penalties of one environment's canvas (published: precompute_penalty_matrix): for
 * each free map cell, the mean BFS distance to every other reachable cell (a float32 running sum in
 * row-major order), then max / mean, so that central cells, near to everything, cost the most.
 * args: obstacles (float cells), out (float cells; 0 off the map and on obstacles). r: the border. */
int static_penalties(const Planner *c, int64_t r, int64_t h_map, int64_t w_map, const float *obst, float *out) {
    const int64_t cells = c->cells, W = c->W;
    int32_t *dist = malloc(sizeof(int32_t) * cells);
    int64_t *queue = malloc(sizeof(int64_t) * cells), d[4];
    if (!dist || !queue) {
        free(dist);
        free(queue);
        return -1;
    }
    neighbours(W, d);
    memset(out, 0, sizeof(float) * cells);
    float max_mean = 0.0f;
    for (int64_t row = r; row < r + h_map; row++)
        for (int64_t col = r; col < r + w_map; col++) {
            const int64_t s = row * W + col;
            if (obst[s] != 0.0f) continue;
            for (int64_t i = 0; i < cells; i++) dist[i] = -1;
            int64_t head = 0, tail = 0;
            dist[s] = 0;
            queue[tail++] = s;
            while (head < tail) {
                const int64_t x = queue[head++];
                for (int k = 0; k < 4; k++) {
                    const int64_t n = x + d[k];
                    if (obst[n] == 0.0f && dist[n] < 0) {
                        dist[n] = dist[x] + 1;
                        queue[tail++] = n;
                    }
                }
            }
            float sum = 0.0f, count = 0.0f;
            for (int64_t i = 0; i < cells; i++)
                if (dist[i] > 0) {
                    sum += (float)dist[i];
                    count += 1.0f;
                }
            /* An isolated cell (published: 0/0) is never entered: any finite penalty will do. */
            out[s] = count > 0.0f ? sum / count : 0.0f;
            max_mean = fmaxf(max_mean, out[s]);
        }
    for (int64_t row = r; row < r + h_map; row++)
        for (int64_t col = r; col < r + w_map; col++) {
            const int64_t s = row * W + col;
            if (obst[s] == 0.0f) out[s] = out[s] > 0.0f ? max_mean / out[s] : 1.0f;
        }
    free(dist);
    free(queue);
    return 0;
}
