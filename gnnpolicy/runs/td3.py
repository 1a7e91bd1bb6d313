"""TD3 on ``torchrl.trainers.Trainer``: the optimisation stepper."""

from __future__ import annotations

import time

from tensordict import TensorDictBase
from torch import optim
from torchrl.objectives.utils import TargetNetUpdater
from torchrl.trainers.algorithms.td3 import TD3OptimizationStepper

__all__ = ["TD3Stepper"]


class TD3Stepper(TD3OptimizationStepper):
    """TorchRL's ``TD3OptimizationStepper`` (a critic step every batch, an actor step every
    ``policy_update_delay``), with the target networks updated together with the actor, as in
    Fujimoto's TD3 ("delayed policy updates": actor and targets every ``d`` critic steps).
    TorchRL's ``TD3Trainer`` registers its ``SoftUpdate`` after every critic step instead.

    ``seconds``: the time spent in ``step`` (the updates alone, for their rate).
    A critic-only step reports the last actor loss (TorchRL's reports 0 there, which halves the
    logged average at ``policy_update_delay=2``). ``actor_updates`` counts the actor and target
    steps.
    """

    def __init__(self, optimizer_actor: optim.Optimizer, optimizer_critic: optim.Optimizer,
                 target_updater: TargetNetUpdater, *, policy_update_delay: int = 2) -> None:
        if policy_update_delay < 1:
            raise ValueError(f"policy_update_delay must be at least 1, got {policy_update_delay}")
        super().__init__(optimizer_actor, optimizer_critic, policy_update_delay=policy_update_delay)
        self.target_updater = target_updater
        self.actor_updates = 0
        self._last_actor_loss = None
        self.seconds = 0.0

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        start = time.perf_counter()
        out = super().step(trainer, sub_batch)
        if self._update_counter % self.policy_update_delay == 0:
            self.target_updater.step()
            self.actor_updates += 1
            self._last_actor_loss = out[self.actor_loss_key]
        elif self._last_actor_loss is not None:
            out[self.actor_loss_key] = self._last_actor_loss
        self.seconds += time.perf_counter() - start
        return out

    def state_dict(self) -> dict:
        return {**super().state_dict(), "actor_updates": self.actor_updates}

    def load_state_dict(self, state_dict: dict) -> None:
        super().load_state_dict(state_dict)
        self.actor_updates = int(state_dict.get("actor_updates", 0))
