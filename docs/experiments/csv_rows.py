"""The experiment scripts' CSV tables: one row per dict, floats to a fixed number of significant digits."""

from __future__ import annotations

import csv
import os


def write(path: str, rows: list, digits: int = 4) -> None:
    """Write rows (dicts with the same keys) to path as CSV, creating its folder; floats with `digits`
    significant digits."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.{digits}g}" if isinstance(v, float) else v) for k, v in row.items()})
