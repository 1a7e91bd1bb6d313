"""Stop a run the moment its numbers go non-finite, before anything poisoned is written.

Every collected batch goes through :func:`check_finite_batch` before a recipe reads it
(``TrainingLoop.batches``); the recipes call :func:`check_finite` on each iteration's losses and
gradient norms and :func:`check_finite_parameters` on the networks after the updates, and the
evaluations are checked before they are logged: a run that goes wrong stops with an error naming
the first non-finite entry and the frames, and its last checkpoint (and ``best.pt``) stay those of
the last good batch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from torch import nn

__all__ = ["NonFiniteError", "check_finite", "check_finite_batch", "check_finite_parameters", "first_non_finite"]


class NonFiniteError(RuntimeError):
    """A collected batch, a loss, a gradient norm, a parameter or an evaluation went NaN or infinite."""


def check_finite(values: Mapping[str, float], *, frames: int, parameters: Mapping[str, nn.Module] | None = None,
                 what: str = "") -> None:
    """Raise :class:`NonFiniteError` naming the first non-finite entry of ``values`` (scalars),
    then the first non-finite parameter of ``parameters`` (:func:`check_finite_parameters`).

    Example:
        >>> check_finite({"train/loss_critic": 0.5}, frames=2048)
        >>> check_finite({"train/loss_critic": float("nan")}, frames=2048)
        Traceback (most recent call last):
        ...
        gnnpolicy.training.guard.NonFiniteError: train/loss_critic is nan at 2048 frames; the run stops here, its last checkpoint is that of the last good batch
    """
    for key, value in values.items():
        value = float(value)
        if not math.isfinite(value):
            raise NonFiniteError(f"{what}{key} is {value} at {frames} frames; the run stops here, its last checkpoint "
                                 "is that of the last good batch")
    if parameters:
        check_finite_parameters(parameters, frames=frames)


@torch.no_grad()
def check_finite_parameters(modules: Mapping[str, nn.Module], *, frames: int) -> None:
    """Raise :class:`NonFiniteError` naming the first parameter of ``modules`` with a NaN or
    infinite entry (one reduction over all of them first, so a healthy check costs one sync)."""
    named = [(f"{name}.{key}", p) for name, module in modules.items() for key, p in module.named_parameters()]
    if not named or torch.isfinite(torch.cat([p.detach().flatten() for _, p in named])).all():
        return
    key = next(key for key, p in named if not torch.isfinite(p).all())
    raise NonFiniteError(f"parameter {key} has non-finite entries at {frames} frames; the run stops here, its last "
                         "checkpoint is that of the last good batch")


@torch.no_grad()
def check_finite_batch(batch: TensorDictBase, *, frames: int) -> None:
    """Raise :class:`NonFiniteError` naming every floating-point entry of a collected ``batch``
    (observations, actions, rewards, log-probabilities) with a NaN or infinite value (one
    reduction over all of them first, so a healthy batch costs one sync).

    Example:
        >>> from tensordict import TensorDict
        >>> batch = TensorDict({"next": {"reward": torch.tensor([1.0, float("nan")])}}, [2])
        >>> check_finite_batch(batch, frames=2048)
        Traceback (most recent call last):
        ...
        gnnpolicy.training.guard.NonFiniteError: the collected batch has non-finite entries in ('next', 'reward') at 2048 frames; the run stops here, its last checkpoint is that of the last good batch
    """
    named = [(key, value) for key, value in batch.items(include_nested=True, leaves_only=True)
             if isinstance(value, torch.Tensor) and value.is_floating_point()]
    if not named or torch.stack([torch.isfinite(value).all() for _, value in named]).all():
        return
    keys = ", ".join(str(key) for key, value in named if not torch.isfinite(value).all())
    raise NonFiniteError(f"the collected batch has non-finite entries in {keys} at {frames} frames; the run stops "
                         "here, its last checkpoint is that of the last good batch")


def first_non_finite(state, prefix: str = "") -> str | None:
    """The key of the first floating-point tensor in a (nested) state dict with a NaN or infinite entry."""
    if isinstance(state, torch.Tensor):
        return prefix or "(tensor)" if state.is_floating_point() and not torch.isfinite(state).all() else None
    items = state.items() if isinstance(state, Mapping) else enumerate(state) if isinstance(state, (list, tuple)) else ()
    for key, value in items:
        found = first_non_finite(value, f"{prefix}.{key}" if prefix else str(key))
        if found is not None:
            return found
    return None
