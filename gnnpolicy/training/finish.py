"""The end of a run: the final and the best policy evaluated on the same episodes, the figure
and ``summary.json``."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from collections.abc import Callable
from pathlib import Path

from gnnpolicy.training import seeds
from gnnpolicy.training.guard import NonFiniteError, check_finite
from gnnpolicy.training.hooks import BestPolicy, Evaluation
from gnnpolicy.training.scalars import strict_json
from gnnpolicy.training.plotting import plot_reward_curves

__all__ = ["finish_run", "final_evaluation", "final_video", "robot_evaluations", "write_summary"]


def final_evaluation(evaluation: Evaluation, best: BestPolicy | None, make_env: Callable[[], object], *,
                     frames: int, seed: int, logger=None) -> dict:
    """Evaluate the current policy and the best one so far on the same episodes (``make_env()``:
    one episode per sub-env, seeded ``seed`` for both), record the final point in
    ``evaluation.curve``, and keep in ``best`` (``best.pt``) whichever scored higher, the final
    policy on a tie. The final point goes to ``logger`` (a TorchRL logger) as the evaluations
    during training do, with the final policy's falls and action saturation on those episodes
    (``eval_diagnostics`` in the summary; the Q estimate is left to the training evaluations).
    Returns the summary's evaluation entries. A run killed after the checkpoint that holds its
    final evaluation is not evaluated again: that evaluation is returned as it was recorded."""
    env = make_env()

    def entries(mean: float, std: float) -> dict:
        out = {"eval_return_mean": mean, "eval_return_std": std, "eval_episodes": int(env.batch_size[0])}
        if evaluation.final_diagnostics:  # absent from a checkpoint written before they were kept
            out["eval_diagnostics"] = {k.removeprefix("eval/"): v for k, v in evaluation.final_diagnostics.items()}
        return out if best is None else {**out, "best_eval_return_mean": best.best["return_mean"],
                                         "best_eval_return_std": best.best["return_std"],
                                         "best_eval_frames": best.best["frames"]}

    try:
        if evaluation.final_at == frames and evaluation.curve and (best is None or best.best):
            return entries(*evaluation.curve[-1][1:])
        if env.normalizer is not None:
            env.normalizer.freeze()
        mean, std = evaluation.run(env)
        by_robot = {f"eval/return_mean_{name}": value for name, value in evaluation.by_robot.items()}
        check_finite({"final eval/return_mean": mean, "final eval/return_std": std, **by_robot}, frames=frames)
        evaluation.final_diagnostics = dict(evaluation.diagnostics)  # before the best policy's run replaces them
        for name, value in {**evaluation.record(frames, mean, std), **by_robot, **evaluation.final_diagnostics}.items():
            if logger is not None:
                logger.log_scalar(name, value, step=frames)
        evaluation.final_at = frames
        if best is None:
            return entries(mean, std)
        if best.best:
            env.set_seed(seed)
            best.best["return_mean"], best.best["return_std"] = evaluation.run(
                env, best.policy(), best.best["normalizer"] or None)
            check_finite({"final eval/return_mean of best.pt": best.best["return_mean"]}, frames=frames)
        if not best.best or mean >= best.return_mean:
            best.keep(frames, mean, std, evaluation.statistics() if evaluation.statistics else None)
        else:
            best.save()
        return entries(mean, std)
    finally:
        env.close()


def robot_evaluations(evaluation: Evaluation, spec: dict, *, episodes: int, seed: int) -> dict:
    """A policy of several robots (``spec["bodies"]``, :func:`gnnpolicy.make_mixed_env`) evaluated
    on each robot alone, its weights in that robot's own GGNN actor, with the training env's
    per-type statistics: ``{name: {"return_mean", "return_std", "episodes"}}``, ``episodes``
    deterministic episodes each, seeded ``seed``."""
    from gnnpolicy.training.agent import build_agent

    out = {}
    for body in spec["bodies"]:
        env, actor, _ = build_agent({**spec, "bodies": None, "env_kwargs": body}, num_envs=episodes, seed=seed)
        try:
            actor.load_state_dict(evaluation.policy.state_dict())
            if env.normalizer is not None:
                env.normalizer.freeze()
            mean, std = evaluation.run(env, actor.to(next(evaluation.policy.parameters()).device))
            if not math.isfinite(mean):
                raise NonFiniteError(f"the final evaluation on {env.graph.name} alone returned {mean}: an episode's reward "
                                     "went non-finite; the summary is not written (the checkpoint is whole)")
            out[env.graph.name] = {"return_mean": mean, "return_std": std, "episodes": episodes}
        finally:
            env.close()
    return out


def final_video(evaluation: Evaluation, make_env: Callable[[], object], logger, *, frames: int, width: int = 320,
                height: int = 240) -> Path | None:
    """One deterministic episode of ``evaluation.policy`` on ``make_env()`` (one robot, with the
    training env's statistics, frozen) as a video through TorchRL's ``VideoRecorder`` and
    ``logger``, at step ``frames`` (:func:`gnnpolicy.training.video.record_episode`). Returns the
    file the logger wrote when it is a CSV logger (``<run>/logs/videos/eval_video_<frames>.mp4``)."""
    from gnnpolicy.training.video import logged_video, record_episode

    env = make_env()
    try:
        if env.normalizer is not None:
            env.normalizer.load_state_dict(evaluation.statistics())
            env.normalizer.freeze()
        record_episode(env, evaluation.policy, logger, step=frames, max_steps=evaluation.max_steps, width=width,
                       height=height)
    finally:
        env.close()
    return logged_video(logger, "eval_video", frames)


def write_summary(run_dir: str | os.PathLike, summary: dict, *, curve, train_curve, title: str) -> dict:
    """``summary.json`` (``summary``, the evaluation ``curve`` and the ``train_curve`` of training
    episodes, each a list of ``(frames, mean, std)``) and ``reward_curve.png`` in ``run_dir``;
    returns what was written."""
    run_dir = Path(run_dir)
    plot_reward_curves({"evaluation (deterministic)": curve, "training episodes": train_curve},
                       run_dir / "reward_curve.png", title=title, ylabel="return")
    full = {**summary, "curve": [list(p) for p in curve], "train_curve": [list(p) for p in train_curve]}
    (run_dir / "summary.json").write_text(strict_json(full, indent=2))
    return full


def finish_run(*, run_dir: str | os.PathLike, spec: dict, evaluation: Evaluation, episodes, best: BestPolicy,
               checkpointer, logger, frames: int, fps: float, seed: int, final_episodes: int, video: bool, title: str,
               summary: Mapping | Callable[[], Mapping], build_env: Callable) -> dict:
    """What every run does after its last batch: the final and the best policy on the same
    ``final_episodes`` episodes (seeded ``seed + seeds.FINAL``), the checkpoint again with that
    evaluation, the video (``video``: one episode seeded ``seed + seeds.VIDEO``), ``summary.json``
    (``summary``, or what ``summary()`` gives after the video, with the evaluations, frames, fps and
    video; for a policy of several robots,
    ``eval_by_robot``: each robot alone, :func:`robot_evaluations`) and the figure. Returns the summary."""
    final = final_evaluation(evaluation, best, lambda: build_env(spec, num_envs=final_episodes, seed=seed + seeds.FINAL),
                             frames=frames, seed=seed + seeds.FINAL, logger=logger)
    checkpointer.save()  # with the final evaluation in its curve
    path = final_video(evaluation, lambda: build_env(spec, num_envs=1, seed=seed + seeds.VIDEO), logger,
                       frames=frames) if video else None
    by_robot = {"eval_by_robot": robot_evaluations(evaluation, spec, episodes=final_episodes, seed=seed + seeds.FINAL)
                } if spec.get("bodies") else {}
    summary = summary() if callable(summary) else summary
    out = write_summary(run_dir, {**final, **summary, **by_robot, "frames": frames, "fps": fps,
                                  "video": None if path is None else str(path)},
                        curve=evaluation.curve, train_curve=episodes.curve, title=title)
    print(strict_json({k: v for k, v in out.items() if k not in ("curve", "train_curve")}), flush=True)
    return out
