"""Return of the uniform random policy, with the recipe's evaluation code (one episode per env).

    python benchmarks/random_policy.py --legs 6 --episodes 50
    python benchmarks/random_policy.py --legs 8 --disabled --episodes 100   # CpCentipede-8
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import gnnpolicy

import argparse

import torch
from torchrl.envs.utils import RandomPolicy

from gnnpolicy.training import centipede
from gnnpolicy.training import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--legs", type=int, default=6)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--disabled", action="store_true", help="the CpCentipede: its two back legs' motors removed")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    env_id, kwargs, name = centipede(args.legs, args.disabled)
    env = gnnpolicy.make_env(env_id, args.episodes, normalize=None, seed=args.seed, **kwargs)
    torch.manual_seed(args.seed)
    returns = evaluate(env, RandomPolicy(env.action_spec))
    print(f"{name}, random policy, {args.episodes} episodes: {returns.mean():.1f} +- {returns.std(correction=0):.1f}")


if __name__ == "__main__":
    main()
