"""Deterministic evaluation of a policy on separate environments."""

from __future__ import annotations

import torch
from tqdm.auto import tqdm
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

__all__ = ["evaluate", "evaluate_episodes"]


@torch.no_grad()
def evaluate(env: EnvBase, policy, max_steps: int = 1000, *, device: torch.device | str | None = None) -> torch.Tensor:
    """One episode per sub-env with the distribution's mode; returns ``[num_envs]`` returns.

    The env must carry TorchRL's ``RewardSum`` (``episode_reward``), as
    :func:`gnnpolicy.make_env` envs do. A sub-env's first episode is the one counted; an episode
    still running after ``max_steps`` counts what it reached. ``device``: where the policy runs
    (default: its parameters' device, or the env's for a policy without parameters).
    :func:`evaluate_episodes` also gives each episode's length and how it ended.

    Example:
        >>> import gnnpolicy
        >>> from torchrl.envs.utils import RandomPolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, seed=0)
        >>> evaluate(env, RandomPolicy(env.action_spec), max_steps=5).shape
        torch.Size([2])
    """
    return evaluate_episodes(env, policy, max_steps, device=device)["returns"]


@torch.no_grad()
def evaluate_episodes(env: EnvBase, policy, max_steps: int = 1000, *,
                      device: torch.device | str | None = None, progress: str | None = None) -> dict[str, torch.Tensor]:
    """:func:`evaluate`'s episodes in full: ``{"returns", "lengths", "terminated"}``, each
    ``[num_envs]``: the return, the steps the episode ran (at most ``max_steps``) and whether it
    ended by termination (a Centipede's fall; a reaching task's success), not by the time limit
    or ``max_steps``. ``progress``: a progress bar of the finished episodes with this label
    (tqdm, on stderr); ``None``: no bar.

    Example:
        >>> import gnnpolicy
        >>> from torchrl.envs.utils import RandomPolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, seed=0)
        >>> episodes = evaluate_episodes(env, RandomPolicy(env.action_spec), max_steps=5)
        >>> episodes["lengths"].tolist(), episodes["terminated"].tolist()
        ([5, 5], [False, False])
    """
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
    if device is None:
        parameter = next(iter(policy.parameters()), None) if hasattr(policy, "parameters") else None
        device = parameter.device if parameter is not None else (env.device or "cpu")
    returns = torch.full(env.batch_size, float("nan"))
    lengths = torch.zeros(env.batch_size, dtype=torch.long)
    terminated = torch.zeros(env.batch_size, dtype=torch.bool)
    finished = torch.zeros(env.batch_size, dtype=torch.bool)
    bar = tqdm(total=finished.numel(), desc=progress, unit="episode", disable=progress is None)
    with bar, set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = policy(td.to(device)).to(env.device)
            out, td = env.step_and_maybe_reset(td)
            lengths += ~finished
            done = out["next", "done"].reshape(env.batch_size).cpu() & ~finished
            returns[done] = out["next", "episode_reward"].reshape(env.batch_size).cpu()[done]
            terminated |= done & out["next", "terminated"].reshape(env.batch_size).cpu()
            finished |= done
            bar.update(int(done.sum()))
            if finished.all():
                break
        if not finished.all():
            last = out["next", "episode_reward"].reshape(env.batch_size).cpu()
            returns[~finished] = last[~finished]
            bar.update(int((~finished).sum()))  # cut off by max_steps: counted with what they reached
    return {"returns": returns, "lengths": lengths, "terminated": terminated}
