#!/usr/bin/env bash
# The zero-shot tests of the imitation-then-PPO protocol (docs/RESULTS.md, "The recipe, revised before the
# twelve runs"): every fine-tuned policy the sweep evaluated (OUT/best/imitation-follower-ppo-*.pt, and the
# kickstarted ones of regime imitation-follower-kickstart, OUT/best/imitation-follower-kickstart-*.pt) on the
# 768 validation-random episodes and on wfi_warehouse at 192 agents, instances 0-31, records into
# OUT/zero-shot/. A policy with records is skipped, so the same command continues; one copy per core shares the list. Run from the repository
# root after (or beside) the sweep:
#   bash benchmarks/imitation_follower_zero_shot.sh [OUT]      OUT: docs/results/imitation-follower
set -euo pipefail
OUT=${1:-docs/results/imitation-follower}
source "$(dirname "$0")/eval_once.sh"
mkdir -p "$OUT/zero-shot"
shopt -s nullglob
policies=("$OUT"/best/imitation-follower-ppo-*.pt "$OUT"/best/imitation-follower-kickstart-*.pt)
[[ ${#policies[@]} -gt 0 ]] || { echo "no fine-tuned policies in $OUT/best yet" >&2; exit 0; }
for policy in "${policies[@]}"; do
  name=$(basename "$policy" .pt)
  # The sweep's own algorithm name, e.g. imitation-follower-kickstart-follower-rmt-s2 -> RMT-imitation-follower-kickstart.
  regime=$(echo "$name" | sed -E 's/^(imitation-follower-[a-z]+)-follower-[a-z]+-s[0-9]+$/\1/')
  core=$(echo "$name" | sed -E 's/^imitation-follower-[a-z]+-follower-([a-z]+)-s[0-9]+$/\1/' | tr '[:lower:]' '[:upper:]')
  algorithm=$core-$regime
  random=$OUT/zero-shot/$name-random.json.gz
  warehouse=$OUT/zero-shot/$name-warehouse192.json.gz
  eval_once "$random" --checkpoint "$policy" --suite validation-random --algorithm "$algorithm"
  eval_once "$warehouse" --checkpoint "$policy" --suite wfi_warehouse --agents 192 --maps 0-31 \
    --algorithm "$algorithm"
done
