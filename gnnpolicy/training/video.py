"""A deterministic evaluation episode as a video, through TorchRL's ``VideoRecorder`` and the
run's logger (``CSVLogger(video_format="mp4")`` writes MP4 files with ``torchcodec``, which needs
FFmpeg's libraries: ``pip install -e ".[video]"`` and ``apt-get install ffmpeg``).

Frames are rendered off-screen by MuJoCo (``MUJOCO_GL=egl``; the recipes set it unless the
shell did) with the off-screen buffer sized to the image and shadows off, far faster than MuJoCo's
defaults on a software renderer. A
``mujoco.Renderer`` owns a GL context that is current on one thread: it is made and used in
the calling thread, and closed before returning.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.envs.utils import step_mdp
from torchrl.record import VideoRecorder

__all__ = ["record_episode", "logged_video"]


@torch.no_grad()
def record_episode(env, policy, logger, *, tag: str = "eval_video", step: int = 0, max_steps: int = 1000,
                   width: int = 320, height: int = 240, fps: int | None = None, distance: float = 6.0) -> int:
    """Run one deterministic episode of ``policy`` on the first robot of ``env`` (a
    :func:`gnnpolicy.make_env` env; use ``num_envs=1``), render every step with a camera that
    follows the robot's root body (or the robot's ``VIDEO_CAMERA``, a camera of its model), and log the frames as one video ``tag`` at ``step`` through
    ``logger`` (a TorchRL logger). ``fps``: default real time (one frame per env step).
    Returns the number of frames.

    Example:
        >>> import os, tempfile, gnnpolicy
        >>> from torchrl.envs.utils import RandomPolicy
        >>> from torchrl.record.loggers import CSVLogger
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=1, normalize=None, seed=0)
        >>> with tempfile.TemporaryDirectory() as tmp:  # doctest: +SKIP
        ...     logger = CSVLogger("logs", log_dir=tmp)  # .pt videos; video_format="mp4" for MP4
        ...     record_episode(env, RandomPolicy(env.action_spec), logger, max_steps=5, width=64, height=48)
        6
    """
    if max_steps < 1 or width < 1 or height < 1:
        raise ValueError(f"max_steps, width and height must be positive, got {max_steps}, {width}, {height}")
    robot = env.base_env.envs[0].unwrapped
    model = robot.model
    # The off-screen buffer as large as the image, and no shadows: the two settings that decide
    # the render speed here (see the module's docstring).
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    model.vis.quality.shadowsize = 0
    camera = getattr(robot, "VIDEO_CAMERA", None)  # a fixed-base robot's own camera (the reaching tasks')
    if camera is None:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        camera.trackbodyid = 1 if model.nbody > 1 else 0
        camera.distance, camera.elevation, camera.azimuth = distance, -25.0, 90.0
    recorder = VideoRecorder(logger, tag=tag, in_keys=["pixels"], skip=1,
                             fps=fps if fps is not None else max(1, round(1 / robot.dt)))
    renderer = mujoco.Renderer(model, height, width)
    frames = 0
    try:
        def record():
            nonlocal frames
            # read through ``envs`` every frame: a batched env brings its copies' MjData up to date then
            renderer.update_scene(env.base_env.envs[0].unwrapped.data, camera=camera)
            recorder(TensorDict({"pixels": torch.from_numpy(renderer.render().copy())}, []))
            frames += 1

        device = next(iter(policy.parameters()), torch.empty(0)).device if hasattr(policy, "parameters") else "cpu"
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.reset()
            record()
            for _ in range(max_steps):
                out = env.step(policy(td.to(device)).to(env.device))
                record()  # before any reset: the episode's last frame
                if out["next", "done"].reshape(-1)[0]:
                    break
                td = step_mdp(out)
        recorder.dump(step=step)
    finally:
        renderer.close()
    return frames


def logged_video(logger, tag: str, step: int) -> Path | None:
    """The file a CSV logger wrote for video ``tag`` at ``step``
    (``<run>/logs/videos/<tag>_<step>.mp4``, or ``.pt``); None for other loggers or none written."""
    videos = Path(getattr(getattr(logger, "experiment", None), "log_dir", "") or "") / "videos"
    found = sorted(videos.glob(f"{tag}_{step}.*")) if videos.is_dir() else []
    return found[0] if found else None
