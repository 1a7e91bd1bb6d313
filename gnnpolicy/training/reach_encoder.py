"""Run parts of the reaching tasks: the image encoder's own training after each PPO update
(Oliva et al.'s Algorithm 1), the learning-rate rule of their PPO, and the evaluation that adds
the success rate and the encoder's error on held-out images."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.trainers import Trainer, TrainerHookBase

from gnnpolicy.nn.image_encoder import ImageEncoder, TargetHead
from gnnpolicy.training.ppo import PPOParts
from gnnpolicy.training.precision import autocast
from gnnpolicy.transforms.image_features import pixels_to_image

__all__ = ["ReachParts", "EncoderStep", "EncoderTraining", "HeldLinearDecay", "reach_evaluation", "target_radius"]


@dataclass
class ReachParts(PPOParts):
    """What the reaching recipe builds: :class:`~gnnpolicy.training.ppo.PPOParts` and the actor
    without its encoder (``policy``, what the collector runs on the envs' encoded images), the
    encoder, its target head and its own training step (``None`` for the numeric models)."""

    policy: Any = None
    encoder: Any = None
    head: Any = None
    encoder_step: Any = None


class EncoderStep:
    """One auxiliary step: Adam on the mean squared error between ``head(encoder(images))`` and
    the normalised target coordinates. The policy reads the encoder's features detached, so PPO's
    gradients never reach it; this step is the only one that trains it. ``autocast_dtype``
    (``torch.bfloat16``, :mod:`~gnnpolicy.training.precision`) runs the encoder's and head's forward
    under ``torch.autocast``; the weights, Adam's state and the loss stay float32.

    Example:
        >>> step = EncoderStep(ImageEncoder(image_size=32), TargetHead())
        >>> loss = step(torch.rand(8, 1, 32, 32), torch.rand(8, 2) * 2 - 1)
    """

    def __init__(self, encoder: ImageEncoder, head: TargetHead, lr: float = 1e-3, *,
                 autocast_dtype: torch.dtype | None = None):
        self.encoder, self.head = encoder, head
        self.optimizer = torch.optim.Adam([*encoder.parameters(), *head.parameters()], lr=lr)
        self.autocast_dtype = autocast_dtype
        self._device = next(encoder.parameters()).device

    def __call__(self, images: torch.Tensor, targets: torch.Tensor) -> float:
        with autocast(self.autocast_dtype, self._device):
            predicted = self.head(self.encoder(images))
        loss = nn.functional.mse_loss(predicted.float(), targets)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return loss.item()

    @torch.no_grad()
    def error(self, images: torch.Tensor, targets: torch.Tensor) -> float:
        """The mean squared error on ``images`` (held out), without training."""
        return nn.functional.mse_loss(self.head(self.encoder(images)), targets).item()


def target_radius(env) -> float:
    """The reaching task's largest target distance (``TARGET_RADIUS`` of its Gymnasium env):
    the encoder's label is ``target / target_radius(env)``."""
    return float(env.base_env.envs[0].TARGET_RADIUS)


class HeldLinearDecay:
    """Oliva et al.'s rule ``lr_t = lr_0 * min(1, hold - t / T)`` (``hold = 5/4``: the rate is
    ``lr_0`` up to ``T / 4`` frames, then falls linearly to ``lr_0 / 4`` at ``T``); ``apply(optimizer,
    frames)`` sets it before each batch's updates, from the frames collected before it.

    Example:
        >>> HeldLinearDecay(1.0, 1000).rate(500)
        0.75
    """

    def __init__(self, lr: float, total: int, hold: float = 1.25):
        self.lr, self.total, self.hold = lr, total, hold

    def rate(self, frames: int) -> float:
        return self.lr * min(1.0, self.hold - frames / self.total)

    def apply(self, optimizer: torch.optim.Optimizer, frames: int) -> None:
        for group in optimizer.param_groups:
            group["lr"] = self.rate(frames)


class EncoderTraining(TrainerHookBase):
    """After each batch's PPO updates (``post_steps``), ``epochs`` epochs of the image encoder
    on that batch's images: minibatches of ``minibatch_size``, Adam on the mean squared error to
    the normalised target coordinates (``target / radius``), through ``step``
    (:class:`~gnnpolicy.training.reach_encoder.EncoderStep`). Logs ``train/encoder_loss`` (the mean over the
    epochs' minibatches) after each batch. Its state (the optimiser) goes into checkpoints.

    Register it after the hook that prepares the PPO batch: it keeps the collected batch
    (``batch_process``) until the updates are done.
    """

    def __init__(self, step: EncoderStep, *, radius: float, epochs: int = 1, minibatch_size: int = 160,
                 pixels_key: str = "pixels", target_key: str = "target") -> None:
        if epochs < 0 or minibatch_size < 1:
            raise ValueError(f"encoder epochs={epochs} and minibatch_size={minibatch_size}: need epochs >= 0, "
                             "minibatch_size >= 1")
        self.step, self.radius, self.epochs, self.minibatch_size = step, radius, epochs, minibatch_size
        self.keys = (pixels_key, target_key)
        self._batch: TensorDictBase | None = None
        self.last_loss = float("nan")

    def keep(self, batch: TensorDictBase) -> None:
        self._batch = batch

    def train_on(self, batch: TensorDictBase) -> float:
        """The encoder's epochs on ``batch``'s images; the mean loss."""
        self.keep(batch)
        self.train()
        return self.last_loss

    def train(self) -> None:
        if self._batch is None or self.epochs == 0:
            return
        device = next(self.step.encoder.parameters()).device
        pixels = self._batch[self.keys[0]].flatten(0, -4).to(device)
        targets = self._batch[self.keys[1]].flatten(0, -2).to(device)
        self._batch = None
        losses = []
        for _ in range(self.epochs):
            order = torch.randperm(len(pixels), device=pixels.device)
            for index in order.split(self.minibatch_size):
                losses.append(self.step(pixels_to_image(pixels[index]), targets[index] / self.radius))
        self.last_loss = sum(losses) / len(losses)

    def log(self, batch=None) -> dict:
        return {"train/encoder_loss": self.last_loss}

    def state_dict(self) -> dict:
        return {"optimizer": self.step.optimizer.state_dict(), "last_loss": self.last_loss}

    def load_state_dict(self, state_dict: Mapping) -> None:
        self.step.optimizer.load_state_dict(state_dict["optimizer"])
        self.last_loss = state_dict["last_loss"]

    def register(self, trainer: Trainer, name: str = "encoder_training") -> None:
        trainer.register_op("batch_process", self.keep)
        trainer.register_op("post_steps", self.train)
        trainer.register_op("post_steps_log", self.log)


@torch.no_grad()
def reach_evaluation(env, policy: nn.Module, *, encoder: nn.Module | None = None, head: nn.Module | None = None,
                     radius: float = 1.0, max_steps: int = 500) -> dict:
    """One deterministic episode per sub-env of ``env``: the mean and std of the returns, the
    share of episodes that reached the target (terminated), and, with an ``encoder`` and its
    ``head``, the mean squared error of the predicted normalised target on these (held-out)
    images beside that of always predicting their mean target (the best constant), and both
    as root-mean-square errors in metres."""
    parameter = next(iter(policy.parameters()), None)
    device = parameter.device if parameter is not None else env.device
    returns = torch.full(env.batch_size, float("nan"))
    reached = torch.zeros(env.batch_size, dtype=torch.bool)
    running = torch.ones(env.batch_size, dtype=torch.bool)
    errors, targets = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            if encoder is not None:
                label = td["target"][running].to(device) / radius
                errors.append(head(encoder(pixels_to_image(td["pixels"][running].to(device)))) - label)
                targets.append(label)
            out, td = env.step_and_maybe_reset(policy(td.to(device)).to(env.device))
            done = out["next", "done"].reshape(env.batch_size) & running
            returns[done] = out["next", "episode_reward"].reshape(env.batch_size)[done]
            reached |= done & out["next", "terminated"].reshape(env.batch_size)
            running &= ~done
            if not running.any():
                break
    returns[running] = out["next", "episode_reward"].reshape(env.batch_size)[running]
    summary = {"return_mean": returns.mean().item(), "return_std": returns.std(correction=0).item(),
               "success_rate": reached.float().mean().item(), "episodes": int(env.batch_size[0])}
    if encoder is not None:
        error, label = torch.cat(errors), torch.cat(targets)
        mse, mean_mse = error.pow(2).mean().item(), (label - label.mean(0)).pow(2).mean().item()
        summary |= {"encoder_mse": mse, "mean_predictor_mse": mean_mse, "images": len(label),
                    "encoder_rmse_m": (2 * mse) ** 0.5 * radius, "mean_predictor_rmse_m": (2 * mean_mse) ** 0.5 * radius}
    return summary
