#!/usr/bin/env bash
# One run of the authors' trainer with the sparse reward, as their README gives it, for 2e7 agent-steps
# on the CPU (their Bottleneck experiment: 16 training maps, 2 agents, APPO in sample-factory):
#   bash benchmarks/authors/train.sh CORE SEED [DIR]     CORE: srmt | rmt | empty
# Resumable: the same command continues from the run's newest checkpoint (sample-factory saves one every
# minute), or from a parked copy (bash benchmarks/authors/park.sh NAME [DIR]). Results: DIR/train_dir/authors-sparse-CORE-sSEED (config.json, sf_log.txt, checkpoint_p0/,
# .summary/ TensorBoard events).
set -euo pipefail
CORE=$1; SEED=$2; DIR=${3:-$HOME/srmt-authors}
HERE=$(cd "$(dirname "$0")" && pwd)
case $CORE in
    srmt) MODEL=(--attn_core=true --use_rnn=false --core_memory=true --use_global_memory=true) ;;
    rmt) MODEL=(--attn_core=true --use_rnn=false --core_memory=true --use_global_memory=false) ;;
    empty) MODEL=(--attn_core=false --use_rnn=false) ;;
    *) echo "train.sh: CORE must be srmt, rmt or empty, not $CORE" >&2; exit 2 ;;
esac
NAME=authors-sparse-$CORE-s$SEED
# A run parked in the repository (docs/results/authors/inflight/NAME: its config.json and newest checkpoint,
# committed at a session's end) continues here when DIR has none of its own.
PARKED="$HERE/../../docs/results/authors/inflight/$NAME"
if [ -d "$PARKED" ] && ! ls "$DIR/train_dir/$NAME/checkpoint_p0/"checkpoint_*.pth >/dev/null 2>&1; then
    mkdir -p "$DIR/train_dir" && cp -r "$PARKED" "$DIR/train_dir/$NAME"
    gunzip "$DIR/train_dir/$NAME/checkpoint_p0/"*.pth.gz
fi
RESTART=overwrite
if ls "$DIR/train_dir/$NAME/checkpoint_p0/"checkpoint_*.pth >/dev/null 2>&1; then RESTART=resume; fi
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 WANDB_MODE=disabled
cd "$DIR/srmt"
# the sparse reward of their README: --const_reward=true --intrinsic_target_reward=0
exec "$DIR/venv/bin/python" "$HERE/run_cpu.py" --experiment="$NAME" "${MODEL[@]}" --const_reward=true \
    --intrinsic_target_reward=0 --seed="$SEED" --use_wandb=false --train_for_env_steps=20000000 \
    --restart_behavior="$RESTART" --train_dir="$DIR/train_dir"
