"""What a study command (many runs of a recipe, then figures and a table) computes from the runs:
the mean curve over seeds, a run's return over its last frames, and the zero-shot transfer table
beside NerveNet's published numbers (the runs themselves: ``gnnpolicy.training.launch``)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

__all__ = ["mean_curve", "last_frames_mean", "NERVENET_ZERO_SHOT", "zero_shot_rows", "zero_shot_table", "plot_zero_shot"]

#: NerveNet's published zero-shot returns of its GGNN policy trained on Centipede-6 (Wang et al.,
#: 2018, "NerveNet: Learning Structured Policy with Graph Neural Networks", the size and
#: disability transfer table): the targets of a policy meant for other bodies.
NERVENET_ZERO_SHOT = {"Centipede-8": 1674.9, "Centipede-10": 940.5, "Centipede-12": 367.7, "CpCentipede-8": 523.6,
                      "CpCentipede-10": 504.0}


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


def zero_shot_rows(own: Mapping[int, Mapping], moved: Mapping[str, Mapping[int, Mapping]]) -> list[dict]:
    """The zero-shot table's rows from each seed's evaluation on its own robot (``own[seed]``: a
    transfer summary's ``zero_shot`` entry, ``return_mean`` and ``terminated_episodes``) and on each
    target (``moved[target][seed]``): per target the seeds' returns and falls, each seed's share
    of its own return, their mean, and how many seeds reach NerveNet's published return. The
    first row is the own robot's."""
    seeds = sorted(own)
    rows = [{"robot": "own", "seeds": seeds, "returns": [own[s]["return_mean"] for s in seeds],
             "falls": [own[s].get("terminated_episodes") for s in seeds], "median": float(np.median([own[s]["return_mean"] for s in seeds]))}]
    for target, runs in moved.items():
        done = [s for s in seeds if s in runs]
        returns = [runs[s]["return_mean"] for s in done]
        shares = [runs[s]["return_mean"] / own[s]["return_mean"] for s in done]
        published = NERVENET_ZERO_SHOT.get(target)
        rows.append({"robot": target, "seeds": done, "returns": returns, "falls": [runs[s].get("terminated_episodes") for s in done],
                     "shares": shares, "mean_share": float(np.mean(shares)) if shares else None, "nervenet": published,
                     "seeds_at_nervenet": None if published is None else sum(r >= published for r in returns)})
    return rows


def zero_shot_table(rows: Sequence[Mapping]) -> str:
    """The rows of :func:`zero_shot_rows` as a markdown table: each seed's return (falls of the
    episodes), the mean share of the own return, the seeds at or above NerveNet's number."""
    def returns(row):
        return " / ".join(f"{r:.0f}" + (f" ({f})" if f is not None else "") for r, f in zip(row["returns"], row["falls"]))

    lines = ["| robot | seeds | return per seed (falls in the episodes) | mean share of the own return | seeds at or above NerveNet | NerveNet (published) |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        if row["robot"] == "own":
            lines.append(f"| the source's own (median {row['median']:.0f}) | {', '.join(map(str, row['seeds']))} | {returns(row)} |  |  |  |")
            continue
        share = "-" if row["mean_share"] is None else f"{row['mean_share']:.2f}"
        at = "" if row["nervenet"] is None else f"{row['seeds_at_nervenet']} of {len(row['seeds'])}"
        lines.append(f"| {row['robot']} | {', '.join(map(str, row['seeds']))} | {returns(row)} | {share} | {at} | "
                     f"{'' if row['nervenet'] is None else row['nervenet']} |")
    return "\n".join(lines) + "\n"


def plot_zero_shot(rows: Sequence[Mapping], path: str | os.PathLike, *, title: str = "") -> None:
    """Each target's zero-shot return per seed (points) and their mean (bar), NerveNet's published
    return marked, beside the source's own robot; a bare Figure, as :func:`plot_reward_curves`."""
    fig = Figure(figsize=(7, 4.2))
    ax = fig.subplots()
    for x, row in enumerate(rows):
        ax.bar(x, np.mean(row["returns"]) if row["returns"] else 0, color="tab:blue" if x else "tab:gray", alpha=0.35)
        ax.plot([x] * len(row["returns"]), row["returns"], "o", color="black", markersize=3)
        if row.get("nervenet") is not None:
            ax.plot([x - 0.4, x + 0.4], [row["nervenet"]] * 2, color="tab:red", linewidth=2,
                    label="NerveNet (published)" if x == 1 else None)
    ax.set_xticks(range(len(rows)), ["own" if r["robot"] == "own" else r["robot"] for r in rows])
    ax.set_ylabel("zero-shot return (deterministic episodes)")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    if any(r.get("nervenet") is not None for r in rows):
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
