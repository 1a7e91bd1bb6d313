"""TorchRL transforms that build graph observations and normalise them."""

from gnnpolicy.transforms.graph_observation import GraphObservation
from gnnpolicy.transforms.normalization import NORM_MODES, GraphObservationNorm

__all__ = ["GraphObservation", "GraphObservationNorm", "NORM_MODES"]
