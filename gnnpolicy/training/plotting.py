"""Reward-curve figures, drawn without pyplot: matplotlib's backend stays the user's."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

__all__ = ["plot_reward_curves"]


def plot_reward_curves(
    curves: Mapping[str, Sequence[tuple[float, float, float]]],
    path: str | os.PathLike,
    *,
    title: str = "",
    xlabel: str = "environment frames",
    ylabel: str = "evaluation return",
) -> None:
    """Plot one line per label from ``(frames, mean, std)`` points, with a +-std band, into ``path``.

    The figure is a bare :class:`matplotlib.figure.Figure` (its own Agg canvas when saved), so no
    display is needed and pyplot's global state is never touched.
    """
    fig = Figure(figsize=(7, 4.2))
    ax = fig.subplots()
    for label, points in curves.items():
        if not points:
            continue
        frames, mean, std = (np.asarray(v, dtype=float) for v in zip(*points))
        ax.plot(frames, mean, label=label, marker="o", markersize=3)
        ax.fill_between(frames, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
