"""`srmt quickstart` end to end with a tiny budget, in a subprocess."""

from __future__ import annotations

import subprocess
import sys


def test_quickstart_writes_every_promised_file(tmp_path):
    cmd = [sys.executable, "-m", "srmt", "quickstart", "--out", "qs", "--steps", "16384", "--lengths", "3,5",
           "--eval-every", "2"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "qs"
    for name in ("results.json", "results.csv", "results.md", "fig3_generalisation.png", "fig3_generalisation.svg",
                 "episode_srmt.svg", "episode_rmt.svg", "runs/srmt/best.pt", "runs/rmt/config.json"):  # fmt: skip
        assert (out / name).exists(), name
    assert list((out / "runs" / "srmt" / "checkpoints").glob("ckpt_*.pt"))
    assert "SRMT CSR" in proc.stdout and "RMT CSR" in proc.stdout and "Wilcoxon" in proc.stdout
