#!/usr/bin/env bash
# CS-PIBT on the imitation-then-PPO protocol's policies (docs/RESULTS.md, "A collision shield"): every
# imitation policy the sweep evaluated (OUT/best/imitation-follower-follower-*.pt), its greedy ranking of its
# moves carried out by PIBT (srmt eval --greedy --shield pibt), on validation-mazes at 64 agents (the 128
# maps); records into OUT/shield/. Seed 1's SRMT and RMT also on every N of validation-mazes and zero-shot at
# the targets' N: validation-random at 64 agents and wfi_warehouse at 192, instances 0-31. The scripted
# control, PIBT-follower, on the same episodes (PIBT's own records: docs/results/lifelong/). A file that exists is skipped, so the same command continues; one copy per core shares the list. Run from the repository root:
#   bash benchmarks/imitation_follower_shield.sh [OUT]      OUT: docs/results/imitation-follower
set -euo pipefail
OUT=${1:-docs/results/imitation-follower}
source "$(dirname "$0")/eval_once.sh"
S=$OUT/shield
mkdir -p "$S"
eval_once "$S/pibt-follower-mazes.json.gz" --scripted pibt-follower --suite validation-mazes
eval_once "$S/pibt-follower-random64.json.gz" --scripted pibt-follower --suite validation-random --agents 64
eval_once "$S/pibt-follower-warehouse192.json.gz" --scripted pibt-follower --suite wfi_warehouse --agents 192 --maps 0-31
shopt -s nullglob
for policy in "$OUT"/best/imitation-follower-follower-*.pt; do
  name=$(basename "$policy" .pt)
  eval_once "$S/$name-mazes64.json.gz" --checkpoint "$policy" --greedy --shield pibt --suite validation-mazes --agents 64
done
for core in srmt rmt; do
  policy=$OUT/best/imitation-follower-follower-$core-s1.pt
  [[ -f $policy ]] || continue
  eval_once "$S/$(basename "$policy" .pt)-mazes.json.gz" --checkpoint "$policy" --greedy --shield pibt --suite validation-mazes
  eval_once "$S/$(basename "$policy" .pt)-random64.json.gz" --checkpoint "$policy" --greedy --shield pibt \
    --suite validation-random --agents 64
  eval_once "$S/$(basename "$policy" .pt)-warehouse192.json.gz" --checkpoint "$policy" --greedy --shield pibt \
    --suite wfi_warehouse --agents 192 --maps 0-31
done
