#!/usr/bin/env bash
# Parks a run of the authors' trainer in the repository, so that train.sh continues it on another machine:
# its config.json and newest checkpoint, gzipped (3.3 MB -> 1.1 MB: the Adam moments of their 16,384-row
# position table are mostly zeros), into docs/results/authors/inflight/NAME, and its learning curve so far
# into docs/results/authors/curves/NAME.csv (commit both).
#   bash benchmarks/authors/park.sh authors-sparse-srmt-s1 [DIR]
set -euo pipefail
NAME=$1; DIR=${2:-$HOME/srmt-authors}
HERE=$(cd "$(dirname "$0")" && pwd)
RUN="$DIR/train_dir/$NAME"
NEWEST=$(ls "$RUN/checkpoint_p0/"checkpoint_*.pth 2>/dev/null | sort | tail -1)
[ -n "$NEWEST" ] || { echo "park.sh: no checkpoint in $RUN/checkpoint_p0" >&2; exit 2; }
OUT="$HERE/../../docs/results/authors/inflight/$NAME"
rm -rf "$OUT.tmp" && mkdir -p "$OUT.tmp/checkpoint_p0"
cp "$RUN/config.json" "$OUT.tmp/" && gzip -c "$NEWEST" > "$OUT.tmp/checkpoint_p0/$(basename "$NEWEST").gz"
rm -rf "$OUT" && mv "$OUT.tmp" "$OUT"
echo "parked $(basename "$NEWEST") in $OUT"
python3 "$HERE/curve.py" "$RUN" "$HERE/../../docs/results/authors/curves/$NAME.csv"
