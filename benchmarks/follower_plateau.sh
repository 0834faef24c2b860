#!/usr/bin/env bash
# The training side of the plateau table (docs/RESULTS.md, "Follower in our harness"): FollowerLite-ours
# (preset follower-lite, seed 1) with one thing changed at a time, 20,447,232 agent-steps each, then the
# policy of its best training-map evaluation on the 768 validation-mazes episodes. Re-run to continue:
# a run with checkpoints resumes, a run with records is skipped. Run from the repository root.
set -euo pipefail
OUT=docs/results/follower
SRMT=${SRMT:-.venv/bin/srmt}
declare -A FLAGS=(
  [ppo-small]="--lr 3e-4 --lr-max 1e-3 --minibatches 4 --no-normalize-advantages --entropy-coef 0.002 --num-envs 16"
  [obs-srmt]="--observation srmt --hidden 968"
  [obs-plain]="--observation follower-plain"
  [radius5]="--observation follower-r5 --hidden 968"
  [episode128]="--episode-steps 128"
)
ORDER=(${@:-ppo-small obs-srmt obs-plain radius5 episode128})
for name in "${ORDER[@]}"; do
  run=runs/plateau/$name
  [[ -f $OUT/plateau-train-$name.json.gz ]] && { echo "$name: recorded"; continue; }
  if compgen -G "$run/checkpoints/ckpt_*.pt" > /dev/null; then
    $SRMT train --resume --out "$run" --threads 1
  else
    # shellcheck disable=SC2086
    $SRMT train --preset follower-lite --seed 1 --threads 1 ${FLAGS[$name]} --out "$run" --force
  fi
  $SRMT eval --checkpoint "$run/best.pt" --suite lifelong-mazes --algorithm "FollowerLite-ours-$name" --threads 1 \
    --out "$OUT/plateau-train-$name.json.gz"
done
