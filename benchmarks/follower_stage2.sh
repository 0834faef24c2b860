#!/usr/bin/env bash
# A second PPO stage for the follower sweep's policies (docs/RESULTS.md, "GRU-follower: greedy actions, and
# 2.5 times the budget"): each seed's kept policy (docs/results/follower-train/best/) trains 16,384,000
# agent-steps more with the follower regime's settings and one change, the KL rule's learning-rate cap at
# 1e-3 instead of 1e-2; the policy of its best training-map evaluation is then tested on the 768
# validation-mazes episodes (records in docs/results/follower-train/budget/, the policy in its best/). Run from
# the repository root:
#   bash benchmarks/follower_stage2.sh CORE SEED...
# STAGE=3 LR_MAX=3e-4 trains a third stage the same way from the second stage's kept policy, with that cap
# (records and policy named CORE-sSEED-stage3-lrmaxLR_MAX). STAGE=random LR_MAX=3e-4 trains from the third
# stage's policy on the benchmark's random training maps (lifelong-random) for 8,192,000 agent-steps and tests
# the kept policy on validation-mazes and on the zero-shot sets (eval_zero_shot: validation-random and the
# warehouse at 192 agents), the start policy on the zero-shot sets too, for the paired comparison. STAGE=dense
# LR_MAX=3e-4 is the random stage's run on the training mazes with 80 agents per environment instead of 64 (88
# or more do not fit every training maze; 26 environments, so a gradient step holds 16,640 agent-steps, near the
# 16,384 of the others), tested the same way. Runs go to
# runs/follower-budget/NAME. Re-run to continue: a run with checkpoints resumes, a finished test is skipped.
set -euo pipefail
SRMT=${SRMT:-.venv/bin/srmt}
source "$(dirname "$0")/eval_once.sh"
OUT=docs/results/follower-train/budget
STAGE=${STAGE:-2}
LR_MAX=${LR_MAX:-1e-3}
CORE=$1
shift
mkdir -p "$OUT/best"
for SEED in "$@"; do
    TRAIN=(--total-steps 16384000)
    if [[ $STAGE == 2 ]]; then
        LABEL=lrmax$LR_MAX
        FROM=docs/results/follower-train/best/follower-follower-$CORE-s$SEED.pt
    elif [[ $STAGE == 3 ]]; then
        LABEL=stage3-lrmax$LR_MAX
        FROM=$OUT/best/$CORE-s$SEED-lrmax1e-3.pt
    elif [[ $STAGE == random || $STAGE == dense ]]; then  # from the third stage, 8,192,000 agent-steps
        START_LABEL=stage3-lrmax3e-4
        FROM=$OUT/best/$CORE-s$SEED-$START_LABEL.pt
        if [[ $STAGE == random ]]; then
            LABEL=random-lrmax$LR_MAX
            TRAIN=(--total-steps 8192000 --task lifelong-random)
        else
            LABEL=dense80-lrmax$LR_MAX
            TRAIN=(--total-steps 8192000 --agents 80 --num-envs 26)
        fi
    else
        echo "STAGE must be 2, 3, random or dense, not $STAGE" >&2; exit 2
    fi
    NAME=$CORE-s$SEED-$LABEL
    RUN=runs/follower-budget/$NAME  # the label in the folder: another cap never resumes this one's run
    POLICY=$OUT/best/$NAME.pt
    ALGORITHM=${CORE^^}-follower-$LABEL
    if [[ ! -f $POLICY ]]; then
        [[ -f $FROM ]] || { echo "$NAME: no policy to start from ($FROM)" >&2; exit 2; }
        ARGS=(--preset follower-lifelong --core "$CORE" --eval-every 125 "${TRAIN[@]}" --lr-max "$LR_MAX"
              --seed "$SEED" --threads 1 --stop-when-solved 0 --init-from "$FROM" --out "$RUN")
        if compgen -G "$RUN/checkpoints/ckpt_*.pt" > /dev/null; then
            $SRMT train --resume --out "$RUN" --threads 1
        else  # nothing to resume: a folder left before the first checkpoint starts over
            $SRMT train "${ARGS[@]}" --force
        fi
        cp "$RUN/best.pt" "$POLICY.tmp"  # not `a && b`: set -e lets a failure inside a list pass
        mv "$POLICY.tmp" "$POLICY"
    fi
    eval_once "$OUT/$NAME.json.gz" --checkpoint "$POLICY" --suite validation-mazes --algorithm "$ALGORITHM"
    if [[ $STAGE == random || $STAGE == dense ]]; then
        eval_zero_shot "$OUT/$NAME" "$POLICY" "$ALGORITHM"
        eval_zero_shot "$OUT/$CORE-s$SEED-$START_LABEL" "$FROM" "${CORE^^}-follower-$START_LABEL"
    fi
done
