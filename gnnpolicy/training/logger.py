"""The run's TorchRL logger; a resumed run's logs keep the steps up to its checkpoint only.

A run killed between two checkpoints logged steps that its resumed run logs again. Before the
resumed run logs anything, CSV files lose their rows after the checkpoint
(:func:`gnnpolicy.training.drop_scalars_after`) and TensorBoard drops its events after it
(``SummaryWriter(purge_step=...)``), so each step appears once in either.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torchrl.record.loggers import CSVLogger, Logger, get_logger
from torchrl.record.loggers.tensorboard import TensorboardLogger

from gnnpolicy.training.scalars import drop_scalars_after
from gnnpolicy.training.run_dir import check_logger

__all__ = ["log_scalars", "make_logger", "check_video", "close_logger", "PurgingTensorboardLogger"]


class PurgingTensorboardLogger(TensorboardLogger):
    """TorchRL's ``TensorboardLogger`` whose ``SummaryWriter`` purges the events at and after
    ``purge_step`` (TensorBoard hides them once the writer logs again)."""

    def __init__(self, exp_name: str, log_dir: str, purge_step: int | None = None) -> None:
        self._purge_step = purge_step
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(log_dir=str(os.path.join(self.log_dir, self.exp_name)), purge_step=self._purge_step)


def check_video(backend: str) -> None:
    """Raise unless ``backend`` can write the video of ``eval.video=true``: CSV writes MP4 files
    through ``torchcodec`` (the ``video`` extra), which needs FFmpeg's shared libraries.

    torchcodec may import without FFmpeg and load its libraries only when a ``VideoEncoder`` is
    made, so this imports it and encodes two blank frames: a run learns at its start, not after its
    training, that it cannot write its video.
    """
    if backend != "csv":
        raise ValueError(f"eval.video=true writes MP4 files with logger.backend=csv; logger.backend={backend} "
                         "does not record videos here")
    try:
        from torchcodec.encoders import VideoEncoder
    except ImportError as err:
        raise ValueError("eval.video=true needs torchcodec (`pip install -e \".[video]\"`) and FFmpeg's libraries "
                         f"(`apt-get install ffmpeg`): {_first_lines(err)}") from None
    except Exception as err:  # noqa: BLE001 - RuntimeError/OSError: no FFmpeg (torchcodec < 1.0), or another torch's build
        raise ValueError("eval.video=true: torchcodec does not load: FFmpeg's shared libraries are missing "
                         "(`apt-get install ffmpeg`) or this torchcodec was built for another torch "
                         f"(`pip install -e \".[video]\"`): {_first_lines(err)}") from None
    try:
        VideoEncoder(frames=torch.zeros(2, 3, 16, 16, dtype=torch.uint8), frame_rate=30).to_tensor("mp4")
    except Exception as err:  # noqa: BLE001 - torchcodec raises RuntimeError (or OSError) when FFmpeg is missing
        raise ValueError("eval.video=true needs FFmpeg's shared libraries for torchcodec (`apt-get install ffmpeg`): "
                         f"{_first_lines(err)}") from None


def _first_lines(err: BaseException, lines: int = 4) -> str:
    return " ".join(line.strip() for line in str(err).splitlines()[:lines] if line.strip())


def make_logger(backend: str, run_dir: str | os.PathLike, *, resumed_at: int | None = None,
                video: bool = False) -> Logger:
    """A TorchRL logger writing under ``<run_dir>/logs``: ``"csv"``, ``"tensorboard"`` or ``"wandb"``.

    ``resumed_at``: the frames of the checkpoint a resumed run goes on from; what was logged
    after it is dropped (CSV rows) or purged (TensorBoard events). W&B runs are not trimmed.
    ``video``: CSV videos are MP4 files (:func:`check_video`), else TorchRL's ``.pt`` tensors.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     logger = make_logger("csv", tmp)
        ...     logger.log_scalar("eval/return_mean", 1.5, step=100)
        ...     sorted(p.name for p in (Path(tmp) / "logs" / "scalars").rglob("*.csv"))
        ['return_mean.csv']
    """
    check_logger(backend)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if backend == "tensorboard":
        return PurgingTensorboardLogger("logs", str(run_dir), purge_step=None if resumed_at is None else resumed_at + 1)
    if backend == "csv":
        if resumed_at is not None:
            drop_scalars_after(run_dir / "logs", resumed_at)
        logger = CSVLogger("logs", log_dir=str(run_dir), video_format="mp4" if video else "pt")
        for name in ("videos", "texts"):  # made empty up front; a video or text makes its folder when written
            folder = run_dir / "logs" / name
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        return logger
    return get_logger(backend, logger_name=str(run_dir), experiment_name="logs")


def log_scalars(logger: Logger, scalars: dict | None, step: int) -> None:
    """Log each of ``scalars`` (``None``: nothing) at ``step``."""
    for key, value in (scalars or {}).items():
        logger.log_scalar(key, value, step=step)


def close_logger(logger) -> None:
    """Finish what ``logger`` holds open: a W&B run (``finish``) or a TensorBoard writer
    (``close``), so that the next logger of the same process starts its own; CSV files are
    written row by row and hold nothing open."""
    experiment = getattr(logger, "experiment", None)
    for method in ("finish", "close"):
        if callable(getattr(experiment, method, None)):
            getattr(experiment, method)()
            return
