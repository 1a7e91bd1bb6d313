"""The TD3 ablation on Centipede-6 to 150k frames: each variant's mean evaluation over its seeds,
with the spread between seeds (+-std) -> docs/learning_td3_ablation.png.

    python docs/learning/td3/plot_ablation.py docs/learning_td3_ablation.png

Reads every seed there is of each variant: the tanh runs are the first 150k frames of the
200k-frame GGNN runs (td3-ggnn-s*), the ablation runs are td3-ggnn-relu-s* and
td3-ggnn-linear-s* (seed 0's resumed copy, -ext, where there is one). The points are the
evaluations every seed has (the frames of the 10k-frame evaluations; seed 0's resumed runs add
one at 61k that the others lack), from 20k frames: the one at 10k is of the untrained actor, at
the end of the random frames (-20 down to -4338 in these runs), and would set the scale.
"""
import sys

import numpy as np

from gnnpolicy.training import plot_reward_curves
from plot import HERE, latest, rows  # the TD3 figure's own readers (this folder)

FIRST_FRAME, LAST_FRAME = 20_000, 150_528
VARIANTS = {
    "tanh x bound, tanh (as the report)": "td3-ggnn-s{seed}",
    "relu hidden": "td3-ggnn-relu-s{seed}",
    "linear output clipped by the env": "td3-ggnn-linear-s{seed}",
}


def seeds(pattern: str) -> list[dict[int, float]]:
    runs = []
    for seed in range(10):
        run = latest(pattern.format(seed=seed))
        if (HERE / run).exists():
            evaluations = rows(HERE / run / "scalars/eval/return_mean.csv")
            runs.append({f: v for f, v in evaluations.items() if FIRST_FRAME <= f <= LAST_FRAME})
    return runs


curves = {}
for label, pattern in VARIANTS.items():
    runs = seeds(pattern)
    if not runs:
        continue
    common = sorted(set.intersection(*(set(r) for r in runs)))
    values = np.array([[r[f] for f in common] for r in runs])
    curves[f"{label}, {len(runs)} seeds"] = list(zip(common, values.mean(0), values.std(0)))
    print(label, f"{len(runs)} seeds", [(f, [round(r[f]) for r in runs]) for f in common[-3:]])
plot_reward_curves(curves, sys.argv[1] if len(sys.argv) > 1 else HERE.parents[1] / "learning_td3_ablation.png",
                   title="TD3 GGNN ablation on Centipede-6: mean and spread over seeds")
