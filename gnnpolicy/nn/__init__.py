"""GNN layers and networks (dense message passing over a fixed robot graph), and CNN-GN's image encoder."""

from gnnpolicy.nn.gated_graph_conv import DenseGatedGraphConv
from gnnpolicy.nn.gcn_conv import DenseGCNConv
from gnnpolicy.nn.ggnn import GGNN, PaddedGraphs, mlp
from gnnpolicy.nn.image_encoder import ImageEncoder, TargetHead

__all__ = ["DenseGatedGraphConv", "DenseGCNConv", "GGNN", "PaddedGraphs", "mlp", "ImageEncoder", "TargetHead"]
