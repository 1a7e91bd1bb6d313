"""What every recipe checks before it writes anything: the logger, the device, the run folder."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import torch

from gnnpolicy.training.checkpoint import stopped_before_first_checkpoint

__all__ = ["LOGGER_PACKAGES", "check_logger", "resolve_device", "new_run_dir", "resumed_run_dir"]

#: TorchRL logger backends the recipes offer, and the package each needs.
LOGGER_PACKAGES = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb"}


def check_logger(backend: str) -> None:
    """Raise unless ``backend`` is a logger the recipes offer and its package is installed."""
    if backend not in LOGGER_PACKAGES:
        raise ValueError(f"logger.backend={backend!r}; allowed: {', '.join(LOGGER_PACKAGES)}")
    package = LOGGER_PACKAGES[backend]
    if package and importlib.util.find_spec(package) is None:
        raise ValueError(f"logger.backend={backend} needs `pip install {package}`")


def resolve_device(name: str) -> torch.device:
    """``"auto"`` (CUDA when present, else the CPU), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name != "cpu" and not name.startswith("cuda"):
        raise ValueError(f"device={name!r}; allowed: auto, cpu, cuda, cuda:N")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={name} but torch sees no CUDA device; use device=auto or cpu")
    return torch.device(name)


def new_run_dir(path: str | os.PathLike) -> Path:
    """The folder of a new run; raises if it already holds something (a run is never overwritten,
    and TorchRL's CSV logger would append to the old rows). Creates nothing."""
    path = Path(path)
    if path.exists() and any(path.iterdir()):
        if stopped_before_first_checkpoint(path):
            raise ValueError(f"the run folder {path} holds only the logs of a run stopped before its first checkpoint "
                             "(there is nothing to resume): delete it to start that run again, or pass logger.dir=... "
                             "for a new one")
        raise ValueError(f"the run folder {path} is not empty: pass resume={path} to continue that run, "
                         "or logger.dir=... for a new one")
    return path


def resumed_run_dir(resume: str | os.PathLike) -> Path:
    """The folder of the run that ``resume`` (a run folder or its checkpoint file) continues."""
    resume = Path(resume)
    return resume if resume.is_dir() else resume.parent


def import_recipe(path: str | os.PathLike):
    """A recipe file (``recipes/ppo_centipede.py``) imported as a module, for benchmarks and tests
    that build its parts (``recipe.build(cfg, device)``) or run it (``recipe.main([...])``).
    It is registered under its file name, so its dataclasses resolve their annotations; a recipe
    already imported from the same file is that module (a second copy would replace the first's
    registration, and the first's configs would then fail their type checks)."""
    path = Path(path).resolve()
    loaded = sys.modules.get(path.stem)
    if loaded is not None and getattr(loaded, "__file__", None) and Path(loaded.__file__).resolve() == path:
        return loaded
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module
