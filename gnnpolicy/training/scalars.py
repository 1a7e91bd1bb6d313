"""What a run writes as text: CSV logs kept consistent with its checkpoint on resume, and strict JSON."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

__all__ = ["drop_scalars_after", "strict_json"]


def strict_json(value, **kwargs) -> str:
    """``value`` as strict JSON (what ``jq`` and JavaScript read): a non-finite float (NaN, inf)
    becomes ``null`` instead of Python's bare ``NaN``; ``kwargs`` go to :func:`json.dumps`.

    Example:
        >>> strict_json({"mean": float("nan"), "curve": [[0, 1.5, float("inf")]]})
        '{"mean": null, "curve": [[0, 1.5, null]]}'
    """
    def finite(item):
        if isinstance(item, float) and not math.isfinite(item):
            return None
        if isinstance(item, dict):
            return {key: finite(v) for key, v in item.items()}
        if isinstance(item, (list, tuple)):
            return [finite(v) for v in item]
        return item

    return json.dumps(finite(value), allow_nan=False, **kwargs)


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
