"""Deterministic evaluation of a policy on separate environments."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

__all__ = ["evaluate"]


@torch.no_grad()
def evaluate(env: EnvBase, policy: TensorDictModuleBase, max_steps: int = 1000) -> torch.Tensor:
    """One episode per sub-env with the distribution's mode; returns ``[num_envs]`` returns.

    The env must carry TorchRL's ``RewardSum`` (``episode_reward``), as
    :func:`gnnpolicy.make_env` envs do. A sub-env's first episode is the one counted.
    """
    returns = torch.full(env.batch_size, float("nan"))
    finished = torch.zeros(env.batch_size, dtype=torch.bool)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = policy(td.to(next(policy.parameters()).device)).to(env.device)
            out, td = env.step_and_maybe_reset(td)
            done = out["next", "done"].reshape(env.batch_size).cpu() & ~finished
            returns[done] = out["next", "episode_reward"].reshape(env.batch_size).cpu()[done]
            finished |= done
            if finished.all():
                break
        if not finished.all():  # episodes longer than max_steps count what they reached
            last = out["next", "episode_reward"].reshape(env.batch_size).cpu()
            returns[~finished] = last[~finished]
    return returns
