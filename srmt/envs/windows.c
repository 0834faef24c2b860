/* Observation windows of the engine's storage (observe.py), for a CPU batch: per agent, the S x S
 * windows of the obstacle plane and of POGEMA's agent board around its cell, and a third channel.
 * Everything either observation needs: POGEMA's (obstacles, board, own goal marker) and SRMT's
 * (shortest path minus obstacles, board, the other agents' goals).
 *
 * Why C: at radius 2 a window row is 5 floats. PyTorch's index_select spent ~7 ns per row and the
 * row offsets and goal slot another dozen small ops, so the observation was ~40% of a Bottleneck
 * engine step; SRMT's path marker walked all agents' paths in lockstep, ~6 ops per cell of the
 * longest one. Here it is one pass over the agents, split over torch's threads (parts.h). */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "parts.h"

#ifndef SIDE
#error "build with -DSIDE=<window side, 2 * radius + 1>"
#endif
#define R (SIDE / 2)
#define AREA (SIDE * SIDE)

enum { GOAL_NONE = 0, GOAL_OWN = 1, GOAL_OTHERS = 2 };

typedef struct {
    int64_t N;        /* agent slots per environment */
    int64_t W;        /* canvas width */
    int64_t cells;    /* canvas cells; a plane is cells + 1 floats (the sink) */
    float obstacle;   /* the obstacle channel's value for an obstacle: 1 (POGEMA) or -1 (SRMT) */
    int goal_channel; /* the third channel: GOAL_NONE zeros, GOAL_OWN the agent's goal (projected onto
                         the window's edge, POGEMA's get_square_target), GOAL_OTHERS the goals of the
                         environment's other existing agents that lie inside the window */
} Windows;

static inline int64_t clamp_r(int64_t d) { return d < -R ? -R : d > R ? R : d; }

/* Marks the agent's shortest path on the first channel, from its cell p until the path ends or first
 * leaves the window: the channel holds path - obstacle (a path cell is free, so 1). */
static void mark_path(float *o, const int64_t *next, int64_t p, int64_t W) {
    const int64_t prow = p / W, pcol = p % W;
    o[AREA / 2] += 1.0f;
    for (int64_t cur = p, k = 0; k < AREA - 1; k++) {
        const int64_t nxt = next[cur], dr = nxt / W - prow, dc = nxt % W - pcol;
        if (nxt == cur || dr < -R || dr > R || dc < -R || dc > R) return;
        o[(dr + R) * SIDE + dc + R] += 1.0f; /* a shortest path never comes back to a cell */
        cur = nxt;
    }
}

/* args: storage (float, B pairs of planes), pos, goal (int64 B*N), out (float B*N*3*AREA), next
 * (int64 B*N*(cells+1) path fields, or NULL: no path), exists (uint8 B*N; GOAL_OTHERS only).
 * -1: no scratch memory; -2: a window would leave the canvas (a position outside the border). */
static int windows_part(const void *ctx, int start, int stop, void *const *args, int part) {
    (void)part;
    const Windows *c = ctx;
    const float *storage = args[0];
    const int64_t *pos = args[1], *goal = args[2], *next = args[4];
    const uint8_t *exists = args[5];
    float *out = args[3];
    const int64_t N = c->N, W = c->W, plane = c->cells + 1;
    int64_t *goal_rc = c->goal_channel == GOAL_OTHERS ? malloc(sizeof(int64_t) * 2 * N) : NULL;
    if (c->goal_channel == GOAL_OTHERS && goal_rc == NULL) return -1;
    int code = 0;
    for (int64_t b = start; b < stop && code == 0; b++) {
        const float *obst = storage + b * 2 * plane, *board = obst + plane;
        if (goal_rc)
            for (int64_t j = 0; j < N; j++) goal_rc[2 * j] = goal[b * N + j] / W, goal_rc[2 * j + 1] = goal[b * N + j] % W;
        for (int64_t n = 0; n < N; n++) {
            const int64_t i = b * N + n, p = pos[i];
            if (p - R * W - R < 0 || p + R * W + R >= c->cells) {
                code = -2;
                break;
            }
            float *o = out + i * 3 * AREA;
            for (int row = 0; row < SIDE; row++) {
                const int64_t first = p + (row - R) * W - R;
                for (int k = 0; k < SIDE; k++) o[row * SIDE + k] = obst[first + k] * c->obstacle + 0.0f; /* no -0 */
                memcpy(o + AREA + row * SIDE, board + first, sizeof(float) * SIDE);
            }
            if (next) mark_path(o, next + i * plane, p, W);
            float *third = o + 2 * AREA;
            memset(third, 0, sizeof(float) * AREA);
            const int64_t prow = p / W, pcol = p % W;
            if (c->goal_channel == GOAL_OWN) {
                third[(clamp_r(goal[i] / W - prow) + R) * SIDE + clamp_r(goal[i] % W - pcol) + R] = 1.0f;
            } else if (goal_rc) {
                for (int64_t j = 0; j < N; j++) {
                    const int64_t dr = goal_rc[2 * j] - prow, dc = goal_rc[2 * j + 1] - pcol;
                    if (j != n && exists[b * N + j] && dr >= -R && dr <= R && dc >= -R && dc <= R)
                        third[(dr + R) * SIDE + dc + R] = 1.0f;
                }
            }
        }
    }
    free(goal_rc);
    return code;
}

int windows_parts(const Windows *c, int parts, const int *bounds, void *const *args) {
    return run_parts(windows_part, c, parts, bounds, args);
}
