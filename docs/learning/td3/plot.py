"""TD3 curves (GGNN seeds, MLP, the two GGNN ablations) beside PPO's at the same frames -> docs/learning_td3.png.

    python docs/learning/td3/plot.py docs/learning_td3.png
"""
import csv
import sys
from pathlib import Path

import numpy as np

from gnnpolicy.training import plot_reward_curves

HERE = Path(__file__).resolve().parent


def rows(path):
    return {int(float(a)): float(b) for a, b in csv.reader(open(path))}


def curve(run):
    mean, std = rows(HERE / run / "scalars/eval/return_mean.csv"), rows(HERE / run / "scalars/eval/return_std.csv")
    return [(f, mean[f], std.get(f, 0.0)) for f in sorted(mean)]


def ppo_curve(seed):
    mean = rows(HERE.parent / "reliable" / f"rs01-ggnn-s{seed}.eval_return_mean.csv")
    return [(f, m, 0.0) for f, m in sorted(mean.items())]

def latest(run):  # the ablations were resumed past their first 60k frames into a copy (-ext)
    return run + "-ext" if (HERE / f"{run}-ext").exists() else run


def main() -> None:
    curves = {f"TD3 GGNN (tanh x bound, tanh), seed {s}": curve(f"td3-ggnn-s{s}") for s in range(3)
              if (HERE / f"td3-ggnn-s{s}").exists()}
    curves |= {
        "TD3 MLP 256-256, seed 0": curve("td3-mlp-b100-s0"),
        "TD3 GGNN, relu hidden, seed 0": curve(latest("td3-ggnn-relu-s0")),
        "TD3 GGNN, linear output clipped, seed 0": curve(latest("td3-ggnn-linear-s0")),
    }
    ppo = [ppo_curve(s) for s in range(5)]
    frames = [f for f, _, _ in ppo[0] if f <= 210_000]
    curves["PPO GGNN (5 seeds, mean)"] = [(f, float(np.mean([dict((a, b) for a, b, _ in c)[f] for c in ppo])),
                                           float(np.std([dict((a, b) for a, b, _ in c)[f] for c in ppo]))) for f in frames]
    plot_reward_curves(curves, sys.argv[1] if len(sys.argv) > 1 else HERE.parents[1] / "learning_td3.png",
                       title="TD3 on Centipede-6: batch 100, 0.25 updates per frame")
    for k, v in curves.items():
        print(k, [(f, round(m, 1)) for f, m, _ in v][-6:])


if __name__ == "__main__":
    main()
