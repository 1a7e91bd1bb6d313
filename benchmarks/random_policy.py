"""Return of the uniform random policy, with the recipe's evaluation code (one episode per env).

    python benchmarks/random_policy.py --legs 6 --episodes 50
"""

from __future__ import annotations

import argparse

import torch
from torchrl.envs.utils import RandomPolicy

import gnnpolicy
from gnnpolicy.utils import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--legs", type=int, default=6)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    env = gnnpolicy.make_env(f"gnnpolicy/Centipede-{args.legs}-v0", args.episodes, normalize=None, seed=args.seed)
    torch.manual_seed(args.seed)
    returns = evaluate(env, RandomPolicy(env.action_spec))
    print(f"Centipede-{args.legs}, random policy, {args.episodes} episodes: "
          f"{returns.mean():.1f} +- {returns.std():.1f}")


if __name__ == "__main__":
    main()
