"""Deterministic evaluation of a policy on separate environments."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded
from tqdm.auto import tqdm
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from gnnpolicy.modules.actor_critic import action_bounds

__all__ = ["evaluate", "evaluate_episodes", "return_horizon"]

#: An action entry within this share of its half range from a bound counts as saturated.
SATURATION_MARGIN = 0.01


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
                      device: torch.device | str | None = None, progress: str | None = None,
                      value: Callable[[TensorDictBase], TensorDictBase] | None = None,
                      gamma: float = 0.99) -> dict[str, torch.Tensor]:
    """:func:`evaluate`'s episodes in full: ``{"returns", "lengths", "terminated"}``, each
    ``[num_envs]``: the return, the steps the episode ran (at most ``max_steps``) and whether it
    ended by termination (a Centipede's fall; a reaching task's success), not by the time limit
    or ``max_steps``. ``progress``: a progress bar of the finished episodes with this label
    (tqdm, on stderr); ``None``: no bar.

    Also ``"action_saturation"``: each episode's share of action entries within 1% of the action
    spec's bounds (of their half range; NaN for an unbounded spec). With ``value`` (a module that
    writes ``state_action_value`` for a step's observation and the policy's action, as a TD3 Q
    network) also ``"value_estimate"`` and ``"discounted_return"``: each episode's mean, over its
    steps, of the value's estimate and of the discounted (``gamma``) return that followed the step,
    over the steps whose return is known: every step of an episode that ended by termination,
    and of one cut by the time limit or ``max_steps`` the steps at least :func:`return_horizon`
    steps before the cut (the rest would need the value after it); NaN where no step counts. A
    value estimate far above the return is the overestimation that precedes a TD3 collapse.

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
    low, high = _bounds(env)
    saturated = torch.zeros(env.batch_size)
    rewards, values = [], []  # per step, [num_envs] each, while the first episodes run
    bar = tqdm(total=finished.numel(), desc=progress, unit="episode", disable=progress is None)
    with bar, set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = policy(td.to(device))
            if value is not None:
                values.append(value(td.copy())["state_action_value"].reshape(env.batch_size).float().cpu())
            td = td.to(env.device)
            if low is not None:
                action = td["action"].reshape(*env.batch_size, -1).cpu().float()
                margin = SATURATION_MARGIN * (high - low) / 2
                near = (action <= low + margin) | (action >= high - margin)
                # a robot of a mixed batch drives the first entries of its action row (``action_mask``)
                own = td["action_mask"].reshape(near.shape).cpu() if "action_mask" in td.keys() else torch.ones_like(near)
                share = (near & own).sum(-1) / own.sum(-1).clamp(min=1)
                saturated += torch.where(finished, 0.0, share)
            out, td = env.step_and_maybe_reset(td)
            lengths += ~finished
            rewards.append(out["next", "reward"].reshape(env.batch_size).float().cpu())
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
    episodes = {"returns": returns, "lengths": lengths, "terminated": terminated,
                "action_saturation": saturated / lengths if low is not None else torch.full(env.batch_size, float("nan"))}
    if value is not None:
        episodes |= _value_against_return(torch.stack(values), torch.stack(rewards), lengths, terminated, gamma)
    return episodes


def return_horizon(gamma: float) -> float:
    """Steps after which the discount ``gamma`` weighs less than 1% (an int; 0 for ``gamma`` 0,
    ``math.inf`` for 1): a step at least this far before an episode's cut has a known discounted
    return, short of the whole by at most 1% of the value at the cut."""
    if not 0 <= gamma <= 1:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    if gamma == 0:
        return 0
    return math.inf if gamma == 1 else math.ceil(math.log(0.01) / math.log(gamma))


def _value_against_return(values: torch.Tensor, rewards: torch.Tensor, lengths: torch.Tensor, terminated: torch.Tensor,
                          gamma: float) -> dict[str, torch.Tensor]:
    """Each episode's mean value estimate and mean discounted return over its steps with a known
    return (``values`` and ``rewards``: ``[steps, *batch]``)."""
    steps = torch.arange(values.shape[0]).reshape(-1, *([1] * lengths.dim()))
    in_episode = steps < lengths
    to_go = torch.zeros_like(rewards)
    following = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):  # a step outside the first episode adds nothing, whatever its values
        following = torch.where(in_episode[t], rewards[t] + gamma * following, 0.0)
        to_go[t] = following
    known = in_episode & (terminated | (steps + return_horizon(gamma) <= lengths))
    count = known.sum(0)
    mean = lambda x: torch.where(count > 0, torch.where(known, x, 0.0).sum(0) / count.clamp(min=1), float("nan"))
    return {"value_estimate": mean(values), "discounted_return": mean(to_go)}


def _bounds(env: EnvBase) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The action spec's bounds, flat, or ``(None, None)`` for an unbounded spec."""
    if not isinstance(env.action_spec, Bounded):
        return None, None
    return action_bounds(env.action_spec)
