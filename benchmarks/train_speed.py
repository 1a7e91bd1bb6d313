"""Training frames per second of the PPO recipe (GGNN and MLP) beside Stable-Baselines3's PPO with
its MLP policy, on the same Gymnasium Centipede-6, in one run (``pip install -e ".[bench]"``).

    python benchmarks/train_speed.py                  # 51200 frames (25 iterations) each
    python benchmarks/train_speed.py --frames 20480 --row "model=ggnn optim.epochs=10"
    python benchmarks/train_speed.py --only SB3 --only "model=mlp"
    python benchmarks/train_speed.py --only "(defaults" --recipe /tmp/ppo_before.py   # another version of the recipe

SB3 runs its defaults (n_steps 2048, batch 64, 10 epochs, one env, MlpPolicy 64-64: NerveNet's
PPO settings but for the target KL), and once more with the recipe's 4 epochs and target KL. The
recipe runs its defaults with evaluation switched off; its fps counts collection and updates,
as SB3's does. The target-KL stop shortens iterations as training goes on, so a short run
understates the recipe's average speed over a whole run (see summary.json's fps of a run).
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

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_centipede.py"


def sb3_fps(frames: int, **ppo_kwargs) -> float:
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make("gnnpolicy/Centipede-6-v0"), seed=0, device="cpu", verbose=0, **ppo_kwargs)
    start = time.perf_counter()
    model.learn(total_timesteps=frames)
    return frames / (time.perf_counter() - start)


EPOCHS: dict[str, float] = {}  # a recipe row's mean epochs per iteration (the target-KL stop ends some early)


def recipe_fps(frames: int, *overrides: str, path: Path = RECIPE) -> float:
    recipe = import_recipe(path)
    with tempfile.TemporaryDirectory() as run_dir:
        summary = recipe.main([f"collector.total_frames={frames}", "eval.interval=100000000",
                               "eval.max_steps=1", f"logger.dir={run_dir}", *overrides])
        epochs = next(Path(run_dir).rglob("epochs.csv"), None)
        if epochs is not None:
            values = [float(line.split(",")[1]) for line in epochs.read_text().splitlines() if line]
            EPOCHS[f"{path.name} {' '.join(overrides)}"] = sum(values) / len(values)
    return summary["fps"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=51200)
    parser.add_argument("--row", action="append", default=[], metavar="OVERRIDES",
                        help='an extra recipe row, e.g. --row "model=ggnn optim.epochs=10"')
    parser.add_argument("--only", action="append", default=[], metavar="TEXT",
                        help="run only the trainers whose name contains TEXT (repeatable: any of them)")
    parser.add_argument("--recipe", action="append", default=[], type=Path, metavar="PATH",
                        help="another version of recipes/ppo_centipede.py: its defaults rows run too, in this run")
    args = parser.parse_args()
    trainers = [
        ("SB3 PPO, MlpPolicy (its defaults: 10 epochs)", lambda: sb3_fps(args.frames)),
        ("SB3 PPO, MlpPolicy, n_epochs=4 target_kl=0.01 (the recipe's schedule)",
         lambda: sb3_fps(args.frames, n_epochs=4, target_kl=0.01)),
        ("gnnpolicy recipe, model=ggnn (defaults: MLP critic, 32 envs)", lambda: recipe_fps(args.frames, "model=ggnn")),
        ("gnnpolicy recipe, model=mlp (defaults)", lambda: recipe_fps(args.frames, "model=mlp")),
        ("gnnpolicy recipe, model=ggnn critic=ggnn (a 2-step GGNN critic)",
         lambda: recipe_fps(args.frames, "model=ggnn", "critic=ggnn")),
        ("gnnpolicy recipe, model=ggnn env.num_envs=16", lambda: recipe_fps(args.frames, "model=ggnn", "env.num_envs=16")),
    ]
    trainers += [(f"gnnpolicy recipe, {row}", lambda row=row: recipe_fps(args.frames, *row.split())) for row in args.row]
    for path in args.recipe:
        trainers += [(f"{path}, model={model} (defaults)", lambda path=path, model=model: recipe_fps(
            args.frames, f"model={model}", path=path)) for model in ("ggnn", "mlp")]
    rows = [(name, run()) for name, run in trainers if not args.only or any(text in name for text in args.only)]
    print(f"\n# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}; "
          f"Centipede-6, {args.frames} frames each")
    print(f"# {process_settings()}")
    print("| trainer | frames/s |")
    print("|---|---|")
    for name, fps in rows:
        print(f"| {name} | {fps:.0f} |")
    for name, epochs in EPOCHS.items():
        print(f"mean epochs per iteration, {name}: {epochs:.2f}")


if __name__ == "__main__":
    main()
