#!/usr/bin/env bash
# The seven runs of the protocol (docs/RESULTS.md, "The authors' code") one after another, each trained
# to 2e7 agent-steps (train.sh, resumable) and then finished (finish.sh: curve, conversion, tests). A run
# with test records is skipped, so the same command continues the protocol on any machine; park the
# running one (park.sh) before a machine goes. Run from the repository root:
#   bash benchmarks/authors/train_all.sh [DIR]
set -euo pipefail
DIR=${1:-$HOME/srmt-authors}
HERE=$(cd "$(dirname "$0")" && pwd)
for run in "srmt 1" "rmt 1" "empty 1" "srmt 2" "rmt 2" "srmt 3" "rmt 3"; do
    set -- $run
    NAME=authors-sparse-$1-s$2
    [ -f "$HERE/../../docs/results/authors/$NAME-test.json.gz" ] && { echo "$NAME: done"; continue; }
    bash "$HERE/train.sh" "$1" "$2" "$DIR"
    bash "$HERE/finish.sh" "$NAME" "$DIR"
done
