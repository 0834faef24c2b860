"""Progress bars of the command line (tqdm, on stderr, for every command that runs for more than a few
seconds). Library calls get none unless they pass one in."""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress_bar(total: int, desc: str, unit: str = "episode", disable: bool = False) -> tqdm:
    # delay: quick commands (and errors found in the first second) print no bar at all
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, mininterval=0.5, delay=1.0,
                leave=False, disable=disable)  # fmt: skip


def duration(seconds: float) -> str:
    """A time span as a person reads it: ``40 s``, ``9 min``, ``2 h 05 min``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"{minutes} min" if minutes < 90 else f"{minutes // 60} h {minutes % 60:02d} min"
