"""A trained run on another robot: its zero-shot return, and the frames fine-tuning needs to reach a return."""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

import torch

from gnnpolicy.training.agent import Run, build_env, transfer_policy
from gnnpolicy.training.guard import NonFiniteError
from gnnpolicy.training.evaluation import evaluate_episodes

__all__ = ["robot_spec", "zero_shot", "zero_shot_video", "frames_to_reach"]


def robot_spec(spec: dict, env_id: str, env_kwargs: dict) -> dict:
    """The agent spec ``spec`` (of :func:`~gnnpolicy.training.agent_spec`) with another robot: its
    networks, normalisation and time limit, on ``env_id`` made with ``env_kwargs`` (one robot, also
    when ``spec`` is of several)."""
    return {**spec, "env_id": env_id, "env_kwargs": dict(env_kwargs), "bodies": None}


def zero_shot(run: Run, spec: dict, *, episodes: int = 100, max_steps: int = 1000, seed: int = 0,
              mlpaa: bool = True, progress: str | None = None) -> dict:
    """``run``'s policy, moved as it is to the robot of ``spec`` (:func:`robot_spec`;
    :func:`~gnnpolicy.transfer_policy`, an MLP by MLPAA when ``mlpaa``, the normaliser's
    statistics carried over and frozen), on ``episodes`` deterministic episodes (one per env,
    seeded ``seed``): ``{"return_mean", "return_std", "episodes", "terminated_episodes",
    "length_mean", "returns", "lengths", "terminated"}``; ``terminated_episodes`` counts the
    episodes that ended by termination (a Centipede's fall) before the time limit.
    ``progress``: a progress bar of the finished episodes with this label.

    Example:
        >>> run = gnnpolicy.load_run("runs/ppo_centipede/ggnn-mlp-critic-Centipede-6-s0")  # doctest: +SKIP
        >>> spec = robot_spec(run.checkpoint["agent"], *gnnpolicy.training.centipede(8)[:2])  # doctest: +SKIP
        >>> zero_shot(run, spec)["return_mean"]  # doctest: +SKIP
    """
    if episodes < 1:
        raise ValueError(f"episodes={episodes}: at least 1")
    with _moved(run, spec, num_envs=episodes, seed=seed, mlpaa=mlpaa) as (env, actor):
        out = evaluate_episodes(env, actor, max_steps, progress=progress)
    returns = out["returns"]
    if not torch.isfinite(returns).all():
        raise NonFiniteError(f"the zero-shot evaluation on {spec.get('env_id', 'the target')} returned "
                             f"{returns[~torch.isfinite(returns)][:3].tolist()} for some episodes: a reward went "
                             "non-finite; nothing is written")
    return {"return_mean": returns.mean().item(), "return_std": returns.std(correction=0).item(),
            "episodes": episodes, "terminated_episodes": int(out["terminated"].sum()),
            "length_mean": out["lengths"].float().mean().item(), "returns": returns.tolist(),
            "lengths": out["lengths"].tolist(), "terminated": out["terminated"].tolist()}


def zero_shot_video(run: Run, spec: dict, logger, *, max_steps: int = 1000, seed: int = 0, mlpaa: bool = True,
                    tag: str = "zero_shot_video", width: int = 320, height: int = 240) -> Path | None:
    """One deterministic episode of ``run``'s policy moved to the robot of ``spec`` (as
    :func:`zero_shot` moves it) as a video through ``logger`` (a TorchRL logger; MP4 with
    ``make_logger(..., video=True)``), at step 0 (:func:`gnnpolicy.training.video.record_episode`).
    Returns the file a CSV logger wrote (``<run>/logs/videos/<tag>_0.mp4``), else None."""
    from gnnpolicy.training.video import logged_video, record_episode

    with _moved(run, spec, num_envs=1, seed=seed, mlpaa=mlpaa) as (env, actor):
        record_episode(env, actor, logger, tag=tag, step=0, max_steps=max_steps, width=width, height=height)
    return logged_video(logger, tag, 0)


@contextmanager
def _moved(run: Run, spec: dict, *, num_envs: int, seed: int, mlpaa: bool):
    """An env of ``spec``'s robot and ``run``'s policy moved onto it (statistics frozen); the env closed after."""
    env = build_env(spec, num_envs=num_envs, seed=seed)
    try:
        yield env, transfer_policy(run.actor, env, normalizer=run.normalizer, mlpaa=mlpaa)
    finally:
        env.close()


def frames_to_reach(curve: Sequence[Sequence[float]], target: float, start: float | None = None) -> int | None:
    """The frames of the first evaluation in ``curve`` (``(frames, mean, ...)`` rows, in order)
    whose mean return reaches ``target``; 0 when ``start`` (the return before any training, e.g.
    the zero-shot one) already does; None when none does."""
    if start is not None and start >= target:
        return 0
    for frames, mean, *_ in curve:
        if mean >= target:
            return int(frames)
    return None
