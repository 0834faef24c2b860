#!/usr/bin/env bash
# A second PPO stage for the follower sweep's policies (docs/RESULTS.md, "GRU-follower: greedy actions, and
# 2.5 times the budget"): each seed's kept policy (docs/results/follower-train/best/) trains 16,384,000
# agent-steps more with the follower regime's settings and one change, the KL rule's learning-rate cap at
# 1e-3 instead of 1e-2; the policy of its best training-map evaluation is then tested on the 768
# validation-mazes episodes (records in docs/results/follower-train/budget/, the policy in its best/). Run from
# the repository root:
#   bash benchmarks/follower_stage2.sh CORE SEED...
# STAGE=3 LR_MAX=3e-4 trains a third stage the same way from the second stage's kept policy, with that cap
# (records and policy named CORE-sSEED-stage3-lrmaxLR_MAX). Runs go to runs/follower-budget/NAME.
# Re-run to continue: a run with checkpoints resumes, a seed with records is skipped.
set -euo pipefail
SRMT=${SRMT:-.venv/bin/srmt}
OUT=docs/results/follower-train/budget
STAGE=${STAGE:-2}
LR_MAX=${LR_MAX:-1e-3}
CORE=$1
shift
mkdir -p "$OUT/best"
for SEED in "$@"; do
    if [[ $STAGE == 2 ]]; then
        LABEL=lrmax$LR_MAX
        FROM=docs/results/follower-train/best/follower-follower-$CORE-s$SEED.pt
    elif [[ $STAGE == 3 ]]; then
        LABEL=stage3-lrmax$LR_MAX
        FROM=$OUT/best/$CORE-s$SEED-lrmax1e-3.pt
    else
        echo "STAGE must be 2 or 3, not $STAGE" >&2; exit 2
    fi
    NAME=$CORE-s$SEED-$LABEL
    RUN=runs/follower-budget/$NAME  # the label in the folder: another cap never resumes this one's run
    RECORDS=$OUT/$NAME.json.gz
    [[ -f $RECORDS ]] && { echo "$NAME: done"; continue; }
    [[ -f $FROM ]] || { echo "$NAME: no policy to start from ($FROM)" >&2; exit 2; }
    ARGS=(--preset follower-lifelong --core "$CORE" --eval-every 125 --total-steps 16384000 --lr-max "$LR_MAX"
          --seed "$SEED" --threads 1 --stop-when-solved 0 --init-from "$FROM" --out "$RUN")
    if compgen -G "$RUN/checkpoints/ckpt_*.pt" > /dev/null; then
        $SRMT train --resume --out "$RUN" --threads 1
    else  # nothing to resume: a folder left before the first checkpoint starts over
        $SRMT train "${ARGS[@]}" --force
    fi
    cp "$RUN/best.pt" "$OUT/best/$NAME.pt"
    $SRMT eval --checkpoint "$OUT/best/$NAME.pt" --suite validation-mazes --algorithm "${CORE^^}-follower-$LABEL" \
        --threads 1 --out "$RECORDS"
    rm -f "${RECORDS%.json.gz}.csv"  # the records are the data
done
