"""Morphology graphs of MuJoCo robots and the map from flat observations to nodes."""

from gnnpolicy.robots.facts import GYMNASIUM_LAYOUTS, GYMNASIUM_NODE_TYPES, Segment
from gnnpolicy.graph.observation_map import ObservationMap
from gnnpolicy.graph.robot_graph import EDGE_TYPES, ROOT, RobotGraph, gather_actuators, name_stem

__all__ = [
    "RobotGraph",
    "EDGE_TYPES",
    "ROOT",
    "name_stem",
    "gather_actuators",
    "ObservationMap",
    "Segment",
    "GYMNASIUM_LAYOUTS",
    "GYMNASIUM_NODE_TYPES",
]
