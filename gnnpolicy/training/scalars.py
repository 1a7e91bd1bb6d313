"""Keep a resumed run's CSV logs consistent with its checkpoint."""

from __future__ import annotations

import csv
import os
from pathlib import Path

__all__ = ["drop_scalars_after"]


def drop_scalars_after(log_dir: str | os.PathLike, step: int) -> int:
    """Remove the rows logged after ``step`` from every TorchRL CSV scalar file under
    ``log_dir`` (``<log_dir>/scalars/**/*.csv``, rows ``step,value``).

    A run killed between two checkpoints logged rows that its resumed run logs again; call this
    with the checkpoint's frame count before resuming so that each step appears once. Each file
    is rewritten atomically. Returns the number of rows removed.
    """
    removed = 0
    for path in sorted((Path(log_dir) / "scalars").rglob("*.csv")):
        with open(path, newline="") as f:
            rows = [row for row in csv.reader(f) if row]
        kept = [row for row in rows if float(row[0]) <= step]
        if len(kept) == len(rows):
            continue
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            f.writelines(",".join(row) + "\n" for row in kept)
        os.replace(tmp, path)
        removed += len(rows) - len(kept)
    return removed
