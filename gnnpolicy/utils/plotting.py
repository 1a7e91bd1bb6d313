"""Reward-curve figures (matplotlib, no display needed)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_reward_curves"]


def plot_reward_curves(
    curves: Mapping[str, Sequence[tuple[float, float, float]]],
    path: str | os.PathLike,
    *,
    title: str = "",
    xlabel: str = "environment frames",
    ylabel: str = "evaluation return",
) -> None:
    """Plot one line per label from ``(frames, mean, std)`` points, with a +-std band."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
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
    plt.close(fig)
