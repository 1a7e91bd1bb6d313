"""Training frames per second of the PPO recipe (GGNN and MLP) beside Stable-Baselines3's PPO with
its MLP policy, on the same Gymnasium Centipede-6, in one run (``pip install -e ".[bench]"``).

    python benchmarks/train_speed.py                  # 20480 frames each
    python benchmarks/train_speed.py --frames 40960

SB3 runs its defaults (n_steps 2048, batch 64, 10 epochs, one env, MlpPolicy 64-64), which are
NerveNet's PPO settings too. The recipe runs its defaults with evaluation switched off; its
fps counts collection and updates, as SB3's does.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402

import gnnpolicy  # noqa: E402, F401

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_centipede.py"


def sb3_fps(frames: int) -> float:
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make("gnnpolicy/Centipede-6-v0"), seed=0, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=frames)
    return frames / (time.perf_counter() - start)


def recipe_fps(frames: int, *overrides: str) -> float:
    spec = importlib.util.spec_from_file_location("ppo_centipede", RECIPE)
    recipe = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = recipe
    spec.loader.exec_module(recipe)
    with tempfile.TemporaryDirectory() as run_dir:
        summary = recipe.main([f"collector.total_frames={frames}", "eval.interval=100000000",
                               "eval.max_steps=1", f"logger.dir={run_dir}", *overrides])
    return summary["fps"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=20480)
    args = parser.parse_args()
    rows = [
        ("SB3 PPO, MlpPolicy (its defaults)", sb3_fps(args.frames)),
        ("gnnpolicy recipe, model=ggnn (defaults)", recipe_fps(args.frames, "model=ggnn")),
        ("gnnpolicy recipe, model=mlp (defaults)", recipe_fps(args.frames, "model=mlp")),
        ("gnnpolicy recipe, model=ggnn, optim.epochs=10 (NerveNet's, target KL on)",
         recipe_fps(args.frames, "model=ggnn", "optim.epochs=10")),
        ("gnnpolicy recipe, model=ggnn, optim.epochs=10 optim.target_kl=0 (all 10 epochs)",
         recipe_fps(args.frames, "model=ggnn", "optim.epochs=10", "optim.target_kl=0")),
        ("gnnpolicy recipe, model=ggnn, ggnn.critic_steps=4",
         recipe_fps(args.frames, "model=ggnn", "ggnn.critic_steps=4")),
    ]
    print(f"\n# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}; "
          f"Centipede-6, {args.frames} frames each")
    print("| trainer | frames/s |")
    print("|---|---|")
    for name, fps in rows:
        print(f"| {name} | {fps:.0f} |")


if __name__ == "__main__":
    main()
