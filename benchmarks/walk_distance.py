"""How far a trained Centipede policy walks: deterministic episodes from a recipe run's checkpoint.

    python benchmarks/walk_distance.py runs/ppo_centipede/ggnn-Centipede-6-s0 --episodes 5

Prints each episode's return, length and the front torso's displacement along x (the reward's
forward direction), and their means. The env, normaliser statistics and networks are rebuilt
from the checkpoint's config.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torchrl.envs import ExplorationType, set_exploration_type  # noqa: E402

import gnnpolicy  # noqa: E402
from gnnpolicy.modules import make_actor_critic  # noqa: E402
from gnnpolicy.utils import load_checkpoint  # noqa: E402


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a run folder or checkpoint file")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args()
    checkpoint = load_checkpoint(args.run)
    cfg = checkpoint["config"]
    prefix = "CpCentipede" if cfg["env"]["disabled"] else "Centipede"
    env_id = f"gnnpolicy/{prefix}-{cfg['env']['legs']}-v0"
    env = gnnpolicy.make_env(env_id, args.episodes, normalize=cfg["env"]["normalize"], seed=args.seed)
    env.transform[1].load_state_dict(checkpoint["normalizer"])
    env.transform[1].freeze()
    kwargs = {key: cfg["ggnn"][key] for key in ("hidden", "num_steps")} if cfg["model"] == "ggnn" else {}
    actor, _ = make_actor_critic(cfg["model"], env, **kwargs)  # the critic is not needed
    actor.load_state_dict(checkpoint["actor"])

    robots = env.base_env.envs
    start_x = np.array([robot.data.qpos[0] for robot in robots])
    final_x, returns = start_x.copy(), np.zeros(args.episodes)
    lengths = np.zeros(args.episodes, dtype=int)
    running = np.ones(args.episodes, dtype=bool)
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(1, env.base_env.max_episode_steps + 1):
            td = env.step(actor(td))
            x = np.array([robot.data.qpos[0] for robot in robots])
            final_x[running] = x[running]
            returns[running] = td["next", "episode_reward"].reshape(-1).numpy()[running]
            lengths[running] = step
            running &= ~td["next", "done"].reshape(-1).numpy()
            if not running.any():
                break
            td = td["next"]
    distance = final_x - start_x
    print(f"{env_id}, {cfg['model']} policy, {checkpoint['frames']} frames, {args.episodes} deterministic episodes")
    print("| episode | return | steps | x displacement (m) |")
    print("|---|---|---|---|")
    for i in range(args.episodes):
        print(f"| {i} | {returns[i]:.1f} | {lengths[i]} | {distance[i]:.1f} |")
    print(f"| mean +- std | {returns.mean():.1f} +- {returns.std():.1f} | {lengths.mean():.0f} "
          f"| {distance.mean():.1f} +- {distance.std():.1f} |")


if __name__ == "__main__":
    main()
