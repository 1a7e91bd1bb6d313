"""Where a PPO iteration of the recipe spends its time: collection, GAE and the update.

    python benchmarks/ppo_phases.py                                  # GGNN actor, MLP critic, 32 envs
    python benchmarks/ppo_phases.py --critic ggnn --num-envs 16      # the earlier defaults
    python benchmarks/ppo_phases.py --compile                        # torch.compile the propagation

Builds the recipe's parts (env, actor, critic, GAE, ClipPPOLoss, fused Adam) with its defaults,
then times a few iterations of 2048 frames: collecting them, GAE, and one epoch of minibatch
updates split into loss forward, backward and optimiser step. Medians over the iterations after
the first.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement  # noqa: E402
from torchrl.objectives import ClipPPOLoss  # noqa: E402
from torchrl.objectives.value import GAE  # noqa: E402

import gnnpolicy  # noqa: E402
from gnnpolicy.modules import make_actor_critic  # noqa: E402
from gnnpolicy.nn import DenseGatedGraphConv  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="ggnn")
    parser.add_argument("--critic", default="mlp")
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--minibatch", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--compile", action="store_true")
    args = parser.parse_args()
    frames_per_batch = 2048
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", args.num_envs, normalize="element", seed=0)
    actor, critic = make_actor_critic(args.model, env, critic=args.critic, critic_steps=2)
    if args.compile:
        for module in [*actor.modules(), *critic.modules()]:
            if isinstance(module, DenseGatedGraphConv):
                module.compile()
    advantage = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    loss_module = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.0, critic_coeff=0.5,
                              loss_critic_type="l2", normalize_advantage=True)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=3e-4, eps=1e-5, fused=True)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                          batch_size=args.minibatch)
    collector = Collector(env, actor, frames_per_batch=frames_per_batch,
                          total_frames=frames_per_batch * (args.iterations + 1),
                          auto_register_policy_transforms=False)
    times = {key: [] for key in ("collect", "gae", "loss forward", "backward", "optimiser step")}
    start = time.perf_counter()
    for data in collector:
        times["collect"].append(time.perf_counter() - start)
        tick = time.perf_counter()
        with torch.no_grad():
            advantage(data)
        times["gae"].append(time.perf_counter() - tick)
        buffer.extend(data.reshape(-1))
        split = {"loss forward": 0.0, "backward": 0.0, "optimiser step": 0.0}
        for batch in buffer:
            t0 = time.perf_counter()
            out = loss_module(batch)
            loss = out["loss_objective"] + out["loss_critic"]
            t1 = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            t2 = time.perf_counter()
            torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 5.0)
            optimizer.step()
            t3 = time.perf_counter()
            split["loss forward"] += t1 - t0
            split["backward"] += t2 - t1
            split["optimiser step"] += t3 - t2
        for key, value in split.items():
            times[key].append(value)
        start = time.perf_counter()
    collector.shutdown()
    minibatches = frames_per_batch // args.minibatch
    medians = {key: statistics.median(values[1:]) for key, values in times.items()}
    epoch = sum(medians[key] for key in ("loss forward", "backward", "optimiser step"))
    print(f"# Centipede-6, actor {args.model}, critic {args.critic}, {args.num_envs} envs, "
          f"{frames_per_batch} frames per batch, minibatch {args.minibatch}"
          f"{', compiled propagation' if args.compile else ''}; medians of {args.iterations} iterations")
    print("| phase | seconds per 2048 frames |")
    print("|---|---|")
    for key in ("collect", "gae"):
        print(f"| {key} | {medians[key]:.2f} |")
    print(f"| one epoch ({minibatches} minibatches): loss forward / backward / optimiser step "
          f"| {epoch:.2f} ({medians['loss forward']:.2f} / {medians['backward']:.2f} / {medians['optimiser step']:.2f}) |")
    print(f"| per minibatch | {epoch / minibatches * 1e3:.1f} ms |")


if __name__ == "__main__":
    main()
