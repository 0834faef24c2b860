/* The observation's window rows: runs of WIDTH consecutive floats of the engine's storage, one per
 * start offset, copied side by side (observe.py's read_windows).
 *
 * Why C: torch.index_select over rows of 5-15 floats spent ~10 ns per row (a third of a Bottleneck
 * engine step went to the observation); a copy of a compile-time width is a few instructions. Offsets
 * are checked against the storage's length first, so a bad one is an error, not a stray read. */
#include <stdint.h>
#include <string.h>

#ifndef WIDTH
#error "build with -DWIDTH=<window side>"
#endif

/* out[i * WIDTH .. +WIDTH) = storage[starts[i] .. +WIDTH) for i < count; -1 (nothing copied) when
 * a start is outside [0, rows), rows = the number of whole runs in the storage. */
int read_rows(const float *storage, int64_t rows, const int64_t *starts, int64_t count, float *out) {
    for (int64_t i = 0; i < count; i++)
        if (starts[i] < 0 || starts[i] >= rows) return -1;
    for (int64_t i = 0; i < count; i++) memcpy(out + i * WIDTH, storage + starts[i], sizeof(float) * WIDTH);
    return 0;
}
