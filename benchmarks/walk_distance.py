"""How far a trained Centipede policy walks: deterministic episodes from a recipe run's checkpoint.

    python benchmarks/walk_distance.py runs/ppo_centipede/ggnn-mlp-critic-Centipede-6-s0 --episodes 5

Prints each episode's return, length and the displacement along x (the reward's forward
direction) of the front torso's centre of mass, the body whose velocity the reward pays, and
their means. The env, normaliser statistics and policy are the run's own (`gnnpolicy.load_run`).
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import gnnpolicy

import argparse

import numpy as np
import torch
from torchrl.envs import ExplorationType, set_exploration_type



@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a run folder or checkpoint file")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args()
    run = gnnpolicy.load_run(args.run, num_envs=args.episodes, seed=args.seed)
    env, actor = run.env, run.actor
    robots = env.base_env.envs

    def front_x() -> np.ndarray:
        return np.array([robot.forward_position for robot in robots])

    td = env.reset()
    start_x = front_x()  # after the reset: the episode's own start
    final_x, returns = start_x.copy(), np.zeros(args.episodes)
    lengths = np.zeros(args.episodes, dtype=int)
    running = np.ones(args.episodes, dtype=bool)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(1, env.base_env.max_episode_steps + 1):
            td = env.step(actor(td))
            x = front_x()
            final_x[running] = x[running]
            returns[running] = td["next", "episode_reward"].reshape(-1).numpy()[running]
            lengths[running] = step
            running &= ~td["next", "done"].reshape(-1).numpy()
            if not running.any():
                break
            td = td["next"]
    distance = final_x - start_x
    print(f"{env.graph.name}, {run.config['model']} policy, {run.frames} frames, {args.episodes} deterministic episodes")
    print("| episode | return | steps | front torso x displacement (m) |")
    print("|---|---|---|---|")
    for i in range(args.episodes):
        print(f"| {i} | {returns[i]:.1f} | {lengths[i]} | {distance[i]:.1f} |")
    print(f"| mean +- std | {returns.mean():.1f} +- {returns.std():.1f} | {lengths.mean():.0f} "
          f"| {distance.mean():.1f} +- {distance.std():.1f} |")


if __name__ == "__main__":
    main()
