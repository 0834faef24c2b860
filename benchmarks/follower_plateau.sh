#!/usr/bin/env bash
# The training side of the plateau table (docs/RESULTS.md, "Follower in our harness"): FollowerLite-ours
# (preset follower-lite, seed 1) with one thing changed at a time, 20,447,232 agent-steps each, then the
# policy of its best training-map evaluation on the 768 validation-mazes episodes. Re-run to continue:
# a run with checkpoints resumes, a run with records is skipped. Run from the repository root.
# `follower_plateau.sh park NAME...` copies unfinished runs into docs/results/follower/inflight (commit
# that, ~0.2 MB a run, 5 MB for the wide network) so that a re-run on another machine continues them. A finished
# run that another starts from keeps its policy (weights only) in docs/results/follower/best/ (commit that).
# Two runs change the network instead ("A wider network"): gru-wide is the follower-lifelong preset's GRU
# (the best decentralised network) twice as wide (32 filters, core 128) with the KL rule's cap at 1e-3, and
# gru-lrmax1e-3 the same network at its own width with that cap, its control; gru-follower-ppo the same
# network with Follower's own PPO settings (a constant lr 2.2e-4, gamma 0.9756, entropy 0.023);
# gru-wide-lrmax1e-2 the wide network at FollowerLite's cap, and gru-wide-stage2 its second stage (16.4M
# agent-steps at the cap 1e-3 from its kept policy); gru-priority the narrow GRU trained with priority
# collisions, as Follower trained (tested with soft, as every run). They are not in the default list: name them.
set -euo pipefail
OUT=docs/results/follower
SRMT=${SRMT:-.venv/bin/srmt}
PYTHON=${PYTHON:-.venv/bin/python}
PARKED=$OUT/inflight
KEPT=$OUT/best
# `weights_only SRC DST`: the acting part of checkpoint SRC (no optimiser state: a third of its size), atomically
weights_only() {
  "$PYTHON" -c 'import sys, pathlib; from srmt.checkpoint import load_checkpoint, save_policy
save_policy(load_checkpoint(sys.argv[1]), pathlib.Path(sys.argv[2]))' "$1" "$2"
}
if [[ ${1:-} == park ]]; then
  for name in "${@:2}"; do  # the sweep's park: newest checkpoint, best.pt weights only, config and log
    "$PYTHON" -c 'import sys, pathlib; from srmt.sweep import park
new = park(pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]))
print(f"parked {sys.argv[1]} in {sys.argv[2]}" if new else f"park: nothing new in {sys.argv[1]} (no checkpoint, or its newest is parked)")' \
      "runs/plateau/$name" "$PARKED/$name"
  done
  exit 0
fi
declare -A FLAGS=(
  [ppo-small]="--lr 3e-4 --lr-max 1e-3 --minibatches 4 --no-normalize-advantages --entropy-coef 0.002 --num-envs 16"
  [obs-srmt]="--observation srmt --hidden 968"
  [obs-plain]="--observation follower-plain"
  [radius5]="--observation follower-r5 --hidden 968"
  [episode128]="--episode-steps 128"
  # half the agents per map (the test's middle N), twice the environments: still 16,384 agent-steps a step
  [agents32]="--agents 32 --num-envs 64"
  [gru-wide]="--core gru --encoder-filters 32 --hidden 128 --gru-hidden 128 --lr-max 1e-3 --eval-every 125"
  [gru-lrmax1e-3]="--core gru --lr-max 1e-3 --eval-every 125"
  # Follower's own PPO settings (learn-to-follow model/follower/config.json) on the same network
  [gru-follower-ppo]="--core gru --lr-schedule constant --lr 2.2e-4 --gamma 0.9756 --entropy-coef 0.023 --eval-every 125"
  # the wide network at FollowerLite's cap (1e-2), then its second stage at 1e-3 from that run's kept policy
  [gru-wide-lrmax1e-2]="--core gru --encoder-filters 32 --hidden 128 --gru-hidden 128 --eval-every 125"
  # Follower's training collisions (learn-to-follow model/follower/config.json), the test's soft ones kept
  [gru-priority]="--core gru --collisions priority --eval-every 125"
  [gru-wide-stage2]="--core gru --encoder-filters 32 --hidden 128 --gru-hidden 128 --eval-every 125 --lr-max 1e-3
    --total-steps 16384000 --stop-when-solved 0 --init-from docs/results/follower/best/gru-wide-lrmax1e-2.pt"
)
# a run that starts from another's kept policy ($KEPT/NAME.pt): that run first
declare -A NEEDS=([gru-wide-stage2]=gru-wide-lrmax1e-2)
declare -A PRESET=([gru-wide]=follower-lifelong [gru-lrmax1e-3]=follower-lifelong [gru-follower-ppo]=follower-lifelong
  [gru-wide-lrmax1e-2]=follower-lifelong [gru-wide-stage2]=follower-lifelong [gru-priority]=follower-lifelong)  # others: follower-lite
declare -A ALGORITHM=([gru-wide]=GRU-follower-wide-lrmax1e-3 [gru-lrmax1e-3]=GRU-follower-scratch-lrmax1e-3
  [gru-follower-ppo]=GRU-follower-scratch-followerppo [gru-wide-lrmax1e-2]=GRU-follower-wide
  [gru-wide-stage2]=GRU-follower-wide-stage2 [gru-priority]=GRU-follower-priority)
ORDER=(${@:-ppo-small obs-srmt obs-plain radius5 episode128 agents32})
for name in "${ORDER[@]}"; do
  run=runs/plateau/$name
  [[ -v FLAGS[$name] ]] || { echo "follower_plateau.sh: unknown run $name; valid: ${!FLAGS[*]}" >&2; exit 2; }
  [[ -f $OUT/plateau-train-$name.json.gz ]] && { echo "$name: recorded"; continue; }
  if [[ -d $PARKED/$name ]] && ! compgen -G "$run/checkpoints/ckpt_*.pt" > /dev/null; then
    mkdir -p "$(dirname "$run")" && cp -r "$PARKED/$name" "$run"  # a run parked on another machine
  fi
  if compgen -G "$run/checkpoints/ckpt_*.pt" > /dev/null; then
    $SRMT train --resume --out "$run" --threads 1
  elif [[ -v NEEDS[$name] && ! -f $KEPT/${NEEDS[$name]}.pt ]]; then
    echo "follower_plateau.sh: $name starts from $KEPT/${NEEDS[$name]}.pt, which is missing: run ${NEEDS[$name]} first" >&2
    exit 2
  else
    # shellcheck disable=SC2086
    $SRMT train --preset "${PRESET[$name]:-follower-lite}" --seed 1 --threads 1 ${FLAGS[$name]} --out "$run" --force
  fi
  $SRMT eval --checkpoint "$run/best.pt" --suite lifelong-mazes --algorithm "${ALGORITHM[$name]:-FollowerLite-ours-$name}" --threads 1 \
    --out "$OUT/plateau-train-$name.json.gz"
  rm -f "$OUT/plateau-train-$name.csv"  # the records are the data
  if [[ " ${NEEDS[*]} " == *" $name "* ]]; then weights_only "$run/best.pt" "$KEPT/$name.pt"; fi  # another's start
  rm -rf "${PARKED:?}/$name"
done
