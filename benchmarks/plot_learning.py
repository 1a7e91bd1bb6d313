"""One figure of the evaluation curves of several recipe runs (their summary.json files).

    python benchmarks/plot_learning.py runs/learning/ggnn-s0 runs/learning/mlp-s0 \
        --out curves.png --title "PPO on Centipede-6"
    python benchmarks/plot_learning.py results/data/ppo_centipede6/*.json --out curves.png

Runs are labelled by model, critic and folder; the table printed below the
figure is the text version of it.
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import argparse
import json
from pathlib import Path

from gnnpolicy.training import plot_reward_curves


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="run folders holding summary.json, or summary files")
    parser.add_argument("--out", required=True)
    parser.add_argument("--title", default="")
    args = parser.parse_args()
    curves, rows = {}, []
    for run in args.runs:
        path = Path(run) / "summary.json" if Path(run).is_dir() else Path(run)
        summary = json.loads(path.read_text())
        name = Path(run).name if Path(run).is_dir() else path.name.removesuffix(".json").removesuffix(".summary")
        critic = summary.get("critic", summary["model"])  # runs before the critic option had the actor's kind
        label = f"{summary['model']}, {critic} critic ({name})"
        curves[label] = [tuple(point) for point in summary["curve"]]
        rows.append((label, summary))
    plot_reward_curves(curves, args.out, title=args.title)
    print("| run | frames | final eval return (mean +- std over episodes) | best eval mean | train fps |")
    print("|---|---|---|---|---|")
    for label, s in rows:
        best = max(point[1] for point in s["curve"])
        print(f"| {label} | {s['frames']} | {s['eval_return_mean']:.1f} +- {s['eval_return_std']:.1f} "
              f"| {best:.1f} | {s['fps']:.0f} |")


if __name__ == "__main__":
    main()
