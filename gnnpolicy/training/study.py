"""What a study command (many runs of a recipe, then figures and a table) computes from the runs:
the mean curve over seeds and a run's return over its last frames (the runs themselves:
``gnnpolicy.training.launch``)."""

from __future__ import annotations

import numpy as np

__all__ = ["mean_curve", "last_frames_mean"]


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
