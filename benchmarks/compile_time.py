"""How long the PPO recipe's first compiled gradient step takes, and where Dynamo spends it.

    python benchmarks/compile_time.py                                    # torch's default compile cache
    TORCHINDUCTOR_CACHE_DIR=$(mktemp -d) python benchmarks/compile_time.py   # an empty cache: a fresh machine
    python benchmarks/compile_time.py critic=ggnn                        # any recipe override

Builds the recipe's parts (recipes/ppo_centipede.py `build`), collects one batch, computes its
advantages, stores the entries the recipe's minibatches hold, and times the recipe's first
`GradientStep` call on a minibatch (the compile, its
run, and the backward whose graph compiles on first use), then the median of the next steps.
Prints torch's compile metrics (`torch._dynamo.utils.compile_times`): the compile attempts (a
second attempt is Dynamo's restart after a graph break), bytecode tracing, Inductor's code
generation and C++ compiles. Run each measurement in a fresh process: the compile is once per
process, and torch's cache (``TORCHINDUCTOR_CACHE_DIR``, by default under the system's
temporary directory) makes the next process's compile shorter.
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import argparse
import os
import statistics
import time
from pathlib import Path

import torch
from torch._dynamo.utils import compile_times
from torchrl.collectors import Collector
from update_rate import cpu_model

from gnnpolicy.training import import_recipe

from gnnpolicy.training.ppo import minibatch_entries  # what the recipe's minibatch buffer stores

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_centipede.py"
SHOWN = ("_compile.compile_inner", "compile_attempt_0", "compile_attempt_1", "compile_attempt_2", "bytecode_tracing",
         "OutputGraph.call_user_compiler", "GraphLowering.codegen", "compile_file", "async_compile.wait",
         "compile_fx.<locals>.bw_compiler")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("overrides", nargs="*", help="recipe overrides, key=value")
    parser.add_argument("--steps", type=int, default=50, help="steps after the first, for the median")
    args = parser.parse_args()
    recipe = import_recipe(RECIPE)
    cfg = recipe.config(["optim.compile=true", *args.overrides])
    run = recipe.build(cfg, torch.device("cpu"))
    collector = Collector(run.env, run.actor, frames_per_batch=cfg.collector.frames_per_batch,
                          total_frames=cfg.collector.frames_per_batch, auto_register_policy_transforms=False)
    data = next(iter(collector))
    collector.shutdown()
    run.eval_env.close()
    with torch.no_grad():
        run.advantage(data)
    run.buffer.extend(minibatch_entries(data.reshape(-1), run.loss_module))
    batch = run.buffer.sample()
    tick = time.perf_counter()
    run.update(batch)
    first = time.perf_counter() - tick
    metrics = {}
    for line in compile_times(repr="str", aggregate=True).splitlines():
        name, _, value = line.rpartition(", ")
        try:
            metrics[name] = float(value)
        except ValueError:
            continue
    steps = []
    for _ in range(args.steps):
        batch = run.buffer.sample()
        tick = time.perf_counter()
        run.update(batch)
        steps.append(time.perf_counter() - tick)
    print(f"# {cpu_model()}, {torch.get_num_threads()} torch threads, torch "
          f"{torch.__version__}; TORCHINDUCTOR_CACHE_DIR={os.environ.get('TORCHINDUCTOR_CACHE_DIR', '(default)')}; "
          f"actor {cfg.model}, critic {cfg.critic}, minibatch {cfg.optim.minibatch_size}")
    print(f"# {process_settings()}")
    print("| what | seconds |")
    print("|---|---|")
    print(f"| first gradient step (compile and run) | {first:.1f} |")
    for name in SHOWN:
        if name in metrics:
            print(f"| {name} | {metrics[name]:.1f} |")
    print(f"| later steps, median of {args.steps} | {statistics.median(steps) * 1e3:.1f} ms |")


if __name__ == "__main__":
    main()
