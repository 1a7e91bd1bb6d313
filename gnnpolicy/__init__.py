"""gnnpolicy: graph neural network policies for robots, on TorchRL."""

import importlib as _importlib
import os as _os
import sys as _sys

# How torch's idle OpenMP threads wait (GNU libgomp in torch's Linux wheels): a worker with no work
# spins GOMP_SPINCOUNT times, then sleeps. Long spins may take the cores from the MuJoCo threads
# of BatchedMujocoEnv (40% of its speed once, not seen again); sleeping at once (PASSIVE alone)
# makes each of the compiled update's many small kernels wait for a sleeping worker to wake. A
# short spin keeps the worker awake between the update's kernels and lets it sleep soon after
# (docs/scaling.md, "Threads"). Other OpenMP runtimes ignore GOMP_SPINCOUNT and take PASSIVE
# alone. OpenMP reads these once, when torch is first imported: they apply where gnnpolicy is
# imported before torch, or are set in the shell; spawned child processes (collector workers)
# inherit them either way. Either one set by the user leaves both as they are.
_TORCH_BEFORE = "torch" in _sys.modules
_OPENMP_KEYS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_NUM_THREADS")
_OPENMP_SHELL = {key: _os.environ.get(key) for key in _OPENMP_KEYS}
if "OMP_WAIT_POLICY" not in _os.environ and "GOMP_SPINCOUNT" not in _os.environ:
    _os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    _os.environ["GOMP_SPINCOUNT"] = "100000"
# The reaching tasks render camera images off-screen on worker threads: on Linux that is EGL
# (GLFW, mujoco's default, wants the main thread and a display; MuJoCo reads MUJOCO_GL when it is
# first imported, so again only before mujoco). Elsewhere mujoco's own default stays.
if "MUJOCO_GL" not in _os.environ and _sys.platform.startswith("linux"):
    _os.environ["MUJOCO_GL"] = "egl"
# Mesa's software renderer (llvmpipe, EGL without a GPU) rasterizes on threads of its own, which
# fight the batched env's render threads for the cores: at 100 x 100 one llvmpipe thread rendered
# about as fast as with two, and 20 envs with images stepped as fast or faster (docs/results.md, "Reaching
# tasks"). Mesa reads it when its first context is made. Hardware GL ignores it.
_os.environ.setdefault("LP_NUM_THREADS", "1")

__version__ = "0.1.0"

# Names are imported on first use, so that `gnnpolicy.envs.centipede` (Gymnasium's entry point,
# loaded by every worker of a Gymnasium vector env) does not pull in torch and TorchRL.
_EXPORTS = {
    "BatchedMujocoEnv": "gnnpolicy.envs.batched",
    "CentipedeEnv": "gnnpolicy.envs.centipede",
    "centipede_xml": "gnnpolicy.envs.centipede_xml",
    "register_envs": "gnnpolicy.envs",
    "ObservationMap": "gnnpolicy.graph",
    "RobotGraph": "gnnpolicy.graph",
    "Segment": "gnnpolicy.graph",
    "GraphEnv": "gnnpolicy.make",
    "make_env": "gnnpolicy.make",
    "make_graph": "gnnpolicy.make",
    "make_mixed_env": "gnnpolicy.mixed",
    "MixedGraphEnv": "gnnpolicy.mixed",
    "GraphObservation": "gnnpolicy.transforms",
    "GraphObservationNorm": "gnnpolicy.transforms",
    "make_actor_critic": "gnnpolicy.modules",
    "make_ggnn_actor": "gnnpolicy.modules",
    "make_ggnn_critic": "gnnpolicy.modules",
    "make_mlp_actor": "gnnpolicy.modules",
    "make_mlp_critic": "gnnpolicy.modules",
    "make_td3_actor_critic": "gnnpolicy.modules",
    "make_reach_actor_critic": "gnnpolicy.modules",
    "make_mixed_actor_critic": "gnnpolicy.modules",
    "ImageFeatures": "gnnpolicy.transforms",
    "make_collector": "gnnpolicy.collectors",
    "Run": "gnnpolicy.runs",
    "load_run": "gnnpolicy.runs",
    "load_policy": "gnnpolicy.runs",
    "transfer_policy": "gnnpolicy.runs",
    "transfer_critic": "gnnpolicy.runs",
}

__all__ = sorted([*_EXPORTS, "openmp_settings"])


def openmp_settings() -> str:
    """The OpenMP environment variables torch read when it loaded, as far as gnnpolicy can tell,
    for benchmark headers: the environment now if torch came after gnnpolicy (or is not loaded
    yet), the shell's at gnnpolicy's import if torch came first.

    Example:
        >>> import gnnpolicy
        >>> "OMP_WAIT_POLICY=" in gnnpolicy.openmp_settings()
        True
    """
    seen = _OPENMP_SHELL if _TORCH_BEFORE else {key: _os.environ.get(key) for key in _OPENMP_KEYS}
    text = " ".join(f"{key}={seen[key] if seen[key] is not None else '(unset)'}" for key in _OPENMP_KEYS)
    return text + (" (torch was imported before gnnpolicy: the shell's settings, not gnnpolicy's defaults)" if _TORCH_BEFORE else "")


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(_importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'gnnpolicy' has no attribute {name!r}")


def __dir__():
    return sorted({name for name in globals() if not name.startswith("_")} | set(__all__))


# Registering the Gymnasium ids is cheap (no torch) and expected on `import gnnpolicy`.
from gnnpolicy.envs import register_envs as _register  # noqa: E402

_register()
