"""Dense gated graph convolution (Li et al., 2016) over a robot graph, or one graph per sample."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F


class DenseGatedGraphConv(nn.Module):
    r"""T steps of typed message passing with a GRU update, on dense batched node states.

    .. math::
        m_i^{(t)} = \sum_{e} \sum_j A_{e,ij} \left(W_e h_j^{(t)} + b_e\right), \qquad
        h_i^{(t+1)} = \mathrm{GRU}\left(m_i^{(t)}, h_i^{(t)}\right)

    ``A`` is ``[num_edge_types, N, N]`` (``RobotGraph.message_adjacency()``: mean over the
    incoming edges of a node), so each edge type has its own message function. The weights are
    shared by all propagation steps and all nodes and do not depend on ``N``.

    Args:
        channels: size of the node states ``H``.
        num_edge_types: number of edge types ``E``.
        num_steps: propagation steps ``T``.

    Shapes:
        - **x**: ``[*batch, N, H]``
        - **adjacency**: ``[E, N, N]`` (one graph for the batch) or ``[*batch, E, N, N]`` (a graph
          per sample: robots of different sizes, zero-padded to ``N`` nodes)
        - **output**: ``[*batch, N, H]``

    Example:
        >>> import torch
        >>> conv = DenseGatedGraphConv(8, num_edge_types=4, num_steps=2)
        >>> adjacency = torch.rand(4, 5, 5)
        >>> conv(torch.randn(3, 5, 8), adjacency).shape
        torch.Size([3, 5, 8])
    """

    def __init__(self, channels: int, num_edge_types: int, num_steps: int = 4):
        super().__init__()
        if num_steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {num_steps}")
        self.channels = channels
        self.num_edge_types = num_edge_types
        self.num_steps = num_steps
        self.message_weight = nn.Parameter(torch.empty(num_edge_types * channels, channels))
        self.message_bias = nn.Parameter(torch.empty(num_edge_types, channels))
        self.gru = nn.GRUCell(channels, channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.channels)
        nn.init.uniform_(self.message_weight, -bound, bound)
        nn.init.uniform_(self.message_bias, -bound, bound)
        self.gru.reset_parameters()

    def forward(
        self, x: torch.Tensor, adjacency: torch.Tensor, edge_types: Sequence[int] | None = None
    ) -> torch.Tensor:
        """``edge_types``: the types that ``adjacency``'s rows stand for, when it holds only some
        (a plain tree uses 2 of the 4: leaving out the empty ones saves their matmuls)."""
        *batch, n, h = x.shape
        e = self.num_edge_types
        used = list(range(e)) if edge_types is None else list(edge_types)
        k = len(used)
        per_sample = adjacency.dim() > 3
        if adjacency.shape[-3:] != (k, n, n) or (per_sample and tuple(adjacency.shape[:-3]) != tuple(batch)):
            raise ValueError(
                f"adjacency must be [{k}, {n}, {n}] (edge types, nodes, nodes) or [{', '.join(map(str, batch))}, "
                f"{k}, {n}, {n}] (one graph per sample), got {tuple(adjacency.shape)}"
            )
        # sum_e A_e (h W_e + b_e) = [A_1 h, ..., A_E h] @ [W_1; ...; W_E] + sum_e rowsum(A_e) b_e
        weight = self.message_weight.view(e, h, h)[used].reshape(k * h, h)
        state = x.reshape(-1, n, h)
        if per_sample:
            flat_adjacency = adjacency.reshape(-1, k, n, n).transpose(1, 2).reshape(-1, n * k, n)  # [B, N*K, N]
            bias = adjacency.reshape(-1, k, n, n).sum(-1).transpose(1, 2) @ self.message_bias[used]  # [B, N, H]
        else:
            flat_adjacency = adjacency.permute(1, 0, 2).reshape(n * k, n)
            bias = adjacency.sum(-1).T @ self.message_bias[used]  # [N, H]
        for _ in range(self.num_steps):
            gathered = (flat_adjacency @ state).reshape(-1, n, k * h)  # [B, N, K*H]
            message = gathered @ weight + bias
            state = self.gru_update(message, state)
        return state.reshape(*batch, n, h)

    def gru_update(self, message: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``nn.GRUCell`` on ``[..., H]``, written out: ``aten::gru_cell`` has no vmap batching
        rule, and TorchRL's GAE runs the critic under vmap."""
        gru = self.gru
        input_r, input_z, input_n = F.linear(message, gru.weight_ih, gru.bias_ih).chunk(3, dim=-1)
        hidden_r, hidden_z, hidden_n = F.linear(state, gru.weight_hh, gru.bias_hh).chunk(3, dim=-1)
        reset = torch.sigmoid(input_r + hidden_r)
        update = torch.sigmoid(input_z + hidden_z)
        candidate = torch.tanh(input_n + reset * hidden_n)
        return candidate + update * (state - candidate)

    def extra_repr(self) -> str:
        return f"{self.channels}, num_edge_types={self.num_edge_types}, num_steps={self.num_steps}"
