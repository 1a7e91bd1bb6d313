"""TD3's training parts: what a recipe builds, and the update (a TorchRL ``OptimizationStepper``)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from tensordict import TensorDict, TensorDictBase
import torch
from torch import optim
from torchrl.objectives.utils import TargetNetUpdater
from torchrl.trainers import OptimizationStepper

from gnnpolicy.training.gradient_step import GradientStep, keep_implementation

__all__ = ["TD3Parts", "TD3Stepper"]


@dataclass
class TD3Parts:
    """What a TD3 recipe builds from its config: the training and evaluation envs, the actor and Q
    network, the exploration policy, the loss with its target updater and stepper, and the buffer."""

    env: Any
    eval_env: Any
    actor: Any
    qvalue: Any
    exploration: Any
    loss: Any
    target_updater: Any
    stepper: "TD3Stepper"
    buffer: Any
    robot: str
    spec: dict


class TD3Stepper(OptimizationStepper):
    """TD3's update on TorchRL's ``Trainer`` (a critic step every batch, an actor step every
    ``policy_update_delay``), with the target networks updated together with the actor, as in
    Fujimoto's TD3 ("delayed policy updates": actor and targets every ``d`` critic steps).
    TorchRL's experimental ``TD3Trainer`` registers its ``SoftUpdate`` after every critic step
    instead. Its state dict has the keys of TorchRL's ``TD3OptimizationStepper``.

    Each step is a :class:`~gnnpolicy.training.GradientStep` of the trainer's ``loss_module``
    (``value_loss``, then ``actor_loss``): with ``compile=True`` each loss's forward and
    backward is one ``torch.compile``d function, compiled at its first call (the critic's at
    this process's first update, the actor's at its first actor step), and ``autocast_dtype``
    (``torch.bfloat16``) runs each loss forward in mixed precision. ``max_grad_norm`` clips each step's gradients;
    the trainer's own ``clip_norm`` is refused (pass it here). Prioritised replay's priorities
    are updated from the critic step's TD errors, as TorchRL's stepper does.

    Timing, for the update rate: ``seconds`` is the time spent in ``step`` in this process and
    ``updates`` the steps it made (a resumed run counts from the resume); ``first_updates`` (1 or
    2) and ``first_updates_seconds`` are the updates that made this process's first critic step
    and first actor step, which hold the compiles, and their part of ``seconds``.
    A critic-only step reports the last actor loss (TorchRL's reports 0 there, which halves the
    logged average at ``policy_update_delay=2``). Beside the losses an update reports, for a
    reader of a falling run, the batch's mean Q estimate (``q_value``, both networks) and TD target
    (``target_value``) and each step's gradient norm before any clip (``grad_norm_qvalue``,
    ``grad_norm_actor``: the last actor step's). ``actor_updates`` counts the actor and target
    steps and ``critic_updates`` the critic steps (both over the whole run).
    """

    updates_replay_priority = True  # the Trainer leaves the priorities to this stepper

    def __init__(self, optimizer_actor: optim.Optimizer, optimizer_critic: optim.Optimizer,
                 target_updater: TargetNetUpdater, *, policy_update_delay: int = 2, compile: bool = False,
                 max_grad_norm: float | None = None, autocast_dtype: torch.dtype | None = None) -> None:
        if policy_update_delay < 1:
            raise ValueError(f"policy_update_delay must be at least 1, got {policy_update_delay}")
        self.optimizer_actor, self.optimizer_critic = optimizer_actor, optimizer_critic
        self.policy_update_delay = int(policy_update_delay)
        self.actor_loss_key, self.critic_loss_key = "loss_actor", "loss_qvalue"
        self.critic_updates = 0
        self.target_updater = target_updater
        self.compile = compile
        self.max_grad_norm = max_grad_norm
        self.autocast_dtype = autocast_dtype
        self.actor_updates = 0
        self._last_actor_loss = self._last_actor_grad_norm = None
        self._steps = None
        self.seconds = 0.0
        self.updates = 0
        self.first_updates = 0
        self.first_updates_seconds = 0.0
        self._actor_stepped = False

    def _gradient_steps(self, loss_module) -> tuple[GradientStep, GradientStep]:
        def critic_terms(batch):
            value_loss, metadata = loss_module.value_loss(batch)
            return {self.critic_loss_key: value_loss, "td_error": metadata["td_error"].max(0)[0],
                    "q_value": metadata["pred_value"].float().mean(), "target_value": metadata["target_value"].float().mean()}

        def actor_terms(batch):
            return {self.actor_loss_key: loss_module.actor_loss(batch)[0]}

        options = {"max_grad_norm": self.max_grad_norm, "compile": self.compile, "autocast_dtype": self.autocast_dtype}
        return (GradientStep(critic_terms, self.optimizer_critic, [self.critic_loss_key],
                             ["td_error", "q_value", "target_value"], **options),
                GradientStep(actor_terms, self.optimizer_actor, [self.actor_loss_key], **options))

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        """The Trainer's call: :meth:`update` with the trainer's loss and replay buffer."""
        if self._steps is None and getattr(trainer, "clip_norm", None) is not None:
            raise ValueError(f"the trainer's clip_norm={trainer.clip_norm} is not applied by TD3Stepper: build the "
                             "Trainer with clip_norm=None and pass TD3Stepper(max_grad_norm=...)")
        return self.update(sub_batch, trainer.loss_module, getattr(trainer, "replay_buffer", None))

    def update(self, sub_batch: TensorDictBase, loss_module, replay_buffer=None) -> TensorDictBase:
        """One TD3 update of ``loss_module`` (a critic step; every ``policy_update_delay``-th an actor
        and target step) on ``sub_batch``; with a prioritised ``replay_buffer`` its priorities
        follow the critic step's TD errors. Returns the critic's and the last actor loss, the
        batch's Q estimate and target, and the gradient norms."""
        start = time.perf_counter()
        if self._steps is None:
            self._steps = self._gradient_steps(loss_module)
        critic_step, actor_step = self._steps
        self.critic_updates += 1
        first = self.updates == 0
        critic = critic_step(sub_batch)
        out = TensorDict({self.critic_loss_key: critic[self.critic_loss_key], "q_value": critic["q_value"],
                          "target_value": critic["target_value"], "grad_norm_qvalue": critic["grad_norm"]}, batch_size=[])
        if self.critic_updates % self.policy_update_delay == 0:
            actor = actor_step(sub_batch)
            self._last_actor_loss, self._last_actor_grad_norm = actor[self.actor_loss_key], actor["grad_norm"]
            self.target_updater.step()
            self.actor_updates += 1
            first = first or not self._actor_stepped
            self._actor_stepped = True
        if self._last_actor_loss is not None:
            out[self.actor_loss_key], out["grad_norm_actor"] = self._last_actor_loss, self._last_actor_grad_norm
        else:
            out[self.actor_loss_key] = out["grad_norm_actor"] = critic[self.critic_loss_key].new_zeros(())
        if replay_buffer is not None and hasattr(replay_buffer, "update_tensordict_priority"):
            sub_batch.set(getattr(loss_module.tensor_keys, "priority", "td_error"), critic["td_error"])
            replay_buffer.update_tensordict_priority(sub_batch)
        seconds = time.perf_counter() - start
        self.updates += 1
        self.seconds += seconds
        if first:
            self.first_updates += 1
            self.first_updates_seconds += seconds
        return out

    def set_learning_rates(self, *, actor: float, critic: float) -> None:
        """Set the actor's and the critics' rates (a resumed run's optimiser state brings the saved
        ones back); a change is said."""
        for name, optimizer, rate in (("actor", self.optimizer_actor, actor), ("critic", self.optimizer_critic, critic)):
            before = {group["lr"] for group in optimizer.param_groups}
            if before != {rate}:
                print(f"the {name}'s learning rate is now {rate:g} (it was {', '.join(f'{r:g}' for r in sorted(before))})",
                      flush=True)
            for group in optimizer.param_groups:
                group["lr"] = rate

    def state_dict(self) -> dict:
        return {"update_counter": self.critic_updates, "optimizer_actor": self.optimizer_actor.state_dict(),
                "optimizer_critic": self.optimizer_critic.state_dict(), "actor_updates": self.actor_updates}

    def load_state_dict(self, state_dict: dict) -> None:
        with keep_implementation(self.optimizer_actor), keep_implementation(self.optimizer_critic):
            self.optimizer_actor.load_state_dict(state_dict["optimizer_actor"])
            self.optimizer_critic.load_state_dict(state_dict["optimizer_critic"])
        self.critic_updates = int(state_dict.get("update_counter", 0))
        self.actor_updates = int(state_dict.get("actor_updates", 0))
