/* Observation windows of the engine's storage (observe.py), for a CPU batch: per agent, the S x S
 * windows of the obstacle plane and of POGEMA's agent board around its cell, and a third channel
 * of zeros with, optionally, a one at its goal's slot (POGEMA's get_square_target).
 *
 * Why C: at radius 2 a window row is 5 floats. PyTorch's index_select spent ~7 ns per row and the
 * row offsets and goal slot another dozen small ops, so the observation was ~40% of a Bottleneck
 * engine step; here it is one pass over the agents, split over torch's threads (parts.h). */
#include <stdint.h>
#include <string.h>

#include "parts.h"

#ifndef SIDE
#error "build with -DSIDE=<window side, 2 * radius + 1>"
#endif
#define R (SIDE / 2)
#define AREA (SIDE * SIDE)

typedef struct {
    int64_t N;          /* agent slots per environment */
    int64_t W;          /* canvas width */
    int64_t cells;      /* canvas cells; a plane is cells + 1 floats (the sink) */
    float obstacle;     /* the obstacle channel's value for an obstacle: 1 (POGEMA) or -1 (SRMT) */
    int goal_marker;    /* 1: the third channel marks the agent's goal; 0: all zeros */
} Windows;

/* args: storage (float, B planes pairs), pos (int64 B*N), goal (int64 B*N), out (float B*N*3*AREA).
 * -2 where a window would leave the canvas (a position outside the border: a bug in the caller). */
static int windows_part(const void *ctx, int start, int stop, void *const *args, int part) {
    (void)part;
    const Windows *c = ctx;
    const float *storage = args[0];
    const int64_t *pos = args[1], *goal = args[2];
    float *out = args[3];
    const int64_t W = c->W, plane = c->cells + 1;
    for (int64_t b = start; b < stop; b++) {
        const float *obst = storage + b * 2 * plane, *board = obst + plane;
        for (int64_t n = 0; n < c->N; n++) {
            const int64_t i = b * c->N + n, p = pos[i];
            if (p - R * W - R < 0 || p + R * W + R >= c->cells) return -2;
            float *o = out + i * 3 * AREA;
            for (int row = 0; row < SIDE; row++) {
                const int64_t first = p + (row - R) * W - R;
                for (int k = 0; k < SIDE; k++) o[row * SIDE + k] = obst[first + k] * c->obstacle + 0.0f;  /* + 0: -0 becomes 0 */
                memcpy(o + AREA + row * SIDE, board + first, sizeof(float) * SIDE);
            }
            memset(o + 2 * AREA, 0, sizeof(float) * AREA);
            if (c->goal_marker) {
                int64_t dr = goal[i] / W - p / W, dc = goal[i] % W - p % W;
                dr = dr < -R ? -R : dr > R ? R : dr;
                dc = dc < -R ? -R : dc > R ? R : dc;
                o[2 * AREA + (dr + R) * SIDE + dc + R] = 1.0f;
            }
        }
    }
    return 0;
}

int windows_parts(const Windows *c, int parts, const int *bounds, void *const *args) {
    return run_parts(windows_part, c, parts, bounds, args);
}
