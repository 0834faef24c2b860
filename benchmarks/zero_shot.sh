#!/usr/bin/env bash
# Zero-shot tests of a sweep's policies on the maps they never trained on: every OUT/best/NAME.pt whose NAME
# matches one of the patterns, on the 768 validation-random episodes and on wfi_warehouse at 192 agents,
# instances 0-31, records into OUT/zero-shot/ under the algorithm name of its validation-mazes records
# (OUT/records/NAME.json.gz, e.g. SRMT-follower), so the three tables filter alike. A policy with records
# is skipped, so the same command continues; one copy per core shares the list. Run from the repository
# root after (or beside) the sweep:
#   bash benchmarks/zero_shot.sh [OUT [PATTERN...]]
#   OUT: docs/results/imitation-follower; PATTERN: imitation-follower-ppo-* imitation-follower-kickstart-*
#   e.g. bash benchmarks/zero_shot.sh docs/results/follower-train 'follower-follower-*-s1'
set -euo pipefail
OUT=${1:-docs/results/imitation-follower}
shift || true
patterns=("$@")
[[ ${#patterns[@]} -gt 0 ]] || patterns=("imitation-follower-ppo-*" "imitation-follower-kickstart-*")
source "$(dirname "$0")/eval_once.sh"
mkdir -p "$OUT/zero-shot"
shopt -s nullglob
policies=()
for pattern in "${patterns[@]}"; do policies+=("$OUT"/best/$pattern.pt); done
[[ ${#policies[@]} -gt 0 ]] || { echo "no policy in $OUT/best matches ${patterns[*]}" >&2; exit 0; }
for policy in "${policies[@]}"; do
  name=$(basename "$policy" .pt)
  mazes=$OUT/records/$name.json.gz
  [[ -f $mazes ]] || { echo "skip $name: no validation-mazes records ($mazes) to take its name from" >&2; continue; }
  algorithm=$(python3 -c "import gzip, json, sys; print(json.load(gzip.open(sys.argv[1]))[0]['algorithm'])" "$mazes")
  eval_zero_shot "$OUT/zero-shot/$name" "$policy" "$algorithm"
done
