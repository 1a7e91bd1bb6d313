"""TorchRL transforms that build graph observations, normalise them, and encode camera images."""

from gnnpolicy.transforms.graph_observation import GraphObservation
from gnnpolicy.transforms.image_features import ImageFeatures, pixels_to_image
from gnnpolicy.transforms.normalization import NORM_MODES, GraphObservationNorm

__all__ = ["GraphObservation", "GraphObservationNorm", "ImageFeatures", "NORM_MODES", "pixels_to_image"]
