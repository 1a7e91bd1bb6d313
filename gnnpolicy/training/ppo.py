"""PPO's training parts: the learning-rate schedule, an iteration's statistics with the
target-KL stop, the entries a minibatch needs, and (for recipes on ``torchrl.trainers.Trainer``)
the same as Trainer hooks.

A recipe's own loop (``recipes/ppo_centipede.py``) uses :class:`LinearSchedule`,
:func:`minibatch_entries`, :func:`explained_variance` and :class:`PPOIteration`. A PPO
iteration on the Trainer (``recipes/ppo_reach.py``): ``batch_process`` (:class:`LinearDecay`, then
:class:`PPOBatch`: rewards scaled, GAE once per batch, diagnostics, the batch into the
minibatch buffer), then ``num_epochs`` epochs of ``optim_steps_per_batch`` minibatches through
:class:`PPOStepper`, which ends the iteration's epochs once an epoch's mean approximate KL
passed ``target_kl`` (and, during a critic warm-up, steps the critic alone), and logs the
iteration's means.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.trainers import OptimizationStepper, Trainer, UpdateWeights

from gnnpolicy.compat import loss_mask_keys as compat_loss_mask_keys
from gnnpolicy.training.hooks import EpisodeLog, FrameRate
from gnnpolicy.training.gradient_step import GradientStep

__all__ = ["PPOParts", "LinearSchedule", "PPOIteration", "explained_variance", "PPOBatch", "LinearDecay", "PPOStepper", "loss_mask_keys", "minibatch_entries", "ppo_minibatch_keys", "ppo_trainer"]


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


def explained_variance(batch: TensorDictBase) -> float:
    """How much of the value targets' variance the critic's values explain (1: all, 0: none)."""
    target, value = batch["value_target"], batch["state_value"]
    return (1 - (target - value).var() / target.var()).item()


class LinearDecay:
    """The learning rate decays linearly from ``lr`` at ``start`` frames to 0 at ``total``; set
    before each batch's updates from the frames collected before that batch (``batch_process``,
    before the Trainer counts the batch)."""

    def __init__(self, trainer: Trainer, optimizer: torch.optim.Optimizer, start: int, lr: float, total: int) -> None:
        self.trainer, self.optimizer, self.start, self.lr, self.total = trainer, optimizer, start, lr, total

    def __call__(self, batch) -> None:
        frames_before = self.trainer.collected_frames
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr * max(0.0, (self.total - frames_before) / (self.total - self.start))

    def register(self, trainer: Trainer) -> None:
        trainer.register_op("batch_process", self)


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
    mask) and the loss's own mask keys (``("collector", "mask")``). :class:`PPOBatch` keeps
    those the batch has."""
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


class PPOBatch:
    """Prepare a collected batch for PPO's epochs (``batch_process``): multiply the rewards by
    ``reward_scale`` (the logged episode returns are kept as they were), compute the advantages
    and value targets once (``advantage``: TorchRL's ``GAE``), note the critic's explained
    variance and the mean action scale, and fill ``buffer`` (the minibatch sampler's storage)
    with the batch's ``keep`` entries (all when ``None``; with them the ``masks`` entries the
    batch has) minus ``exclude`` (keys the loss never reads, such as camera images). Keeping
    only what the loss reads (:func:`ppo_minibatch_keys`) makes each minibatch's draw cheaper:
    the next observations alone are half the batch."""

    def __init__(self, advantage, buffer, reward_scale: float = 1.0, exclude=(), keep=None, masks=()) -> None:
        self.advantage, self.buffer, self.reward_scale = advantage, buffer, reward_scale
        self.exclude, self.keep, self.masks = tuple(exclude), None if keep is None else list(keep), list(masks)
        clash = [key for key in self.exclude if self.keep is not None and key in self.keep]
        if clash:
            raise ValueError(f"exclude={list(self.exclude)} takes out {clash}, which the loss reads (keep={self.keep})")
        self.explained_variance = self.action_scale = float("nan")

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.reward_scale != 1.0:
            batch["next", "reward"] = batch["next", "reward"] * self.reward_scale
        self.advantage(batch)
        target, value = batch["value_target"], batch["state_value"]
        self.explained_variance = (1 - (target - value).var() / target.var()).item()
        self.action_scale = batch["scale"].mean().item() if "scale" in batch.keys() else float("nan")
        stored = batch if self.keep is None else _select(batch, self.keep, self.masks)
        if self.exclude:
            stored = stored.exclude(*self.exclude)
        self.buffer.extend(stored.reshape(-1))
        return batch

    def register(self, trainer: Trainer) -> None:
        trainer.register_op("batch_process", self)


class PPOStepper(OptimizationStepper):
    """One :class:`~gnnpolicy.training.GradientStep` per minibatch (compiled or eager), and
    the target-KL stop: when an epoch's mean ``kl_approx`` exceeds ``target_kl`` (0: never), the
    iteration's remaining epochs draw no minibatch. After each iteration it logs the means of
    ``report`` over the iteration's steps as ``train/<key>``, with ``train/epochs``,
    ``train/kl_approx`` (the last epoch's mean), ``train/lr`` and ``extra()``'s values.

    Critic warm-up: the batches that end by ``critic_warmup_frames`` collected frames go through
    ``critic_update`` instead (a step of the critic's loss and parameters alone: a
    :class:`GradientStep` with ``params`` the critic's; the actor's loss is reported, not
    followed), so that a fresh critic first fits the returns of a transferred policy before its
    advantages move that policy.

    ``register(trainer)`` puts its gate first among the ``process_optim_batch`` hooks: register
    it before the minibatch sampler.
    """

    def __init__(self, update: GradientStep, *, target_kl: float = 0.0,
                 report: Sequence[str] = ("loss_objective", "loss_critic", "clip_fraction", "grad_norm"),
                 extra=None, critic_update: GradientStep | None = None, critic_warmup_frames: int = 0) -> None:
        if critic_warmup_frames < 0:
            raise ValueError(f"critic_warmup_frames={critic_warmup_frames}: 0 (no warm-up) or more")
        if critic_warmup_frames and critic_update is None:
            raise ValueError(f"critic_warmup_frames={critic_warmup_frames} needs a critic_update (a GradientStep "
                             "of the critic's loss alone)")
        self.update, self.target_kl, self.report, self.extra = update, target_kl, tuple(report), extra
        self.critic_update, self.critic_warmup_frames = critic_update, critic_warmup_frames
        self.first_losses: list[float] | None = None
        self._reset()

    def warming_up(self, trainer) -> bool:
        """Whether the batch being optimised is one of the warm-up's (the Trainer has counted its
        frames into ``collected_frames`` before its optimisation steps)."""
        return trainer.collected_frames <= self.critic_warmup_frames

    def _reset(self) -> None:
        self.epochs_run, self.stopped, self._epoch_kl, self._stats = 0, False, [], []

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        out = (self.critic_update if self.critic_warmup_frames and self.warming_up(trainer) else self.update)(sub_batch)
        self._epoch_kl.append(out["kl_approx"])
        self._stats.append(torch.stack([out[key] for key in self.report]))
        return TensorDict({key: out[key] for key in self.report}, batch_size=[])

    def gate(self, batch):
        if self.stopped:
            raise StopIteration  # the Trainer's way to end an epoch's loop
        return None

    def end_epoch(self) -> None:
        if not self._epoch_kl:  # an epoch the KL stop skipped: the Trainer still ends it
            return
        self.epochs_run += 1
        self.last_kl = torch.stack(self._epoch_kl).mean().item()
        self._epoch_kl = []
        if self.target_kl and self.last_kl > self.target_kl:
            self.stopped = True

    def log(self, optim_steps: int, average_losses) -> dict:
        means = torch.stack(self._stats).mean(0).tolist()
        out = {f"train/{key}": value for key, value in zip(self.report, means)}
        if self.first_losses is None:
            self.first_losses = means[:2]
            print(f"first losses: objective {means[0]:.6f} critic {means[1]:.6f}", flush=True)
        out |= {"train/kl_approx": self.last_kl, "train/epochs": self.epochs_run,
                "train/lr": self.update.optimizer.param_groups[0]["lr"], **(self.extra() if self.extra else {})}
        self._reset()
        return out

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: Mapping) -> None:
        pass

    def register(self, trainer: Trainer, name: str = "optimization_stepper") -> None:
        super().register(trainer, name)
        trainer.register_op("process_optim_batch", self.gate)
        trainer.register_op("post_epoch", self.end_epoch)
        trainer.register_op("post_optim_complete_log", self.log)


def ppo_trainer(collector, loss_module, update: GradientStep, advantage, buffer, *, total_frames: int,
                frames_per_batch: int, minibatch_size: int, epochs: int, target_kl: float, reward_scale: float, logger,
                lr_schedule: Callable[[Trainer], object] | None = None,
                episodes: EpisodeLog | None = None, buffer_exclude=(), critic_update: GradientStep | None = None,
                critic_warmup_frames: int = 0) -> SimpleNamespace:
    """A PPO ``Trainer`` with the hooks every PPO recipe registers, in this order: the learning
    rate (``lr_schedule(trainer)``, a hook with ``register``, or none), :class:`PPOBatch` (GAE
    once per batch into ``buffer``, the entries :func:`ppo_minibatch_keys` names, without the
    keys ``buffer_exclude``), the minibatch sampler behind :class:`PPOStepper`'s KL gate,
    :class:`~gnnpolicy.training.hooks.FrameRate`, TorchRL's ``UpdateWeights`` for the collector and
    ``episodes`` (an :class:`~gnnpolicy.training.hooks.EpisodeLog`); ``critic_update`` and
    ``critic_warmup_frames``: the stepper's critic warm-up. Register the recipe's own
    hooks (evaluation, checkpoints, ...) on ``out.trainer`` after it.

    Returns ``trainer``, ``prep`` (the :class:`PPOBatch`), ``stepper``, ``rate`` and ``episodes``.
    """
    prep = PPOBatch(advantage, buffer, reward_scale=reward_scale, exclude=buffer_exclude,
                    keep=ppo_minibatch_keys(loss_module), masks=loss_mask_keys(loss_module))
    rate = FrameRate()
    stepper = PPOStepper(update, target_kl=target_kl, critic_update=critic_update,
                         critic_warmup_frames=critic_warmup_frames, extra=lambda: {
                             "train/explained_variance": prep.explained_variance,
                             "train/action_scale": prep.action_scale, "train/fps": rate.rate()})
    trainer = Trainer(
        collector=collector, total_frames=total_frames, frame_skip=1, loss_module=loss_module,
        optim_steps_per_batch=frames_per_batch // minibatch_size, num_epochs=epochs, optimization_stepper=stepper,
        logger=logger, log_interval=0, auto_log_optim_steps=False,
    )
    if lr_schedule is not None:
        lr_schedule(trainer).register(trainer)
    prep.register(trainer)
    trainer.register_op("process_optim_batch", lambda batch: buffer.sample())  # after the stepper's KL gate
    rate.register(trainer)
    UpdateWeights(collector, update_weights_interval=1).register(trainer)
    episodes = EpisodeLog() if episodes is None else episodes
    episodes.register(trainer)
    return SimpleNamespace(trainer=trainer, prep=prep, stepper=stepper, rate=rate, episodes=episodes)
