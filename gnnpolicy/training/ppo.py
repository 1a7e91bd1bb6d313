"""PPO's training parts, for a recipe's own loop (``recipes/ppo_centipede.py``,
``recipes/ppo_reach.py``): what a recipe builds (:class:`PPOParts`), the learning-rate schedule
(:class:`LinearSchedule`), an iteration's statistics with the target-KL stop
(:class:`PPOIteration`), the critic's explained variance, and the entries a minibatch needs
(:func:`minibatch_entries`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

from gnnpolicy.compat import loss_mask_keys as compat_loss_mask_keys
from gnnpolicy.training.gradient_step import GradientStep

__all__ = ["PPOParts", "LinearSchedule", "lr_schedule", "PPOIteration", "first_losses", "explained_variance", "loss_mask_keys", "minibatch_entries", "ppo_minibatch_keys"]


@dataclass
class PPOParts:
    """What a PPO recipe builds from its config: the training and evaluation envs, the networks,
    the loss with its GAE, optimiser and gradient steps, and the minibatch buffer."""

    env: Any
    eval_env: Any
    actor: torch.nn.Module
    critic: torch.nn.Module
    loss_module: Any
    advantage: Any
    optimizer: torch.optim.Optimizer
    update: GradientStep
    critic_update: GradientStep | None
    buffer: Any
    robot: str
    spec: dict


class LinearSchedule:
    """A learning rate that decays linearly from ``lr`` at ``start`` frames to 0 at ``total``.

    Example:
        >>> LinearSchedule(0, 3e-4, 1000).rate(500)
        0.00015
    """

    def __init__(self, start: int, lr: float, total: int) -> None:
        self.start, self.lr, self.total = start, lr, total

    def rate(self, frames: int) -> float:
        """The rate for the updates of a batch collected after ``frames`` frames."""
        return self.lr * max(0.0, (self.total - frames) / (self.total - self.start))

    def apply(self, optimizer: torch.optim.Optimizer, frames: int) -> None:
        for group in optimizer.param_groups:
            group["lr"] = self.rate(frames)

    def state(self) -> list:
        return [self.start, self.lr, self.total]

    @classmethod
    def for_run(cls, lr: float, total: int, *, saved: Sequence | None = None, frames: int = 0,
                lr_given: bool = False, anneal: bool = True) -> "LinearSchedule":
        """The schedule of a new run (``saved=None``: from ``lr`` at 0 to 0 at ``total``) or of one
        resumed at ``frames`` with its ``saved`` schedule: kept as it was, unless the total changed
        or ``lr_given`` (``optim.lr`` passed with ``resume=``); then it goes on from its rate at
        the checkpoint (or from ``lr`` when given) to 0 at the new total, so it never jumps back up."""
        if saved is None:
            return cls(0, lr, total)
        start, saved_lr, old_total = saved
        if total == old_total and not lr_given:
            return cls(start, saved_lr, total)
        lr_now = lr if lr_given else saved_lr * (old_total - frames) / (old_total - start)
        if anneal and lr_now <= 0:
            raise ValueError(f"the run's learning rate reached 0 at its {old_total} frames; pass optim.lr=X to "
                             "continue it from rate X")
        return cls(frames, lr_now, total)


def lr_schedule(cfg, checkpoint: dict | None, argv: Sequence[str]) -> LinearSchedule:
    """The PPO recipe's learning-rate schedule for ``cfg`` (``optim.lr``, ``optim.anneal_lr``,
    ``collector.total_frames``), resumed from ``checkpoint`` (``None``: a new run) with ``optim.lr``
    given in ``argv`` or not; raises when a resumed rate would start at 0. The recipe's start
    calls it as a check too, so that ``--check`` and nothing-written hold for it."""
    return LinearSchedule.for_run(cfg.optim.lr, cfg.collector.total_frames,
                                  frames=0 if checkpoint is None else int(checkpoint["frames"]),
                                  anneal=cfg.optim.anneal_lr,
                                  saved=None if checkpoint is None else checkpoint["lr_schedule"],
                                  lr_given=any(arg.startswith("optim.lr=") for arg in argv))


class PPOIteration:
    """The statistics of one PPO iteration's minibatch steps, and the target-KL stop.

    ``add(out)`` after each :class:`~gnnpolicy.training.GradientStep` (its ``kl_approx`` and the
    ``report`` keys); ``end_epoch()`` after each epoch returns whether the epoch's mean
    approximate KL passed ``target_kl`` (0: never), the usual ``break`` of PPO's epoch loop;
    ``scalars()`` gives the iteration's means as ``train/<key>``, with ``train/kl_approx`` (the
    last epoch's mean) and ``train/epochs``.
    """

    REPORT = ("loss_objective", "loss_critic", "clip_fraction", "grad_norm")

    def __init__(self, target_kl: float = 0.0, report: Sequence[str] = REPORT) -> None:
        self.target_kl, self.report = target_kl, tuple(report)
        self.epochs, self.last_kl, self._epoch_kl, self._stats = 0, float("nan"), [], []

    def add(self, out) -> None:
        self._epoch_kl.append(out["kl_approx"])
        self._stats.append(torch.stack([out[key] for key in self.report]))

    def end_epoch(self) -> bool:
        self.epochs += 1
        self.last_kl = torch.stack(self._epoch_kl).mean().item()
        self._epoch_kl = []
        return bool(self.target_kl) and self.last_kl > self.target_kl

    def scalars(self) -> dict:
        means = torch.stack(self._stats).mean(0).tolist()
        return {**{f"train/{key}": value for key, value in zip(self.report, means)},
                "train/kl_approx": self.last_kl, "train/epochs": self.epochs}


def first_losses(kept: list | None, scalars: dict) -> list:
    """The run's first ``[objective, critic]`` losses: ``kept`` once there are some, else this
    iteration's, printed (a quick check that two runs of one seed start alike)."""
    if kept is not None:
        return kept
    losses = [scalars["train/loss_objective"], scalars["train/loss_critic"]]
    print(f"first losses: objective {losses[0]:.6f} critic {losses[1]:.6f}", flush=True)
    return losses


def explained_variance(batch: TensorDictBase) -> float:
    """How much of the value targets' variance the critic's values explain (1: all, 0: none)."""
    target, value = batch["value_target"], batch["state_value"]
    return (1 - (target - value).var() / target.var()).item()


def ppo_minibatch_keys(loss_module) -> list | None:
    """The entries a TorchRL PPO loss (``ClipPPOLoss``, ``KLPENPPOLoss``, ``PPOLoss``) reads from a
    minibatch once the batch has its advantages and value targets: the loss's own ``in_keys``
    (the actor's and critic's inputs, the action and its log-probability, and for
    ``KLPENPPOLoss`` the old distribution's parameters) without their ``next`` entries, which it
    reads only to compute the advantage itself, plus the advantage, the value target and the old
    value with ``clip_value``. ``None`` for a loss without TorchRL's PPO key names (keep the
    whole batch). The optional mask entries: :func:`loss_mask_keys`."""
    keys = getattr(loss_module, "tensor_keys", None)
    names = ("advantage", "value_target", "value")
    if keys is None or not all(hasattr(keys, name) for name in names) or not hasattr(loss_module, "in_keys"):
        return None
    wanted = [key for key in loss_module.in_keys if not (isinstance(key, tuple) and key[0] == "next")]
    wanted += [keys.advantage, keys.value_target]
    if getattr(loss_module, "clip_value", None):
        wanted.append(keys.value)
    # sorted: the loss's in_keys come from a set, whose order changes from process to process
    # (string hashing); a minibatch with its entries in another order is another graph to
    # torch.compile, and the next run would miss the compile cache.
    return sorted(dict.fromkeys(wanted), key=str)


def loss_mask_keys(loss_module) -> list:
    """The optional mask entries TorchRL's losses read when a batch has them: ``shifted_valid``
    (GAE with ``shifted=True``; PPO's advantage standardisation reads it even without a loss
    mask) and the loss's own mask keys (``("collector", "mask")``). :func:`minibatch_entries`
    keeps those the batch has."""
    return sorted(dict.fromkeys(["shifted_valid", *compat_loss_mask_keys(loss_module)]), key=str)


def minibatch_entries(batch: TensorDictBase, loss_module) -> TensorDictBase:
    """``batch`` with only the entries ``loss_module``'s minibatches read
    (:func:`ppo_minibatch_keys` and the :func:`loss_mask_keys` it has), or all of it for a loss
    without TorchRL's PPO key names. A KeyError names an entry the loss needs and the batch lacks."""
    keep = ppo_minibatch_keys(loss_module)
    return batch if keep is None else _select(batch, keep, loss_mask_keys(loss_module))


def _select(batch: TensorDictBase, keep, masks) -> TensorDictBase:
    present = batch.keys(include_nested=True)
    missing = [key for key in keep if key not in present]
    if missing:
        raise KeyError(f"the PPO minibatches need {', '.join(map(str, missing))}, which the batch does not "
                       f"have (it has {', '.join(sorted(map(str, batch.keys(True, True))))})")
    return batch.select(*keep, *[key for key in masks if key in present])
