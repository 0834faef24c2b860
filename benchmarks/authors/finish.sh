#!/usr/bin/env bash
# What follows a finished run of the authors' trainer (2e7 agent-steps): its learning curve, its newest
# checkpoint converted into ours (docs/results/authors/best/NAME.pt, ~50 kB), that policy on the 580
# bottleneck-test episodes by srmt eval (NAME-test.json.gz, algorithm SRMT-authors / RMT-authors /
# EMPTY-authors), the same checkpoint on 80 of those episodes by their own evaluation in their stack
# (NAME-own-eval.json.gz), and the run's park removed. Run from the repository root:
#   bash benchmarks/authors/finish.sh authors-sparse-srmt-s1 [DIR]
set -euo pipefail
NAME=$1; DIR=${2:-$HOME/srmt-authors}
HERE=$(cd "$(dirname "$0")" && pwd)
SRMT=${SRMT:-$(pwd)/.venv/bin/srmt}
RUN="$DIR/train_dir/$NAME"
OUT=${AUTHORS_RESULTS:-$HERE/../../docs/results/authors}
NEWEST=$(ls "$RUN/checkpoint_p0/"checkpoint_*.pth 2>/dev/null | sort | tail -1)
[ -n "$NEWEST" ] || { echo "finish.sh: no checkpoint in $RUN/checkpoint_p0" >&2; exit 2; }
STEPS=$(basename "$NEWEST" .pth); STEPS=${STEPS##*_}
[ "$STEPS" -ge 20000000 ] || { echo "finish.sh: $NAME is at $STEPS agent-steps, not 2e7: train.sh it on" >&2; exit 2; }
CORE=$(echo "$NAME" | sed -E 's/^authors-sparse-([a-z]+)-s[0-9]+$/\1/')
ALGO=$(echo "$CORE" | tr '[:lower:]' '[:upper:]')-authors
python3 "$HERE/curve.py" "$RUN" "$OUT/curves/$NAME.csv"
mkdir -p "$OUT/best"
"$SRMT" import-authors "$NEWEST" --out "$OUT/best/$NAME.pt"
"$SRMT" eval --checkpoint "$OUT/best/$NAME.pt" --suite bottleneck-test --algorithm "$ALGO" --threads 1 \
    --out "$OUT/$NAME-test.json.gz" && rm -f "$OUT/$NAME-test.csv"  # the records are the data
# their evaluation on a part of the test (80 episodes: 8 corridors x the 10 seeds), for srmt report
( cd "$DIR/srmt" && OMP_NUM_THREADS=1 "$DIR/venv/bin/python" "$HERE/eval_theirs.py" "$RUN" "$OUT/$NAME-own-eval.json" \
    --checkpoint "$NEWEST" --name "$ALGO-own-eval" > "$RUN/own-eval.log" 2>&1 ) && gzip -f "$OUT/$NAME-own-eval.json"
rm -rf "$OUT/inflight/$NAME"
echo "$NAME: finished at $STEPS agent-steps; records in $OUT"
