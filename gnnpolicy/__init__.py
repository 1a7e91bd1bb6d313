"""gnnpolicy: graph neural network policies for robots, on TorchRL.

``import gnnpolicy`` registers the Gymnasium ids of its robots and changes nothing else in the
process: no environment variable, no matplotlib backend, no torch setting (scripts choose those
with :func:`gnnpolicy.process.set_process_defaults`). Names load on first use.
"""

import importlib as _importlib

__version__ = "0.1.0"

# Names are imported on first use, so that `gnnpolicy.envs.centipede` (Gymnasium's entry point,
# loaded by every worker of a Gymnasium vector env) does not pull in torch and TorchRL.
_EXPORTS = {
    "BatchedMujocoEnv": "gnnpolicy.envs.batched",
    "CentipedeEnv": "gnnpolicy.envs.centipede",
    "centipede_xml": "gnnpolicy.robots.centipede_xml",
    "register_envs": "gnnpolicy.envs",
    "ObservationMap": "gnnpolicy.graph",
    "RobotGraph": "gnnpolicy.graph",
    "Segment": "gnnpolicy.graph",
    "GraphEnv": "gnnpolicy.factories.graph_env",
    "make_env": "gnnpolicy.factories.graph_env",
    "make_graph": "gnnpolicy.factories.graph_env",
    "make_mixed_env": "gnnpolicy.factories.mixed_env",
    "MixedGraphEnv": "gnnpolicy.factories.mixed_env",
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
    "make_collector": "gnnpolicy.training.collectors",
    "Run": "gnnpolicy.training",
    "load_run": "gnnpolicy.training",
    "load_policy": "gnnpolicy.training",
    "transfer_policy": "gnnpolicy.training",
    "transfer_critic": "gnnpolicy.training",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(_importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'gnnpolicy' has no attribute {name!r}")


def __dir__():
    return sorted({name for name in globals() if not name.startswith("_")} | set(__all__))


# Registering the Gymnasium ids is cheap (neither torch nor MuJoCo loads) and expected on `import gnnpolicy`.
from gnnpolicy.envs import register_envs as _register  # noqa: E402

_register()
