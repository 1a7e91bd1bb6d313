"""Morphology graphs of MuJoCo robots and the map from flat observations to nodes."""

from gnnpolicy.graph.observation_map import (
    CENTIPEDE_LAYOUT,
    GYMNASIUM_LAYOUTS,
    ObservationMap,
    Segment,
    observation_layout,
)
from gnnpolicy.graph.robot_graph import EDGE_TYPES, ROOT, RobotGraph, name_stem

__all__ = [
    "RobotGraph",
    "EDGE_TYPES",
    "ROOT",
    "name_stem",
    "ObservationMap",
    "Segment",
    "observation_layout",
    "CENTIPEDE_LAYOUT",
    "GYMNASIUM_LAYOUTS",
]
