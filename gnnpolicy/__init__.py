"""gnnpolicy: graph neural network policies for robots, on TorchRL."""

from gnnpolicy.envs import CentipedeEnv, centipede_xml, register_envs
from gnnpolicy.envs.batched import BatchedMujocoEnv
from gnnpolicy.graph import ObservationMap, RobotGraph, Segment
from gnnpolicy.make import CENTIPEDE_NODE_TYPES, make_env, make_graph
from gnnpolicy.transforms import GraphObservation, GraphObservationNorm

__version__ = "0.1.0"

__all__ = [
    "BatchedMujocoEnv",
    "CENTIPEDE_NODE_TYPES",
    "CentipedeEnv",
    "GraphObservation",
    "GraphObservationNorm",
    "ObservationMap",
    "RobotGraph",
    "Segment",
    "centipede_xml",
    "make_env",
    "make_graph",
    "register_envs",
]
