#!/usr/bin/env bash
# Stops the authors' trainer that train.sh / train_all.sh run from DIR. Their sample-factory workers ignore
# SIGINT and outlive the main process (found still spinning 15 minutes after it was stopped, 2026-12-23), so
# every process of DIR's virtual environment is sent SIGTERM, then SIGKILL after 10 s, and the scripts with
# them. Park the run afterwards (park.sh); its newest checkpoint is the one train.sh resumes.
#   bash benchmarks/authors/stop.sh [DIR]
set -uo pipefail
DIR=${1:-$HOME/srmt-authors}
pkill -f "benchmarks/authors/train(_all)?\.sh .*$DIR" || true  # first, so nothing starts the next run
pkill -TERM -f "$DIR/venv/bin/python" || true
for _ in $(seq 20); do
    pgrep -f "$DIR/venv/bin/python" > /dev/null || { echo "stopped the authors' trainer in $DIR"; exit 0; }
    sleep 0.5
done
pkill -KILL -f "$DIR/venv/bin/python" || true
sleep 0.5
if pgrep -f "$DIR/venv/bin/python" > /dev/null; then echo "stop.sh: processes of $DIR/venv still run" >&2; exit 1; fi
echo "stopped the authors' trainer in $DIR (killed: it ignored SIGTERM)"
