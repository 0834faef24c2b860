# Sourced by the evaluation scripts of benchmarks/: `eval_once OUT_FILE ARGS...` runs `srmt eval ARGS...
# --threads 1 --out OUT_FILE` unless OUT_FILE exists or another copy of the script is writing it, so the
# same script continues after a stop, and several copies (one per core) share one list of evaluations.
SRMT=${SRMT:-.venv/bin/srmt}
_eval_once_locks=()
trap 'for l in "${_eval_once_locks[@]}"; do rmdir "$l" 2>/dev/null; done' EXIT
eval_once() {
  local out=$1
  shift
  [[ -f $out ]] && return 0
  mkdir "$out.lock" 2>/dev/null || { echo "skip $out: another copy is writing it (remove the .lock folder if none is)" >&2; return 0; }
  _eval_once_locks+=("$out.lock")
  [[ -f $out ]] || $SRMT eval "$@" --threads 1 --out "$out"
  rm -f "${out%.json.gz}.csv"  # the records are the data
  rmdir "$out.lock"
}
