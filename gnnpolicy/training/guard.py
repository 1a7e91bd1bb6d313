"""Stop a run the moment its numbers go non-finite, before anything poisoned is written.

The recipes call :func:`check_finite` on each iteration's losses and gradient norms and
:func:`check_finite_parameters` on the networks after the updates, before the evaluation and the
checkpoint: a run that goes wrong stops with an error naming the first non-finite entry and the
frames, and its last checkpoint (and ``best.pt``) stay those of the last good batch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import nn

__all__ = ["NonFiniteError", "check_finite", "check_finite_parameters"]


class NonFiniteError(RuntimeError):
    """A loss, a gradient norm or a parameter went NaN or infinite."""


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
