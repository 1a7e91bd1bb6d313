"""Training speed of the TD3 recipe (GGNN and MLP) beside Stable-Baselines3's TD3 with its MLP
policy, on the same Gymnasium Centipede-6, in one run (``pip install -e ".[bench]"``).

    python benchmarks/td3_speed.py                     # 2048 frames each, 1024 of them random
    python benchmarks/td3_speed.py --frames 4096 --only SB3 --only "model=mlp"

Each trainer starts with 1024 random frames, then updates once per frame at batch 256 (SB3's
defaults otherwise: MlpPolicy 400-300, one env, ``learning_starts`` set to those 1024 frames;
the recipe's defaults otherwise, 8 envs, but 256 frames per batch so that a short run has
several rounds of updates, and evaluation off). Frames per
second count collection and updates over the whole run, random frames included; updates per
second count the time in the updates alone (SB3's ``train``, the recipe's ``TD3Stepper.step``),
with the first updates (the recipe's compiles, when compiled: the critic's at the first update,
the actor's at the first actor step) and without them.
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import torch

from gnnpolicy.training import import_recipe

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "td3_centipede.py"
RANDOM_FRAMES = 1024


def sb3(frames: int) -> tuple[float, float, float, int]:
    from stable_baselines3 import TD3

    model = TD3("MlpPolicy", gym.make("gnnpolicy/Centipede-6-v0"), seed=0, device="cpu", verbose=0,
                learning_starts=RANDOM_FRAMES)
    train, seconds = model.train, [0.0]

    def timed_train(*args, **kwargs):
        start = time.perf_counter()
        train(*args, **kwargs)
        seconds[0] += time.perf_counter() - start

    model.train = timed_train
    start = time.perf_counter()
    model.learn(total_timesteps=frames)
    fps = frames / (time.perf_counter() - start)
    updates = model._n_updates
    return fps, updates / seconds[0], float("nan"), updates


def recipe(frames: int, *overrides: str) -> tuple[float, float, float, int]:
    module = import_recipe(RECIPE)
    with tempfile.TemporaryDirectory() as run_dir:
        summary = module.main([f"collector.total_frames={frames}", f"collector.init_random_frames={RANDOM_FRAMES}",
                               "collector.frames_per_batch=256",
                               "eval.interval=100000000", "eval.max_steps=1", "eval.final_episodes=1",
                               f"logger.dir={run_dir}", *overrides])
    later = summary["updates_this_process"] - summary["first_updates"]
    later_seconds = summary["update_seconds"] - summary["first_updates_seconds"]
    return summary["fps"], summary["updates_per_second"], later / later_seconds, summary["updates"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=2048)
    parser.add_argument("--only", action="append", default=[], metavar="TEXT",
                        help="run only the trainers whose name contains TEXT (repeatable: any of them)")
    args = parser.parse_args()
    trainers = [
        (f"SB3 TD3, MlpPolicy (its defaults, learning_starts={RANDOM_FRAMES})", lambda: sb3(args.frames)),
        ("gnnpolicy recipe, model=ggnn (defaults: 4-step actor, 2-step critics, compiled)",
         lambda: recipe(args.frames, "model=ggnn")),
        ("gnnpolicy recipe, model=ggnn optim.compile=false", lambda: recipe(args.frames, "model=ggnn", "optim.compile=false")),
        ("gnnpolicy recipe, model=ggnn optim.precision=bf16 (mixed precision)",
         lambda: recipe(args.frames, "model=ggnn", "optim.precision=bf16")),
        ("gnnpolicy recipe, model=ggnn critic=mlp (a GGNN actor, twin 256-256 MLP Q networks)",
         lambda: recipe(args.frames, "model=ggnn", "critic=mlp")),
        ("gnnpolicy recipe, model=ggnn critic=mlp optim.precision=bf16",
         lambda: recipe(args.frames, "model=ggnn", "critic=mlp", "optim.precision=bf16")),
        ("gnnpolicy recipe, model=mlp (defaults: 256-256)", lambda: recipe(args.frames, "model=mlp")),
    ]
    rows = [(name, *run()) for name, run in trainers if not args.only or any(text in name for text in args.only)]
    print(f"\n# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; Centipede-6, {args.frames} frames each ({RANDOM_FRAMES} random), "
          "1 update per frame, batch 256")
    print(f"# {process_settings()}")
    print("| trainer | frames/s (whole run) | updates/s (in the updates alone) | the same, after the first critic and actor steps | updates |")
    print("|---|---|---|---|---|")
    for name, fps, ups, later, updates in rows:
        print(f"| {name} | {fps:.1f} | {ups:.1f} | {'' if later != later else f'{later:.1f}'} | {updates} |")


if __name__ == "__main__":
    main()
