"""Running a recipe as a child process: how a study or the transfer recipe runs another recipe
without importing it (each recipe stays a script that reads as its algorithm, with its own
config), as a sweep launcher would."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from gnnpolicy.training.checkpoint import BEFORE_FIRST_CHECKPOINT
from gnnpolicy.training.config import CHECK_FLAG

__all__ = ["RecipeFailed", "RecipeRefused", "all_finished", "check_recipe", "run_recipe", "keep_or_resume"]

#: Exit statuses of a run stopped by a signal after its checkpoint (``exit_status``).
STOPPED_STATUSES = (128 + signal.SIGINT, 128 + signal.SIGTERM)


class RecipeRefused(ValueError):
    """A recipe's ``--check`` refused the overrides; ``message`` is the recipe's own words."""

    def __init__(self, text: str, message: str) -> None:
        super().__init__(text)
        self.message = message


class RecipeFailed(RuntimeError):
    """A recipe run as a child process ended with an error (its own message is in its output above)."""


def check_recipe(script: str | os.PathLike, overrides: Sequence[str]) -> None:
    """Run ``script``'s checks of ``overrides`` (its ``--check``: nothing is written) and raise
    :class:`RecipeRefused` (a ``ValueError``) with the recipe's own message when it refuses them
    (the overrides themselves only when short)."""
    done = subprocess.run([sys.executable, str(script), *overrides, CHECK_FLAG], capture_output=True, text=True)
    if done.returncode != 0:
        lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
        errors = [line for line in lines if line.startswith(("ValueError:", "FileNotFoundError:", "KeyError:"))]
        message = (errors or lines or [f"exit status {done.returncode}"])[-1].removeprefix("ValueError: ")
        # the overrides when short, without the folder a check is given (a temporary one); a long
        # list (a fine-tuning's every key) would bury the message
        given = " ".join(arg for arg in overrides if not arg.startswith("logger.dir="))
        raise RecipeRefused(f"{Path(script).name} refuses {given}: {message}" if len(given) <= 200
                            else f"{Path(script).name} refuses: {message}", message)


def all_finished(run_dirs: Iterable[str | os.PathLike]) -> bool:
    """Whether every one of a study's runs has finished (its ``summary.json``): then no run starts,
    and the recipe's check of the study's overrides (a child process) is skipped unless
    ``--check`` asks for it."""
    return all((Path(d) / "summary.json").exists() for d in run_dirs)


def run_recipe(script: str | os.PathLike, overrides: Sequence[str]) -> int:
    """Run ``script`` with ``overrides`` in a child process and return its exit status (128 + the
    signal when killed by one). SIGINT and SIGTERM that reach this process are passed on to the
    child, which checkpoints and stops (130 or 143), instead of ending this process first."""
    child = subprocess.Popen([sys.executable, str(script), *overrides], start_new_session=True)

    def forward(signum, _frame):
        child.send_signal(signum)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        status = child.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 128 - status if status < 0 else status


def keep_or_resume(script: str | os.PathLike, run_dir: str | os.PathLike, args: Sequence[str], *,
                   resume_file: str = "checkpoint.pt") -> dict:
    """One run of a recipe: its summary when it finished (``summary.json``), resumed when stopped
    part way (``resume_file`` exists), started again when stopped before its first checkpoint
    (less than one checkpoint interval lost). A run stopped by a signal ends the study with the
    run's status and a message saying how to go on; a failed run raises :class:`RecipeFailed`."""
    run_dir = Path(run_dir)
    if (run_dir / "summary.json").exists():
        return json.loads((run_dir / "summary.json").read_text())
    resumable = (run_dir / resume_file).exists()
    if not resumable and run_dir.exists():
        # what a run writes before its first checkpoint: its logs, a first best.pt and temporary
        # files; anything else is not a stopped run of this study, and is left alone
        others = [p.name for p in run_dir.iterdir() if p.name not in BEFORE_FIRST_CHECKPOINT and not p.name.startswith(".")]
        if others:
            raise ValueError(f"{run_dir} holds {sorted(others)} but no {resume_file}: it is not a run this study "
                             "stopped before its first checkpoint; move it away or pass another dir")
        shutil.rmtree(run_dir)
    status = run_recipe(script, [f"resume={run_dir}"] if resumable else [*args, f"logger.dir={run_dir}"])
    if status in STOPPED_STATUSES:
        print(f"stopped in {run_dir}; run the same command again to go on", flush=True)
        raise SystemExit(status)
    if status != 0 or not (run_dir / "summary.json").exists():
        raise RecipeFailed(f"{Path(script).name} ended with exit status {status} in {run_dir} (its output above)")
    return json.loads((run_dir / "summary.json").read_text())
