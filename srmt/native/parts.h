/* Splitting a kernel's work into parts (ranges of environments or samples), one per thread.
 *
 * The threads are OpenMP's: built with -fopenmp the library links libgomp.so.1, which the dynamic
 * loader resolves to the copy torch has already loaded, so the parts run on torch's own thread pool
 * (its size follows torch.set_num_threads). Separate Python threads were measured no faster on 2 threads
 * than on 1: torch's OpenMP workers spin between ops and held the second core. Built without OpenMP,
 * the parts run one after another. */
#ifndef SRMT_PARTS_H
#define SRMT_PARTS_H

/* One part: [start, stop); args are the kernel's pointers, part its index (for per-part buffers). */
typedef int (*part_fn)(const void *ctx, int start, int stop, void *const *args, int part);

/* fn over the parts bounded by bounds[0..parts]; the most negative return code, 0 if none failed. */
static int run_parts(part_fn fn, const void *ctx, int parts, const int *bounds, void *const *args) {
    int code = 0;
#pragma omp parallel for num_threads(parts) schedule(static, 1) reduction(min : code)
    for (int i = 0; i < parts; i++) {
        const int r = fn(ctx, bounds[i], bounds[i + 1], args, i);
        if (r < code) code = r;
    }
    return code;
}

#endif
