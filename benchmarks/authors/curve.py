"""The learning curve of one run of the authors' trainer, from its ``sf_log.txt``: one row per training
iteration (each time the learner's frame count moves on), with the training CSR, ISR and episode length
that sample-factory last logged before it (its running means over the latest finished episodes):

    python benchmarks/authors/curve.py RUN_DIR OUT.csv

Rows already in OUT.csv are kept, so a run resumed on another machine (whose log starts at the parked
checkpoint) extends the same curve; ``park.sh`` calls this. Standard library only.
"""

from __future__ import annotations

import csv
import os
import re
import sys
from pathlib import Path

FIELDS = ("agent_steps", "time", "CSR", "ISR", "ep_length")
_FRAMES = re.compile(r"^\[([^\]]+)\]\[\d+\] Fps is .*Total num frames: (\d+)\.")
_METRIC = re.compile(r"^\[[^\]]+\]\[\d+\] 0-(CSR|ISR|ep_length): ([-0-9.eE]+|nan)$")


def read_log(path: Path) -> dict[int, dict]:
    """Rows by agent-steps: the metrics logged last before the frame count reached that value."""
    rows: dict[int, dict] = {}
    latest: dict[str, str] = {}
    frames = None
    # sample-factory colours its log lines; the escape codes are not part of the values
    strip = re.compile(r"\x1b\[[0-9;]*m")
    with open(path, errors="replace") as f:
        for raw in f:
            line = strip.sub("", raw).rstrip()
            m = _METRIC.match(line)
            if m:
                latest[m.group(1)] = m.group(2)
                continue
            m = _FRAMES.match(line)
            if m and int(m.group(2)) != frames:
                frames = int(m.group(2))
                if frames > 0 and latest:
                    rows[frames] = {"agent_steps": frames, "time": m.group(1), **latest}
    return rows


def main() -> None:
    if len(sys.argv) != 3:
        raise SystemExit("usage: curve.py RUN_DIR OUT.csv")
    log, out = Path(sys.argv[1]) / "sf_log.txt", Path(sys.argv[2])
    if not log.is_file():
        raise SystemExit(f"curve.py: {log} does not exist (not a run folder of the authors' trainer?)")
    rows = {}
    if out.is_file():
        with open(out, newline="") as f:
            rows = {int(r["agent_steps"]): r for r in csv.DictReader(f)}
    rows.update({k: v for k, v in read_log(log).items() if k not in rows})  # the first record of a step wins
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows[k] for k in sorted(rows))
    os.replace(tmp, out)
    print(f"{out}: {len(rows)} training iterations, up to {max(rows, default=0):,} agent-steps")


if __name__ == "__main__":
    main()
