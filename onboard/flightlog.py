"""Append-only flight logs: CSV rows with a header, flushed on every row and fsynced at least
every second (off the real-time path, onboard/filesync.py).

Used by the onboard process (what it estimated, aimed for and commanded) and by the SITL
vehicle (the truth). Text so that a person can read it, and a crash loses at most one
second.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from onboard.filesync import SyncedWriter


class CsvLog(SyncedWriter):
    def __init__(self, path: str | Path, columns: list[str], sync_period_s: float = 1.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = columns
        self._open_synced(open(self.path, "w", newline=""), sync_period_s)
        self._writer = csv.writer(self._fh)
        self._writer.writerow(columns)

    def write(self, values) -> None:
        # The csv module writes a float (numpy's float64 too) as its repr: the shortest text
        # that reads back as the same float (wall-clock stamps need all 16 digits to be joined
        # across processes).
        self._writer.writerow(values)
        self._written()


def read_csv_log(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a CsvLog as float arrays (non-numeric columns as strings)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty log")
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    out = {}
    for i, name in enumerate(header):
        col = [r[i] for r in body]
        try:
            out[name] = np.array(col, dtype=float)
        except ValueError:
            out[name] = np.array(col)
    return out
