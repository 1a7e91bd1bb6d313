"""Checkpoints written atomically and checked when read: a run killed at any moment keeps its
last whole checkpoint, and a damaged file is refused instead of trained on.

A checkpoint holds tensors and plain Python values only, and is loaded with
``torch.load(weights_only=True)``: a checkpoint someone hands you cannot run code. After
``torch.save``'s bytes comes a trailer, :data:`CHECKSUM_MARK` and the SHA-256 of those bytes
(torch's own zip reader ignores it, so ``torch.load`` still reads the file); a file whose bytes
no longer match is refused by :func:`load_checkpoint`.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import random
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

__all__ = ["CHECKSUM_MARK", "DamagedCheckpoint", "save_checkpoint", "load_checkpoint", "verify_checkpoint", "rng_state", "set_rng_state"]

#: What precedes the SHA-256 digest at the end of a checkpoint file.
CHECKSUM_MARK = b"gnnpolicy-sha256"
_TRAILER = len(CHECKSUM_MARK) + 32
_CHUNK = 1 << 22


class DamagedCheckpoint(ValueError):
    """A checkpoint file whose bytes are not those that were written (changed, cut short)."""


def _sha256(f, size: int) -> bytes:
    digest, left = hashlib.sha256(), size
    while left > 0:
        chunk = f.read(min(_CHUNK, left))
        if not chunk:
            break
        digest.update(chunk)
        left -= len(chunk)
    return digest.digest()


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file in the same folder, its checksum after it, fsync, then
    rename over ``path``.

    The rename is atomic on POSIX: readers see the old or the new checkpoint, never half of one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w+b") as f:
            torch.save(state, f)
            f.flush()
            size = f.tell()
            f.seek(0)
            digest = _sha256(f, size)
            f.seek(size)
            f.write(CHECKSUM_MARK + digest)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def verify_checkpoint(path: str | os.PathLike) -> bool:
    """Check a checkpoint file's bytes against its checksum: ``True`` when they match, ``False``
    for a file without one (written by another program or an older gnnpolicy); raises
    :class:`DamagedCheckpoint`, naming the file, when they do not match."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        if size >= _TRAILER:
            f.seek(size - _TRAILER)
            trailer = f.read(_TRAILER)
        else:
            trailer = b""
        if not trailer.startswith(CHECKSUM_MARK):
            return False
        f.seek(0)
        if _sha256(f, size - _TRAILER) != trailer[len(CHECKSUM_MARK):]:
            raise DamagedCheckpoint(f"{path} is damaged: its bytes do not match the checksum written with it (the file "
                                    "changed after it was written); it is not loaded. Start the run again, or use a copy of "
                                    "the file that is whole")
    return True


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load a checkpoint file, or the ``checkpoint.pt`` inside a run folder (``weights_only``),
    after checking its checksum (:func:`verify_checkpoint`); a damaged, cut-short or unreadable
    file raises a ``ValueError`` naming it."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoint.pt"
    if not path.exists():
        stopped_early = path.name == "checkpoint.pt" and path.parent.is_dir() and (path.parent / "logs").is_dir() and \
            {p.name for p in path.parent.iterdir()} <= {"logs", "best.pt"}
        raise FileNotFoundError(f"no checkpoint at {path}" + (
            ": the run stopped before its first checkpoint (there is nothing to resume); delete "
            f"{path.parent} and start it again" if stopped_early else ""))
    verified = verify_checkpoint(path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        raise ValueError(
            f"{path} holds objects other than tensors and plain values, so it is not loaded (a checkpoint "
            f"must not run code; gnnpolicy's checkpoints hold only those). Refused: {err}"
        ) from None
    except (RuntimeError, EOFError, OSError) as err:  # torch's zip reader: cut short, not a checkpoint
        raise DamagedCheckpoint(f"{path} cannot be read as a torch checkpoint (cut short, or not one): "
                                f"{str(err).splitlines()[0]}") from None
    if not verified:
        warnings.warn(f"{path} has no checksum (written by another program or an older gnnpolicy): loaded "
                      "without an integrity check", stacklevel=2)
    return state


def rng_state() -> dict:
    """The states of Python's, numpy's and torch's global generators (plain values and tensors)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }


def set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
