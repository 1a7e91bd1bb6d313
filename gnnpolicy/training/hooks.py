"""``torchrl.trainers.Trainer`` hooks that every gnnpolicy recipe shares.

* :class:`EpisodeLog` (``pre_steps_log``): the returns, lengths and falls of the episodes that
  ended in each collected batch.
* :class:`Evaluation` (``post_steps_log``): a deterministic evaluation every ``interval``
  frames, with the best policy kept in ``best.pt`` (:class:`BestPolicy`).
* :class:`Checkpointer` (``post_steps_log``, registered after the evaluation: a checkpoint
  holds the batch's evaluation too): the run's state in one atomic, weights-only file every
  ``interval`` frames, and :meth:`Checkpointer.restore` on resume.
* :class:`ReplayFill` (``batch_process``): each batch into a replay buffer, its flags as they
  came; :class:`ReplayWarmup` (``process_optim_batch``): no updates until a replay buffer holds
  enough transitions (a resumed off-policy run refills its buffer first).

The state adapters (:class:`EnvState`, :class:`CollectorState`,
:class:`RNGState`) give the envs' physics, the collector's episodes in
progress and the global generators the ``state_dict`` / ``load_state_dict`` pair the
checkpointer saves.
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torch import nn
import torch
from torchrl.trainers import ReplayBufferTrainer, Trainer, TrainerHookBase

from gnnpolicy.compat import trainer_stop_reason
from gnnpolicy.training.agent import collector_state, env_state, load_collector_state, load_env_state
from gnnpolicy.training.checkpoint import rng_state, save_checkpoint, set_rng_state
from gnnpolicy.training.evaluation import evaluate_episodes
from gnnpolicy.training.guard import NonFiniteError, first_non_finite

__all__ = [
    "EpisodeLog",
    "Evaluation",
    "BestPolicy",
    "Checkpointer",
    "ReplayFill",
    "ReplayWarmup",
    "FrameRate",
    "EnvState",
    "CollectorState",
    "FirstCritic",
    "RNGState",
    "stop_reason",
]


class EpisodeLog(TrainerHookBase):
    """Log the episodes that ended in a collected batch: ``train/episode_reward`` (mean return),
    ``train/episode_length`` (with TorchRL's ``StepCounter`` on the env) and ``train/falls`` (the
    share that ended by termination, not at the time limit; ``terminated_name``: another name for
    it, ``"success_rate"`` where termination is success). Keeps ``curve``, a list of
    ``(frames, mean, std)``, for the run's figure. Reads ``("next", "episode_reward")``
    (TorchRL's ``RewardSum``, on every :func:`gnnpolicy.make_env` env)."""

    def __init__(self, terminated_name: str = "falls") -> None:
        self.curve: list[tuple[int, float, float]] = []
        self.terminated_name = terminated_name
        self._trainer: Trainer | None = None

    def __call__(self, batch) -> dict | None:
        return self.log(batch, self._trainer.collected_frames)

    def log(self, batch, frames: int) -> dict | None:
        """The scalars of the episodes that ended in ``batch`` (``None`` if none did), at ``frames``."""
        done = batch["next", "done"].squeeze(-1)
        if not done.any():
            return None
        returns = batch["next", "episode_reward"][done]
        self.curve.append((frames, returns.mean().item(), returns.std(correction=0).item()))
        out = {"train/episode_reward": self.curve[-1][1],
               f"train/{self.terminated_name}": batch["next", "terminated"].squeeze(-1)[done].float().mean().item()}
        if ("next", "step_count") in batch.keys(True):
            out["train/episode_length"] = batch["next", "step_count"][done].float().mean().item()
        return out

    def state_dict(self) -> dict:
        return {"curve": [list(point) for point in self.curve]}

    def load_state_dict(self, state_dict: Mapping) -> None:
        self.curve = [tuple(point) for point in state_dict["curve"]]

    def register(self, trainer: Trainer, name: str = "episode_log") -> None:
        self._trainer = trainer
        trainer.register_op("pre_steps_log", self)


class BestPolicy:
    """The best evaluated policy so far, written to ``path`` (``best.pt``) whenever it improves.

    ``modules``: the networks to keep (their state dicts are copied), e.g. ``{"actor": actor,
    "critic": qvalue}``; ``constants()``: what else the file holds (config, agent spec), so that
    :func:`gnnpolicy.load_run(run_dir, checkpoint="best.pt")` rebuilds the policy.
    """

    def __init__(self, path: str | os.PathLike, modules: Mapping[str, nn.Module], constants: Callable[[], dict]):
        self.path, self.modules, self.constants = Path(path), dict(modules), constants
        self.best: dict = {}

    @property
    def return_mean(self) -> float | None:
        return self.best.get("return_mean")

    def offer(self, frames: int, mean: float, std: float, normalizer: dict | None = None) -> bool:
        """Keep the current networks if ``mean`` beats the best so far; ``True`` if it did."""
        if not math.isfinite(mean) or (self.best and mean <= self.best["return_mean"]):  # a NaN is never best
            return False
        self.keep(frames, mean, std, normalizer)
        return True

    def keep(self, frames: int, mean: float, std: float, normalizer: dict | None = None) -> None:
        self.best = {"frames": frames, "return_mean": mean, "return_std": std, "normalizer": copy.deepcopy(normalizer or {}),
                     **{name: copy.deepcopy(module.state_dict()) for name, module in self.modules.items()}}
        self.save()

    def save(self) -> None:
        best = self.best
        save_checkpoint({**self.constants(), **{name: best[name] for name in self.modules}, "normalizer": best["normalizer"],
                         "frames": best["frames"], "eval_return_mean": best["return_mean"],
                         "eval_return_std": best["return_std"]}, self.path)

    def policy(self, name: str = "actor") -> nn.Module:
        """A copy of ``modules[name]`` with the best weights."""
        module = copy.deepcopy(self.modules[name])
        module.load_state_dict(self.best[name])
        return module

    def state_dict(self) -> dict:
        return self.best

    def load_state_dict(self, state_dict: Mapping) -> None:
        self.best = dict(state_dict)
        if self.best:
            self.save()  # a best.pt written after the checkpoint belongs to the lost part of the run


class Evaluation(TrainerHookBase):
    """Every ``interval`` frames, evaluate ``policy`` deterministically on ``env`` (one episode
    per sub-env, at most ``max_steps`` steps), log ``eval/return_mean`` and ``eval/return_std``,
    and offer the policy to ``best``. ``statistics()`` gives the training env's normaliser state
    (copied into ``env``'s frozen normaliser before each evaluation); ``None`` for envs without
    normalisation. The last evaluation is left to the run's end (``stop_at``: the run's total
    frames), which evaluates on more episodes. ``curve``: ``(frames, mean, std)``.

    Each evaluation also logs what explains a fall of the curve: ``eval/falls`` (the share of
    episodes ended by termination; ``terminated_name``: another name, ``"success_rate"`` where
    termination is success) and ``eval/action_saturation`` (the share of actions at their
    bounds); with ``value`` (the first Q network of a TD3 run, :class:`FirstCritic`)
    ``eval/value_estimate`` against ``eval/discounted_return`` (``gamma``), the critic's
    estimate beside the return the episodes then had (:func:`~gnnpolicy.training.evaluate_episodes`).
    """

    def __init__(self, env, policy: nn.Module, *, interval: int, max_steps: int = 1000,
                 statistics: Callable[[], dict] | None = None, best: BestPolicy | None = None,
                 stop_at: int | None = None, terminated_name: str = "falls",
                 value: Callable | None = None, gamma: float = 0.99) -> None:
        if interval < 1:
            raise ValueError(f"the evaluation interval must be at least 1 frame, got {interval}")
        self.env, self.policy, self.interval, self.max_steps = env, policy, interval, max_steps
        self.statistics, self.best, self.stop_at = statistics, best, stop_at
        self.terminated_name, self.value, self.gamma = terminated_name, value, gamma
        self.curve: list[tuple[int, float, float]] = []
        self.next_at = interval
        self.by_robot: dict[str, float] = {}
        self.diagnostics: dict[str, float] = {}  # the last evaluation's falls, saturation and value check
        self.final_at: int | None = None  # the frames of the run's final evaluation, once recorded
        self.final_diagnostics: dict[str, float] = {}  # the final policy's falls and saturation on its final episodes
        self._trainer: Trainer | None = None

    def run(self, env=None, policy: nn.Module | None = None, statistics: dict | None = None) -> tuple[float, float]:
        """Evaluate (by default ``policy`` on ``env``); ``(mean, std)`` of the returns. On an env of
        several robots (``make_mixed_env``) each robot's mean is kept in ``by_robot``."""
        env = self.env if env is None else env
        if env.normalizer is not None:
            env.normalizer.load_state_dict(self.statistics() if statistics is None else statistics)
        own = env is self.env and policy is None  # a training evaluation; the final ones log the return alone
        episodes = evaluate_episodes(env, self.policy if policy is None else policy, max_steps=self.max_steps,
                                     value=self.value if own else None, gamma=self.gamma)
        returns = episodes["returns"]
        self.diagnostics = {f"eval/{self.terminated_name}": episodes["terminated"].float().mean().item()}
        for key in ("action_saturation", "value_estimate", "discounted_return"):
            if key in episodes and not episodes[key].isnan().all():  # NaN where nothing counts (no bounds, no known return)
                self.diagnostics[f"eval/{key}"] = episodes[key].nanmean().item()
        robots = getattr(env.base_env, "names", None) if hasattr(env, "robots") else None
        self.by_robot = {} if robots is None else {
            name: returns[rows].mean().item() for name, rows in zip(robots, env.base_env.rows)}
        return returns.mean().item(), returns.std(correction=0).item()  # the population's: one episode's is 0

    def record(self, frames: int, mean: float, std: float) -> dict:
        self.curve.append((frames, mean, std))
        return {"eval/return_mean": mean, "eval/return_std": std}

    def __call__(self, batch) -> dict | None:
        out = self.maybe(self._trainer.collected_frames)
        return None if out is None else {**out, "log_pbar": True}

    def maybe(self, frames: int) -> dict | None:
        """Evaluate if an interval has passed at ``frames`` (not at the run's end, ``stop_at``);
        the scalars to log, or ``None``."""
        if frames < self.next_at or (self.stop_at is not None and frames >= self.stop_at):
            return None
        self.next_at = (frames // self.interval + 1) * self.interval
        mean, std = self.run()
        if self.best is not None:
            self.best.offer(frames, mean, std, self.statistics() if self.statistics else None)
        by_robot = {f"eval/return_mean_{name}": value for name, value in self.by_robot.items()}
        return {**self.record(frames, mean, std), **by_robot, **self.diagnostics}

    def state_dict(self) -> dict:
        return {"curve": [list(point) for point in self.curve], "next_at": self.next_at, "final_at": self.final_at,
                "final_diagnostics": dict(self.final_diagnostics),
                "best": self.best.state_dict() if self.best is not None else {},
                "env": env_state(self.env)}

    def load_state_dict(self, state_dict: Mapping) -> None:
        self.curve = [tuple(point) for point in state_dict["curve"]]
        self.next_at = state_dict["next_at"]
        self.final_at = state_dict.get("final_at")  # absent from checkpoints written before it was kept
        self.final_diagnostics = dict(state_dict.get("final_diagnostics", {}))
        if self.best is not None:
            self.best.load_state_dict(state_dict["best"])
        load_env_state(self.env, state_dict["env"])

    def register(self, trainer: Trainer, name: str = "evaluation") -> None:
        self._trainer = trainer
        trainer.register_op("post_steps_log", self)


class Checkpointer(TrainerHookBase):
    """Write ``{name: component.state_dict()}`` and ``constants()`` to ``path`` every ``interval``
    frames (after a batch's updates), after the run's last batch and when the Trainer was asked
    to stop (``trainer.stop_on_signal()``), atomically and loadable with ``weights_only=True``
    (:func:`gnnpolicy.training.save_checkpoint`); a run killed at any moment loses at most
    ``interval`` frames. :meth:`restore` loads a checkpoint into the same components, ``"rng"``
    last, so generators drawn from while the run was built do not change the restored state.

    Example:
        >>> import tempfile, torch
        >>> from gnnpolicy.training import load_checkpoint
        >>> net = torch.nn.Linear(2, 1)
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     saver = Checkpointer(f"{tmp}/checkpoint.pt", 100, {"net": net}, constants=lambda: {"frames": 7})
        ...     _ = saver.save()
        ...     sorted(load_checkpoint(tmp))
        ['frames', 'net']
    """

    def __init__(self, path: str | os.PathLike, interval: int, components: Mapping[str, Any],
                 constants: Callable[[], dict] = dict, frames: Callable[[], int] | None = None) -> None:
        if interval < 1:
            raise ValueError(f"the checkpoint interval must be at least 1 frame, got {interval}")
        self.path, self.interval, self.components, self.constants = Path(path), interval, dict(components), constants
        self.frames = frames
        self.next_at: int | None = None
        self._trainer: Trainer | None = None

    def save(self) -> Path:
        return save_checkpoint({**self.constants(), **{name: c.state_dict() for name, c in self.components.items()}},
                               self.path)

    def restore(self, checkpoint: Mapping, optional: tuple[str, ...] = ()) -> None:
        """Load every component from ``checkpoint``; the ``optional`` ones only where it holds
        them (not ``None``), e.g. the envs' physics of a run that collected with workers."""
        missing = [name for name in self.components if name not in checkpoint and name not in optional]
        if missing:
            raise ValueError(f"the checkpoint has no {missing}: it was not written by this recipe, or by an older version")
        for name in self.components:  # before anything loads (best.pt is rewritten on load): no run from NaN state
            bad = first_non_finite(checkpoint.get(name))
            if bad is not None:
                raise NonFiniteError(f"the checkpoint's {name}.{bad} has non-finite entries: the run cannot go on from "
                                     "it; start it again (or from a copy of an earlier checkpoint)")
        for name, component in sorted(self.components.items(), key=lambda item: item[0] == "rng"):
            if checkpoint.get(name) is not None:
                component.load_state_dict(checkpoint[name])

    def freeze(self) -> None:
        """Let the components that live in the collector keep their last state (``snapshot()``)
        once the Trainer's loop has ended: it shuts the collector and its envs down, and the
        checkpoint written after the final evaluation still holds them."""
        for component in self.components.values():
            if hasattr(component, "snapshot"):
                try:
                    component.snapshot()
                except Exception:  # noqa: BLE001 - a loop that failed: its own error is the one to see
                    pass

    def maybe_save(self) -> None:
        """Save if the interval has passed, at the run's last batch, or when asked to stop."""
        # The run's last batch and a stop request are saved too: the Trainer shuts the collector
        # and its envs down when its loop ends, so this is the last moment their state exists.
        last = self._trainer is not None and (self.frames() >= self._trainer.total_frames
                                              or trainer_stop_reason(self._trainer) is not None)
        self.save_if_due(self.frames(), last=last)

    def save_if_due(self, frames: int, last: bool = False) -> bool:
        """Save if an interval has passed at ``frames``, or if ``last`` (the run's last batch, or a
        stop request); whether it saved."""
        if self.next_at is None:
            if self.frames is None:
                raise RuntimeError("Checkpointer.start(frames) first: the first save is one interval after the run's start")
            self.start()
        if frames >= self.next_at or last:
            self.save()
            self.next_at = (frames // self.interval + 1) * self.interval
            return True
        return False

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: Mapping) -> None:
        pass

    def start(self, frames: int | None = None) -> None:
        """The first save is one interval after the frames the run starts (or resumes) from."""
        frames = self.frames() if frames is None else frames
        self.next_at = (frames // self.interval + 1) * self.interval

    def __call__(self, batch=None) -> None:
        self.maybe_save()

    def register(self, trainer: Trainer, name: str = "checkpointer", *, after: Evaluation | None = None) -> None:
        """At ``post_steps_log``, after the evaluation ``after`` (which must be registered on
        ``trainer`` already, or this raises): a run resumed from the checkpoint neither repeats
        nor skips that batch's evaluation."""
        if after is not None and after._trainer is not trainer:
            raise ValueError("register the Evaluation on this trainer before the Checkpointer that follows it: the "
                             "checkpoint of a batch must hold that batch's evaluation")
        self._trainer = trainer
        if self.frames is None:
            self.frames = lambda: trainer.collected_frames
        trainer.register_op("setup", self.start)
        trainer.register_op("post_steps_log", self)
        trainer.register_op("shutdown", self.freeze)  # before the Trainer shuts the collector down


class ReplayFill(TrainerHookBase):
    """Put each collected batch, flattened, into a replay buffer (``batch_process``), as it came.

    TorchRL's ``ReplayBufferTrainer.extend`` (``flatten_tensordicts=True``) sets
    ``batch["next", "truncated"][..., -1] = True`` to mark the batch's ends, but on the
    collector's ``[num_envs, T, 1]`` flags that index is the trailing singleton: it marks every
    transition truncated, in the collector's batch too. TD3Loss reads ``terminated`` only, but a
    buffer whose flags are wrong misleads anything that reads them.
    """

    def __init__(self, buffer) -> None:
        self.buffer = buffer

    def __call__(self, batch) -> None:
        self.buffer.extend(batch.reshape(-1))

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: Mapping) -> None:
        pass

    def register(self, trainer: Trainer, name: str = "replay_fill") -> None:
        trainer.register_op("batch_process", self)


class ReplayWarmup(TrainerHookBase):
    """Hold the updates back until ``buffer`` holds ``frames`` transitions, and sample the
    minibatches from it: :meth:`register` adds the gate and then TorchRL's
    ``ReplayBufferTrainer(buffer).sample`` at ``process_optim_batch``, in that order (the gate
    ends a batch's optimisation loop with ``StopIteration``, the Trainer's way, while the buffer
    is short). A fresh run needs the gate only with no random frames at the start; a resumed run
    whose buffer was not saved refills it with the restored policy."""

    def __init__(self, buffer, frames: int) -> None:
        self.buffer, self.frames = buffer, frames

    def __call__(self, batch):
        if len(self.buffer) < self.frames:
            raise StopIteration
        return None

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: Mapping) -> None:
        pass

    def register(self, trainer: Trainer, name: str = "replay_warmup") -> None:
        trainer.register_op("process_optim_batch", self)
        trainer.register_op("process_optim_batch", ReplayBufferTrainer(self.buffer).sample)


class FrameRate(TrainerHookBase):
    """Frames collected per second since the training loop started (a resumed run counts from
    its resumption): ``begin(frames)`` starts the clock, ``rate(frames)`` reads it; on a Trainer,
    registered at ``setup``, both read the Trainer's frames."""

    def __init__(self) -> None:
        self._trainer: Trainer | None = None
        self.start = self.start_frames = None
        self.frames = 0

    def begin(self, frames: int | None = None) -> None:
        self.frames = self._trainer.collected_frames if frames is None else frames
        self.start, self.start_frames = time.perf_counter(), self.frames

    def rate(self, frames: int | None = None) -> float:
        if self.start is None:
            return float("nan")
        if frames is not None:
            self.frames = frames
        elif self._trainer is not None:
            self.frames = self._trainer.collected_frames
        if self.frames == self.start_frames:  # nothing collected yet (or a run resumed at its end)
            return float("nan")
        return (self.frames - self.start_frames) / max(time.perf_counter() - self.start, 1e-9)

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: Mapping) -> None:
        pass

    def register(self, trainer: Trainer, name: str = "frame_rate") -> None:
        self._trainer = trainer
        trainer.register_op("setup", self.begin)


# ----------------------------------------------------------------- state adapters
class _LiveState:
    """The state of an object the collector owns, read live; after ``snapshot()``, the state of
    that moment (the Trainer shuts the collector and its envs down when its loop ends)."""

    def __init__(self, target, read, write) -> None:
        self.target, self._read, self._write, self._snapshot = target, read, write, None

    def snapshot(self) -> None:
        self._snapshot = self._read(self.target)

    def state_dict(self) -> dict:
        return self._snapshot if self._snapshot is not None else self._read(self.target)

    def load_state_dict(self, state: Mapping) -> None:
        self._write(self.target, state)


class EnvState(_LiveState):
    """Every copy's physics, step counter and generator and the transforms' state
    (:func:`gnnpolicy.training.env_state`)."""

    def __init__(self, env) -> None:
        super().__init__(env, env_state, load_env_state)


class CollectorState(_LiveState):
    """The tensordict a one-process TorchRL ``Collector`` steps from next (the episodes in progress)."""

    def __init__(self, collector) -> None:
        super().__init__(collector, collector_state, load_collector_state)


class FirstCritic:
    """The trained weights of the first Q network of a TorchRL loss with an ensemble of them
    (``TD3Loss``: ``loss.qvalue_network_params[0]``), as a state dict of ``qvalue``, the module
    the loss was built from (its own parameters are not the trained ones); called, it runs that
    network. Loading is left to the loss's own state dict, which holds every critic."""

    def __init__(self, loss, qvalue: nn.Module) -> None:
        self.loss, self.qvalue = loss, qvalue

    def __call__(self, tensordict):
        """The first Q network's ``state_action_value`` for ``tensordict``'s observation and action."""
        with self.loss.qvalue_network_params[0].to_module(self.qvalue):
            return self.qvalue(tensordict)

    def state_dict(self) -> dict:
        with self.loss.qvalue_network_params[0].to_module(self.qvalue):
            return copy.deepcopy(self.qvalue.state_dict())

    def load_state_dict(self, state: Mapping) -> None:
        pass


class RNGState:
    """Python's, numpy's and torch's global generators."""

    def state_dict(self) -> dict:
        return rng_state()

    def load_state_dict(self, state: Mapping) -> None:
        set_rng_state(state)


def stop_reason(trainer: Trainer) -> str | None:
    """Why ``trainer.train()`` returned early (a signal under ``trainer.stop_on_signal()``), or ``None``."""
    return trainer_stop_reason(trainer)
