#!/usr/bin/env bash
# Zero-shot evaluation on the unseen geometries (suite bottleneck-shapes, docs/shapes.png) of every kept
# Bottleneck policy: the ours regime (seed 1 shipped in checkpoints/, seeds 2 and 3 retrained by the sweep
# below, whose best.pt the reproduction grid did not keep), QPLEX and MAMBA, the crowd-trained policies and
# the paper regime's. Records go to docs/results/shapes/<group>.json.gz; re-run to redo a group. Run from
# the repository root; the retraining (about 100 CPU-minutes, 2 at a time) resumes when run again:
#   srmt sweep --regimes ours --cores srmt,rmt,attention,gru,empty --rewards sparse,directional --seeds 2,3 \
#     --out docs/results/shapes-train
set -euo pipefail
OUT=docs/results/shapes
SRMT=${SRMT:-.venv/bin/srmt}
TRAINED=docs/results/shapes-train/best
mkdir -p "$OUT"
run() {  # group, checkpoints...: records, and a report with SRMT's paired tests where SRMT is in the group
  local group=$1; shift
  [[ $# -gt 0 ]] || { echo "$group: no checkpoints"; return; }
  $SRMT eval --checkpoint "$@" --suite bottleneck-shapes --out "$OUT/$group.json.gz" 2>&1 | tr '\r' '\n' |
    grep "episodes in"
  local compare=(--compare SRMT,all --metric CSR,ISR,SoC)
  [[ " $* " == *srmt* ]] || compare=()
  $SRMT report "$OUT/$group.json.gz" "${compare[@]}" --out "$OUT/$group.md" > /dev/null
}
for reward in sparse directional; do
  run "ours-$reward" checkpoints/{srmt,rmt,attention,gru,empty}-$reward.pt $(ls $TRAINED/ours-$reward-*-s[23].pt 2>/dev/null)
  run "crowd-$reward" docs/results/crowd-train/best/crowd-$reward-*-s[123].pt
done

run baselines docs/results/fig2/best/ours-*-{qplex,mamba}-s[123].pt
run paper docs/results/fig2/best/paper-*-s[123].pt
# The scripted floor and reference (they see the whole map): shortest-path following and PIBT
$SRMT eval --scripted path_following pibt --suite bottleneck-shapes --out "$OUT/scripted.json.gz" 2>&1 | tr '\r' '\n' |
  grep "episodes in"
$SRMT report "$OUT/scripted.json.gz" --out "$OUT/scripted.md" > /dev/null
