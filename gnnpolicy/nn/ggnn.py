"""The GGNN network of NerveNet (Wang et al., ICLR 2018): encode, propagate, decode per node."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from gnnpolicy.graph.robot_graph import EDGE_TYPES, RobotGraph
from gnnpolicy.nn.gated_graph_conv import DenseGatedGraphConv

READOUTS = ("node", "mean")
#: Hidden activations of the input models and the output MLP (Rusinov: tanh; ReLU broke TD3).
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


def mlp(in_features: int, hidden_sizes: tuple[int, ...], out_features: int, activation=nn.Tanh, *,
        layer_norm: bool = False) -> nn.Sequential:
    """``Linear -> activation`` for each hidden size (``Linear -> LayerNorm -> activation`` with
    ``layer_norm``), then a final ``Linear``."""
    layers: list[nn.Module] = []
    for size in hidden_sizes:
        layers += [nn.Linear(in_features, size), *([nn.LayerNorm(size)] if layer_norm else []), activation()]
        in_features = size
    layers.append(nn.Linear(in_features, out_features))
    return nn.Sequential(*layers)


class GGNN(nn.Module):
    """Gated graph neural network over a robot's graph.

    1. Input models: node features ``[*B, N, F]`` go through ``Linear + tanh`` to
       ``obs_embedding`` features, one input model for the root and one shared by the joints
       (NerveNet's two node kinds).
    2. Annotation: a learned ``type_embedding``-sized vector per node type (nodes with the
       same function share it) is concatenated; a linear map takes the result to
       ``hidden_size`` when the sizes differ.
    3. Propagation: :class:`DenseGatedGraphConv`, ``num_steps`` steps, a message function per
       edge type, mean aggregation, GRU update.
    4. Output: a two-layer tanh MLP (``output_hidden_sizes``) shared by all nodes gives
       ``out_features`` per node (``readout="node"``), or, after mean pooling over the nodes,
       per graph (``readout="mean"``).

    No parameter depends on the number of nodes: the graph lives in non-persistent buffers,
    so ``other.load_state_dict(net.state_dict())`` moves the weights to a robot of another
    size (same type vocabulary). :meth:`set_graph` swaps the graph in place. The type
    vocabulary is saved in the state dict, and loading weights trained with another vocabulary
    (other types, or the same types in another order) raises.

    Args:
        graph: the robot graph.
        in_features: node feature width ``F``.
        out_features: outputs per node (or per graph).
        obs_embedding, type_embedding, hidden_size: sizes (32, 32, 64, as in Rusinov's GGNN).
        num_steps: propagation steps (NerveNet: 4).
        output_hidden_sizes: hidden sizes of the output MLP.
        readout: ``"node"`` or ``"mean"``.
        activation: ``"tanh"`` (Rusinov's) or ``"relu"``, of the input models and the output MLP.

    ``forward(node_obs, graphs)`` runs on one graph per sample instead (:class:`PaddedGraphs`:
    robots of several sizes in one batch, padded; the mean readout pools each robot's own nodes).

    Shapes:
        - **node_obs**: ``[*B, N, F]``
        - **graphs** (optional): :class:`PaddedGraphs` of ``[*B, ...]``
        - **output**: ``[*B, N, out_features]`` (node) or ``[*B, out_features]`` (mean)

    Example:
        >>> import gnnpolicy, torch
        >>> graph = gnnpolicy.make_graph("gnnpolicy/Centipede-6-v0")
        >>> net = GGNN(graph, in_features=17, out_features=1)
        >>> net(torch.randn(5, 17, 17)).shape
        torch.Size([5, 17, 1])
    """

    def __init__(
        self,
        graph: RobotGraph,
        in_features: int,
        out_features: int,
        *,
        obs_embedding: int = 32,
        type_embedding: int = 32,
        hidden_size: int = 64,
        num_steps: int = 4,
        output_hidden_sizes: tuple[int, ...] = (64, 64),
        readout: str = "node",
        activation: str = "tanh",
    ):
        super().__init__()
        if readout not in READOUTS:
            raise ValueError(f"unknown readout {readout!r}; allowed: {READOUTS}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; allowed: {tuple(ACTIVATIONS)}")
        self.readout = readout
        self.input_activation = ACTIVATIONS[activation]()
        self.in_features = in_features
        self.type_vocabulary = graph.type_vocabulary
        self.root_encoder = nn.Linear(in_features, obs_embedding)
        self.joint_encoder = nn.Linear(in_features, obs_embedding)
        self.type_annotation = nn.Embedding(len(graph.type_vocabulary), type_embedding)
        width = obs_embedding + type_embedding
        self.input_projection = nn.Identity() if width == hidden_size else nn.Linear(width, hidden_size)
        self.propagation = DenseGatedGraphConv(hidden_size, len(EDGE_TYPES), num_steps)
        self.output = mlp(hidden_size, tuple(output_hidden_sizes), out_features, activation=ACTIVATIONS[activation])
        self.set_graph(graph)

    def set_graph(self, graph: RobotGraph) -> None:
        """Run on another robot's graph (same type vocabulary)."""
        if graph.type_vocabulary != self.type_vocabulary:
            raise ValueError(
                f"the graph's node types {list(graph.type_vocabulary)} differ from the network's "
                f"{list(self.type_vocabulary)}; build both graphs with the same type_vocabulary"
            )
        device = self.root_encoder.weight.device
        adjacency = graph.message_adjacency()
        self.edge_types = [t for t in range(len(EDGE_TYPES)) if bool(adjacency[t].any())]
        self.register_buffer("adjacency", adjacency[self.edge_types].to(device), persistent=False)
        self.register_buffer("node_type", graph.node_type.to(device), persistent=False)
        is_root = torch.zeros(graph.num_nodes, 1, dtype=torch.bool)
        is_root[0] = True
        self.register_buffer("is_root", is_root.to(device), persistent=False)
        self.num_nodes = graph.num_nodes

    def node_states(self, node_obs: torch.Tensor, graphs: PaddedGraphs | None = None) -> torch.Tensor:
        """The propagated node states ``[*B, N, hidden_size]``: on the network's own graph, or on
        ``graphs``, one graph per sample (robots of different sizes padded to ``N`` nodes)."""
        if graphs is None:
            expected = (self.num_nodes, self.in_features)
            if node_obs.dim() < 2 or tuple(node_obs.shape[-2:]) != expected:
                raise ValueError(
                    f"node features of shape {tuple(node_obs.shape)} do not fit the network: it takes "
                    f"[..., {expected[0]} nodes, {expected[1]} features] of its graph"
                )
            is_root, node_type, adjacency, edge_types = self.is_root, self.node_type, self.adjacency, self.edge_types
        else:
            if node_obs.shape[-1] != self.in_features:
                raise ValueError(f"node features of shape {tuple(node_obs.shape)} do not fit the network: it "
                                 f"takes {self.in_features} features per node")
            is_root = (torch.arange(node_obs.shape[-2], device=node_obs.device) == 0).unsqueeze(-1)  # node 0
            node_type, adjacency, edge_types = graphs.node_type, graphs.adjacency, graphs.edge_types
        encoded = self.input_activation(
            torch.where(is_root, self.root_encoder(node_obs), self.joint_encoder(node_obs))
        )
        annotation = self.type_annotation(node_type).expand(*node_obs.shape[:-1], -1)
        state = self.input_projection(torch.cat([encoded, annotation], dim=-1))
        return self.propagation(state, adjacency, edge_types)

    def get_extra_state(self) -> dict:
        return {"type_vocabulary": list(self.type_vocabulary)}

    def set_extra_state(self, state: dict) -> None:
        saved = tuple(state["type_vocabulary"])
        if saved != tuple(self.type_vocabulary):
            raise ValueError(
                f"these weights were trained with node types {list(saved)} (ids in that order); this "
                f"network's graph has {list(self.type_vocabulary)}: build its graph with "
                "type_vocabulary= the saved one"
            )

    def forward(self, node_obs: torch.Tensor, graphs: PaddedGraphs | None = None) -> torch.Tensor:
        states = self.node_states(node_obs, graphs)
        if self.readout == "mean":
            if graphs is None:
                states = states.mean(dim=-2)
            else:  # over each robot's own nodes
                mask = graphs.node_mask.unsqueeze(-1).to(states.dtype)
                states = (states * mask).sum(dim=-2) / mask.sum(dim=-2).clamp(min=1.0)
        return self.output(states)


class PaddedGraphs(NamedTuple):
    """One graph per sample, robots of different sizes zero-padded to ``N`` nodes (node 0 is
    each robot's root; padding nodes have no edges).

    - **node_type**: ``[*B, N]`` int64 type ids (any id on padding nodes)
    - **adjacency**: ``[*B, K, N, N]`` mean-aggregation weights of the edge types ``edge_types``
      (:meth:`RobotGraph.message_adjacency`'s rows, padded)
    - **node_mask**: ``[*B, N]`` bool, True on each robot's own nodes
    - **edge_types**: the ``K`` edge type ids that ``adjacency`` holds
    """

    node_type: torch.Tensor
    adjacency: torch.Tensor
    node_mask: torch.Tensor
    edge_types: tuple[int, ...]
