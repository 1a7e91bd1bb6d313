"""GNN layers and networks: dense message passing over a fixed robot graph."""

from gnnpolicy.nn.gated_graph_conv import DenseGatedGraphConv
from gnnpolicy.nn.gcn_conv import DenseGCNConv
from gnnpolicy.nn.ggnn import GGNN, mlp

__all__ = ["DenseGatedGraphConv", "DenseGCNConv", "GGNN", "mlp"]
