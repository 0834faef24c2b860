#!/usr/bin/env bash
# A second PPO stage for the follower sweep's policies (docs/RESULTS.md, "GRU-follower: greedy actions, and
# 2.5 times the budget"): each seed's kept policy (docs/results/follower-train/best/) trains 16,384,000
# agent-steps more with the follower regime's settings and one change, the KL rule's learning-rate cap at
# 1e-3 instead of 1e-2; the policy of its best training-map evaluation is then tested on the 768
# validation-mazes episodes (records in docs/results/follower-train/budget/, the policy in its best/). Run from
# the repository root:
#   bash benchmarks/follower_stage2.sh CORE SEED...
# Re-run to continue: a run with checkpoints resumes, a seed with records is skipped.
set -euo pipefail
SRMT=${SRMT:-.venv/bin/srmt}
OUT=docs/results/follower-train/budget
CORE=$1
shift
mkdir -p "$OUT/best"
for SEED in "$@"; do
    RUN=runs/stage2-$CORE-s$SEED
    RECORDS=$OUT/$CORE-s$SEED-lrmax1e-3.json.gz
    [[ -f $RECORDS ]] && { echo "$CORE seed $SEED: done"; continue; }
    ARGS=(--preset follower-lifelong --core "$CORE" --eval-every 125 --total-steps 16384000 --lr-max 1e-3
          --seed "$SEED" --threads 1 --stop-when-solved 0
          --init-from "docs/results/follower-train/best/follower-follower-$CORE-s$SEED.pt" --out "$RUN")
    if compgen -G "$RUN/checkpoints/ckpt_*.pt" > /dev/null; then
        $SRMT train --resume --out "$RUN" --threads 1
    else  # nothing to resume: a folder left before the first checkpoint starts over
        $SRMT train "${ARGS[@]}" --force
    fi
    cp "$RUN/best.pt" "$OUT/best/$CORE-s$SEED-lrmax1e-3.pt"
    $SRMT eval --checkpoint "$OUT/best/$CORE-s$SEED-lrmax1e-3.pt" --suite validation-mazes --algorithm "${CORE^^}-follower-lrmax1e-3" \
        --threads 1 --out "$RECORDS"
    rm -f "${RECORDS%.json.gz}.csv"  # the records are the data
done
