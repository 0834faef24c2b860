# Sourced by the evaluation scripts of benchmarks/: `eval_once OUT_FILE ARGS...` runs `srmt eval ARGS...
# --threads 1 --out OUT_FILE` unless OUT_FILE exists or another copy of the script is writing it, so the
# same script continues after a stop, and several copies (one per core) share one list of evaluations.
SRMT=${SRMT:-.venv/bin/srmt}
_eval_once_locks=()
# At exit, the locks of evaluations cut short; those already removed are no failure (the script's status
# would otherwise be rmdir's, 1, after every completed run).
trap 'for l in "${_eval_once_locks[@]}"; do rmdir "$l" 2>/dev/null || true; done' EXIT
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
# `eval_zero_shot PREFIX POLICY ALGORITHM`: a lifelong policy on the two sets it never trained on, the 768
# validation-random episodes (PREFIX-random.json.gz) and wfi_warehouse at 192 agents, instances 0-31
# (PREFIX-warehouse192.json.gz).
eval_zero_shot() {
  eval_once "$1-random.json.gz" --checkpoint "$2" --suite validation-random --algorithm "$3"
  eval_once "$1-warehouse192.json.gz" --checkpoint "$2" --suite wfi_warehouse --agents 192 --maps 0-31 --algorithm "$3"
}
