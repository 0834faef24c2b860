#!/usr/bin/env bash
# The seven runs of the protocol (docs/RESULTS.md, "The authors' code") one after another, each trained
# to 2e7 agent-steps (train.sh, resumable) and then finished (finish.sh: curve, conversion, tests). A run
# with test records is skipped, so the same command continues the protocol on any machine; park the
# running one (park.sh) before a machine goes. Run from the repository root:
#   bash benchmarks/authors/train_all.sh [DIR]
# One run per core: start it once per core (taskset -c 0 ..., taskset -c 1 ...); each run is locked
# (DIR/train_dir/NAME.lock, flock) by the instance that trains it, and the other takes the next one.
set -euo pipefail
DIR=${1:-$HOME/srmt-authors}
HERE=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$DIR/train_dir"
for run in "srmt 1" "rmt 1" "empty 1" "srmt 2" "rmt 2" "srmt 3" "rmt 3"; do
    set -- $run
    NAME=authors-sparse-$1-s$2
    DONE=$HERE/../../docs/results/authors/$NAME-test.json.gz
    [ -f "$DONE" ] && { echo "$NAME: done"; continue; }
    rc=0
    (
        flock -n 9 || exit 75
        # Checked again under the lock: the other instance may have finished it since the check above.
        [ -f "$DONE" ] && exit 75
        bash "$HERE/train.sh" "$1" "$2" "$DIR"
        bash "$HERE/finish.sh" "$NAME" "$DIR"
    ) 9>"$DIR/train_dir/$NAME.lock" || rc=$?
    case $rc in
        0) ;;
        75) echo "$NAME: trained by another instance" ;;
        *) exit "$rc" ;;
    esac
done
