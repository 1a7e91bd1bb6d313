"""Training frames per second of every reaching model, one after the other in one run: the PPO
recipe (`recipes/ppo_reach.py`, its defaults: 20 envs, 5120 frames per batch, 4 epochs, the
encoder's own epoch) for a few batches each, with the time split into collection (the env
stepping, rendering and encoding the images, the policy acting), PPO's epochs and the encoder's
training.

    python benchmarks/reach_train_speed.py                        # both tasks, the five models, 3 batches each
    python benchmarks/reach_train_speed.py --tasks planar --batches 2 --threads 1
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering
import torch

from gnnpolicy.training import reach_encoder as reach_parts
from gnnpolicy.training import gradient_step
from gnnpolicy.training import import_recipe

ROOT = Path(__file__).resolve().parents[1]


class Timed:
    """Wraps a callable and adds up its seconds."""

    def __init__(self, fn):
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def measure(recipe, task: str, model: str, batches: int, threads: int) -> dict:
    stepper_step, train = gradient_step.GradientStep.__call__, reach_parts.EncoderTraining.train
    ppo_timer, encoder_timer = Timed(None), Timed(None)

    def timed_step(self, sub_batch):
        ppo_timer.fn = lambda: stepper_step(self, sub_batch)
        return ppo_timer()

    def timed_train(self):
        encoder_timer.fn = lambda: train(self)
        return encoder_timer()

    gradient_step.GradientStep.__call__, reach_parts.EncoderTraining.train = timed_step, timed_train
    try:
        with tempfile.TemporaryDirectory() as run_dir:
            start = time.perf_counter()
            summary = recipe.main([f"model={model}", f"env.task={task}", f"collector.total_frames={5120 * batches}",
                                   "eval.interval=100000000", "eval.final_episodes=2", f"env.threads={threads}",
                                   f"logger.dir={run_dir}/run"])
            total = time.perf_counter() - start
    finally:
        gradient_step.GradientStep.__call__, reach_parts.EncoderTraining.train = stepper_step, train
    return {"fps": summary["fps"], "total_s": total, "ppo_s": ppo_timer.seconds, "encoder_s": encoder_timer.seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["planar", "arm"])
    parser.add_argument("--models", nargs="+", default=["cnn-gn", "cnn-mlp", "cnn-mlp-img", "gn", "mlp"])
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch and env threads; 0: one per core")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor()) if os.path.exists("/proc/cpuinfo") else platform.processor()
    print(f"# {cpu}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} torch threads, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"# {process_settings()}")
    recipe = import_recipe(ROOT / "recipes" / "ppo_reach.py")
    print("| task | model | frames/s | PPO epochs (s) | encoder training (s) | the rest: collection, GAE, logs (s) |")
    print("|---|---|---|---|---|---|")
    for task in args.tasks:
        for model in args.models:
            out = measure(recipe, task, model, args.batches, args.threads)
            rest = out["total_s"] - out["ppo_s"] - out["encoder_s"]
            print(f"| {task} | {model} | {out['fps']:.0f} | {out['ppo_s']:.1f} | {out['encoder_s']:.1f} | {rest:.1f} |",
                  flush=True)


if __name__ == "__main__":
    main()
