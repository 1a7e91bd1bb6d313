"""Process-wide settings that a script, not a library, chooses: how torch's OpenMP threads wait,
and how MuJoCo renders off-screen.

``import gnnpolicy`` sets none of them. gnnpolicy's recipes and benchmarks call
:func:`set_process_defaults` as their first statement, before torch and MuJoCo load, because
both read these variables once, when they are first imported. A script of your own can do the
same, or set the variables in its shell (``docs/scaling.md``, "Threads").

Nothing here imports torch or MuJoCo.
"""

from __future__ import annotations

import os
import sys
import warnings

__all__ = ["PROCESS_DEFAULTS", "set_process_defaults", "process_settings"]

#: What :func:`set_process_defaults` sets where the variable is unset. OpenMP (GNU libgomp, in
#: torch's Linux wheels): an idle worker spins briefly, then sleeps, so the compiled update's many
#: small kernels find it awake and the MuJoCo threads of the batched env get the cores back soon
#: after; the pair is set only when neither is. ``MUJOCO_GL=egl`` (Linux): off-screen rendering on
#: worker threads without a display. ``LP_NUM_THREADS=1``: Mesa's software rasteriser on one thread
#: of its own, beside the batched env's render threads.
PROCESS_DEFAULTS = {
    "OMP_WAIT_POLICY": "PASSIVE",
    "GOMP_SPINCOUNT": "100000",
    "MUJOCO_GL": "egl",
    "LP_NUM_THREADS": "1",
}

_OPENMP_KEYS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_NUM_THREADS")
_seen_by_torch: dict[str, str | None] | None = None  # the OpenMP variables when torch had loaded before the first call
_called = False


def set_process_defaults() -> dict[str, str]:
    """Set the variables of :data:`PROCESS_DEFAULTS` that the environment does not set already, and
    return those it set. A variable the user set is never changed (either OpenMP variable set keeps
    both as they are; ``MUJOCO_GL`` is set on Linux only).

    Call it before ``import torch`` and ``import mujoco``; called later it still sets the variables
    (child processes inherit them) and warns that the running process has read its own.

    Example:
        >>> import os
        >>> from gnnpolicy.process import set_process_defaults
        >>> _ = set_process_defaults()
        >>> os.environ["OMP_WAIT_POLICY"] in ("PASSIVE", "ACTIVE")
        True
    """
    global _seen_by_torch, _called
    wanted = dict(PROCESS_DEFAULTS)
    if "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        del wanted["OMP_WAIT_POLICY"], wanted["GOMP_SPINCOUNT"]
    if not sys.platform.startswith("linux"):
        del wanted["MUJOCO_GL"]
    changed = {key: value for key, value in wanted.items() if key not in os.environ}
    late = [name for name, keys in (("torch", ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")), ("mujoco", ("MUJOCO_GL",)))
            if name in sys.modules and any(key in changed for key in keys)]
    if not _called:  # only the first call can tell what torch read: a later one may follow its own first call
        _called = True
        _seen_by_torch = {key: os.environ.get(key) for key in _OPENMP_KEYS} if "torch" in sys.modules else None
    os.environ.update(changed)
    if late:
        warnings.warn(f"set_process_defaults() ran after {' and '.join(late)} loaded: this process keeps the "
                      "settings it read then (call it before importing them)", stacklevel=2)
    return changed


def process_settings() -> str:
    """The OpenMP variables torch read when it loaded, as far as can be told, for benchmark
    headers: the environment now, or, when torch was already loaded at :func:`set_process_defaults`,
    the environment as it was then.

    Example:
        >>> "OMP_WAIT_POLICY=" in process_settings()
        True
    """
    seen = _seen_by_torch if _seen_by_torch is not None else {key: os.environ.get(key) for key in _OPENMP_KEYS}
    text = " ".join(f"{key}={seen[key] if seen[key] is not None else '(unset)'}" for key in _OPENMP_KEYS)
    return text + (" (torch was loaded before set_process_defaults: its settings, not gnnpolicy's defaults)"
                   if _seen_by_torch is not None else "")
