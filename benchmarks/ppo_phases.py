"""Where a PPO iteration of the recipe spends its time: collection, GAE, the update and the non-finite guard
(the collected batch, the iteration's scalars and every parameter).

    python benchmarks/ppo_phases.py                                  # the recipe's defaults
    python benchmarks/ppo_phases.py critic=ggnn env.num_envs=16      # any recipe override
    python benchmarks/ppo_phases.py --compile                        # torch.compile the propagation
    python benchmarks/ppo_phases.py --compile-policy                 # the collector's policy compiled (TorchRL's compile_policy)

Builds the recipe's own parts (recipes/ppo_centipede.py `build`: env, actor, critic, GAE,
ClipPPOLoss, Adam, buffer) from its config with the given overrides, so the numbers follow its
defaults, then times a few iterations: collecting a batch, GAE, and one epoch of minibatch
updates split into loss forward, backward and optimiser step (eager), then one more epoch through
the recipe's own gradient step (compiled by default when a network is a GGNN). Medians over
the iterations after the first; the recipe's first gradient step (which holds the compile)
apart. The compile's time depends on torch's compile cache (``TORCHINDUCTOR_CACHE_DIR``, by
default under the system's temporary directory): point it at an empty directory to time a
first run on a fresh machine.
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import argparse
import statistics
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector

from gnnpolicy.nn import DenseGatedGraphConv
from gnnpolicy.training.guard import check_finite, check_finite_batch
from gnnpolicy.training.ppo import minibatch_entries
from gnnpolicy.training import import_recipe

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_centipede.py"


def load_recipe():
    return import_recipe(RECIPE)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("overrides", nargs="*", help="recipe overrides, key=value")
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--compile", action="store_true", help="torch.compile the GGNN propagation layers")
    parser.add_argument("--compile-policy", action="store_true",
                        help="the collector compiles its policy (TorchRL's Collector(compile_policy=True))")
    args = parser.parse_args()
    recipe = load_recipe()
    cfg = recipe.config(args.overrides)
    run = recipe.build(cfg, torch.device("cpu"))
    actor, critic, advantage, loss_module, optimizer, buffer = (
        run.actor, run.critic, run.advantage, run.loss_module, run.optimizer, run.buffer)
    if args.compile:
        for module in [*actor.modules(), *critic.modules()]:
            if isinstance(module, DenseGatedGraphConv):
                module.compile()
    frames_per_batch = cfg.collector.frames_per_batch
    collector = Collector(run.env, actor, frames_per_batch=frames_per_batch,
                          total_frames=frames_per_batch * (args.iterations + 1),
                          auto_register_policy_transforms=False, compile_policy=args.compile_policy or None)
    times = {key: [] for key in ("collect", "gae", "loss forward", "backward", "optimiser step", "recipe step", "guard")}
    first_step = None
    start = time.perf_counter()
    for data in collector:
        times["collect"].append(time.perf_counter() - start)
        tick = time.perf_counter()
        with torch.no_grad():
            advantage(data)
        times["gae"].append(time.perf_counter() - tick)
        buffer.extend(minibatch_entries(data.reshape(-1), loss_module))  # what the recipe stores for its minibatches
        split = {"loss forward": 0.0, "backward": 0.0, "optimiser step": 0.0}
        for batch in buffer:
            t0 = time.perf_counter()
            out = loss_module(batch)
            loss = out["loss_objective"] + out["loss_critic"]
            t1 = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            t2 = time.perf_counter()
            torch.nn.utils.clip_grad_norm_(loss_module.parameters(), cfg.optim.max_grad_norm)
            optimizer.step()
            t3 = time.perf_counter()
            split["loss forward"] += t1 - t0
            split["backward"] += t2 - t1
            split["optimiser step"] += t3 - t2
        for key, value in split.items():
            times[key].append(value)
        tick = time.perf_counter()
        for batch in buffer:
            run.update(batch)  # the recipe's own step: compiled by default for a GGNN
            if first_step is None:  # the process's first call holds the compile
                first_step = time.perf_counter() - tick
        times["recipe step"].append(time.perf_counter() - tick)
        tick = time.perf_counter()  # the run's non-finite guard, once per iteration: the batch, the scalars, every parameter
        check_finite_batch(data, frames=0)
        check_finite({"train/loss_objective": 0.0, "train/loss_critic": 0.0}, frames=0,
                     parameters={"actor": actor, "critic": critic})
        times["guard"].append(time.perf_counter() - tick)
        start = time.perf_counter()
    collector.shutdown()
    run.eval_env.close()
    minibatches = frames_per_batch // cfg.optim.minibatch_size
    medians = {key: statistics.median(values[1:]) for key, values in times.items()}
    epoch = sum(medians[key] for key in ("loss forward", "backward", "optimiser step"))
    print(f"# {run.robot}, actor {cfg.model}, critic {cfg.critic}, {cfg.env.num_envs} envs, "
          f"{frames_per_batch} frames per batch, minibatch {cfg.optim.minibatch_size}"
          f"{', compiled propagation' if args.compile else ''}{', compiled collector policy' if args.compile_policy else ''}; medians of {args.iterations} iterations")
    print(f"# {process_settings()}")
    print(f"| phase | seconds per {frames_per_batch} frames |")
    print("|---|---|")
    for key in ("collect", "gae"):
        print(f"| {key} | {medians[key]:.2f} |")
    print(f"| one epoch ({minibatches} minibatches): loss forward / backward / optimiser step "
          f"| {epoch:.2f} ({medians['loss forward']:.2f} / {medians['backward']:.2f} / {medians['optimiser step']:.2f}) |")
    print(f"| per minibatch | {epoch / minibatches * 1e3:.1f} ms |")
    print(f"| one epoch, the recipe's gradient step ({'compiled' if run.update.compiled else 'eager'}) | "
          f"{medians['recipe step']:.2f} ({medians['recipe step'] / minibatches * 1e3:.1f} ms per minibatch) |")
    print(f"| the recipe's first gradient step (with the compile, if compiled) | {first_step:.1f} |")
    iteration = medians["collect"] + medians["gae"] + medians["recipe step"] * cfg.optim.epochs
    print(f"| the non-finite guard (once per iteration) | {medians['guard'] * 1e3:.2f} ms "
          f"({medians['guard'] / iteration:.2%} of an iteration of {cfg.optim.epochs} epochs) |")


if __name__ == "__main__":
    main()
