"""Checkpoints written atomically and checked when read: a run killed at any moment keeps its
last whole checkpoint, and a damaged file is refused instead of trained on.

A checkpoint holds tensors and plain Python values only, and is loaded with
``torch.load(weights_only=True)``: a checkpoint someone hands you cannot run code. After
``torch.save``'s bytes comes a trailer, :data:`CHECKSUM_MARK` and the SHA-256 of those bytes
(torch's own zip reader ignores it, so ``torch.load`` still reads the file), and the state
itself records that it was written with one (:data:`CHECKSUM_KEY`). :func:`load_checkpoint`
refuses a file whose bytes no longer match, whose trailer is damaged, or that lost its trailer
(cut short at the end).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import random
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

__all__ = ["BEFORE_FIRST_CHECKPOINT", "stopped_before_first_checkpoint", "CHECKSUM_MARK", "CHECKSUM_KEY", "DamagedCheckpoint", "save_checkpoint", "load_checkpoint", "verify_checkpoint", "rng_state", "set_rng_state"]

#: What precedes the SHA-256 digest at the end of a checkpoint file.
CHECKSUM_MARK = b"gnnpolicy-sha256"
#: The entry of a saved state that says its file ends with a checksum (removed again on load).
CHECKSUM_KEY = "gnnpolicy_checksum"
#: What a run folder holds when its run stopped before its first checkpoint: nothing to resume.
BEFORE_FIRST_CHECKPOINT = frozenset({"logs", "best.pt"})
_TRAILER = len(CHECKSUM_MARK) + 32
_ZIP_END = b"PK\x05\x06"  # the signature of a zip file's last record (torch.save writes a zip)
_ZIP_END_SIZE = 22
_CHUNK = 1 << 22


class DamagedCheckpoint(ValueError):
    """A checkpoint file whose bytes are not those that were written (changed, cut short)."""


def stopped_before_first_checkpoint(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` is a run folder whose run stopped before its first checkpoint: it holds its
    logs (and perhaps a first ``best.pt``, and temporary files) and nothing to resume."""
    folder = Path(folder)
    return (folder / "logs").is_dir() and not (folder / "checkpoint.pt").exists() and {
        p.name for p in folder.iterdir() if not p.name.startswith(".")} <= BEFORE_FIRST_CHECKPOINT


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

    The rename is atomic on POSIX: readers see the old or the new checkpoint, never half of one. A
    state that ``torch.load(weights_only=True)`` would refuse (a ``Path``, an object of a class of
    one's own) raises a ``TypeError`` naming the value, and nothing is written: a checkpoint that
    cannot be loaded back is never made.
    """
    if not isinstance(state, dict):
        raise TypeError(f"a checkpoint's state is a dict of tensors and plain values, got {type(state).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w+b") as f:
            torch.save({**state, CHECKSUM_KEY: "sha256"}, f)
            f.flush()
            size = f.tell()
            f.seek(0)
            try:  # what load_checkpoint will do with it
                torch.load(f, weights_only=True, map_location="cpu")
            except pickle.UnpicklingError as err:
                raise TypeError(f"the checkpoint's state holds a value that a weights-only load refuses, so {path} "
                                f"would not load back: {_refused_global(err)} (save tensors and plain values: str for a "
                                "path)") from None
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


def _refused_global(err: Exception) -> str:
    """The part of a weights-only load's error that names what it refused."""
    found = re.search(r"Unsupported global: GLOBAL (\S+)", str(err))
    return f"it holds a {found.group(1)}" if found else str(err).strip().splitlines()[-1]


def verify_checkpoint(path: str | os.PathLike) -> bool:
    """Check a checkpoint file's bytes against its checksum: ``True`` when they match, ``False``
    for a file that ends where its zip archive ends (no checksum: written by another program, an
    older gnnpolicy, or cut exactly there, which :func:`load_checkpoint` tells apart); raises
    :class:`DamagedCheckpoint`, naming the file, when they do not match or the bytes after the
    archive are not a whole checksum trailer."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(max(size - _TRAILER, 0))
        trailer = f.read(_TRAILER)
        if len(trailer) == _TRAILER and trailer.startswith(CHECKSUM_MARK):
            f.seek(0)
            if _sha256(f, size - _TRAILER) != trailer[len(CHECKSUM_MARK):]:
                raise DamagedCheckpoint(f"{path} is damaged: its bytes do not match the checksum written with it (the "
                                        "file changed after it was written); it is not loaded. Start the run again, or "
                                        "use a copy of the file that is whole")
            return True
        tail_start = max(size - (_ZIP_END_SIZE + 0xFFFF + _TRAILER), 0)
        f.seek(tail_start)
        tail = f.read()
    end = tail.rfind(_ZIP_END)
    if end < 0 or end + _ZIP_END_SIZE > len(tail):
        return False  # not a zip (torch's legacy format, or not a checkpoint): torch.load decides
    archive_end = tail_start + end + _ZIP_END_SIZE + int.from_bytes(tail[end + 20:end + 22], "little")
    if archive_end != size:
        raise DamagedCheckpoint(f"{path} is damaged: the {size - archive_end} bytes after its archive are not a whole "
                                "checksum (the end of the file was cut or changed); it is not loaded. Start the run "
                                "again, or use a copy of the file that is whole")
    return False


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load a checkpoint file, or the ``checkpoint.pt`` inside a run folder (``weights_only``),
    after checking its checksum (:func:`verify_checkpoint`); a damaged, cut-short or unreadable
    file raises a ``ValueError`` naming it."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoint.pt"
    if not path.exists():
        stopped_early = path.name == "checkpoint.pt" and path.parent.is_dir() and stopped_before_first_checkpoint(path.parent)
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
    written_with_checksum = isinstance(state, dict) and state.pop(CHECKSUM_KEY, None) is not None
    if written_with_checksum and not verified:
        raise DamagedCheckpoint(f"{path} is damaged: it was written with a checksum at its end, which is gone (the "
                                "file was cut short); it is not loaded. Start the run again, or use a copy of the file "
                                "that is whole")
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
