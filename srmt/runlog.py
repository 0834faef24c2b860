"""A run folder's logs: ``log.jsonl`` (the source of truth), ``log.csv`` and TensorBoard events in ``tb/``.

A resumed run continues from its checkpoint, not from its last log line: ``truncate`` drops every
record after the checkpoint's update from all three logs (TensorBoard's events are rewritten from
the kept JSONL records), so every update appears once and steps never go backwards.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

CHART_KEYS = (
    "update", "agent_steps", "charts/sps", "charts/lr", "charts/CSR", "charts/ISR", "charts/avg_throughput",
    "charts/reward",
    "charts/ep_length", "charts/episodes", "charts/eval_CSR", "charts/eval_ISR", "charts/eval_throughput",
)  # fmt: skip
"""The columns of ``log.csv`` every algorithm shares; its loss columns follow (``RunLog(loss_keys=...)``)."""
LOG_FILES = ("log.jsonl", "log.csv", "tb")


def read_log(folder: str | Path) -> list[dict]:
    """The records of ``log.jsonl`` (a torn last line, from a kill during a write, is skipped)."""
    path = Path(folder) / "log.jsonl"
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


class RunLog:
    def __init__(self, folder: str | Path, tensorboard: bool = True, loss_keys: tuple[str, ...] = ()):
        self.folder = Path(folder)
        # log.csv: a spreadsheet-friendly subset with fixed columns, the algorithm's own losses last
        self.csv_keys = CHART_KEYS + tuple(f"losses/{k}" for k in loss_keys)
        self.tensorboard = tensorboard
        self._writer = None

    def truncate(self, update: int) -> None:
        """Keep only the records up to and including ``update`` in all three logs."""
        kept = [r for r in read_log(self.folder) if r.get("update", 0) <= update]
        self.close()
        for name in LOG_FILES:
            path = self.folder / name
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
        for record in kept:
            self.write(record)

    def write(self, record: dict) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.folder / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        path = self.folder / "log.csv"
        new = not path.exists()
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.csv_keys, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(record)
        writer = self._tensorboard()
        if writer is not None:
            for key, value in record.items():
                if key not in ("update", "agent_steps") and isinstance(value, (int, float)):
                    writer.add_scalar(key, value, record["agent_steps"])
            writer.flush()

    def _tensorboard(self):
        if self._writer is None and self.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard missing: the JSONL and CSV logs still hold everything
                self.tensorboard = False
                return None
            self._writer = SummaryWriter(str(self.folder / "tb"))
        return self._writer

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
