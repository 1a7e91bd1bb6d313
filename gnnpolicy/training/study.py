"""What a study command (many runs of one recipe, then figures and a table) needs: a run kept
when finished and resumed when stopped, and the mean curve over seeds."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

__all__ = ["keep_or_resume", "mean_curve", "last_frames_mean"]


def keep_or_resume(main: Callable[[list[str]], dict], run_dir: Path, args: Sequence[str], *,
                   resume_file: str = "checkpoint.pt") -> dict:
    """One run of a recipe's ``main``: its summary when it finished (``summary.json``), resumed
    when stopped part way (``resume_file`` exists), started again when stopped before its first
    checkpoint (less than one checkpoint interval lost). A run stopped by a signal ends the study
    with a message saying how to go on."""
    run_dir = Path(run_dir)
    if (run_dir / "summary.json").exists():
        return json.loads((run_dir / "summary.json").read_text())
    resumable = (run_dir / resume_file).exists()
    if not resumable and run_dir.exists():
        shutil.rmtree(run_dir)
    summary = main([f"resume={run_dir}"] if resumable else [*args, f"logger.dir={run_dir}"])
    if summary.get("stopped"):
        raise SystemExit(f"stopped in {run_dir}; run the same command again to go on")
    return summary


def mean_curve(curves: list[list]) -> list[tuple[float, float, float]]:
    """Seeds' ``(frames, mean, std)`` curves as one: the mean over seeds at the frames all share,
    with the spread between seeds (the one seed's own std with one seed)."""
    if len(curves) == 1:
        return [tuple(point[:3]) for point in curves[0]]
    shared = sorted(set.intersection(*({p[0] for p in c} for c in curves)))
    means = np.array([[dict((p[0], p[1]) for p in c)[f] for f in shared] for c in curves])
    return list(zip(shared, means.mean(0), means.std(0)))


def last_frames_mean(curve: list, frames: int) -> tuple[float, float]:
    """A run's return over its last ``frames`` frames, from its evaluations (``(frames, mean,
    std)`` points, the last one included, those after ``last - frames``): the mean of their means
    and the pooled standard deviation of their episodes, ``sqrt(mean(std_i^2) + var(mean_i))``
    (each evaluation weighted alike)."""
    last = curve[-1][0]
    points = np.array([p[1:3] for p in curve if p[0] > last - frames] or [curve[-1][1:3]], dtype=float)
    means, stds = points[:, 0], points[:, 1]
    return float(means.mean()), float(np.sqrt((stds**2).mean() + means.var()))
