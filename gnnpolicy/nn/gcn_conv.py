"""Dense graph convolution (Kipf & Welling, 2017) over a fixed robot graph."""

from __future__ import annotations

import torch
from torch import nn


class DenseGCNConv(nn.Module):
    r"""One GCN layer on dense batched node features: :math:`X' = \hat A X W + b`.

    ``adjacency`` is the normalised :math:`\hat A = D^{-1/2}(A + I)D^{-1/2}`
    (``RobotGraph.adjacency()``), ``[N, N]``. Apply the activation outside.

    Args:
        in_channels: input feature size.
        out_channels: output feature size.
        bias: add a learned bias.

    Shapes:
        - **x**: ``[*batch, N, in_channels]``
        - **adjacency**: ``[N, N]``
        - **output**: ``[*batch, N, out_channels]``

    Example:
        >>> import torch
        >>> conv = DenseGCNConv(8, 16)
        >>> conv(torch.randn(3, 5, 8), torch.eye(5)).shape
        torch.Size([3, 5, 16])
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.lin = nn.Linear(in_channels, out_channels, bias=False)
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.xavier_uniform_(self.lin.weight)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        *batch, n, f = x.shape
        if adjacency.shape != (n, n):
            raise ValueError(f"adjacency must be [{n}, {n}], got {tuple(adjacency.shape)}")
        flat = x.reshape(-1, n, f)
        if self.in_channels <= self.out_channels:
            # Propagate the narrower features first, then one GEMM (bias fused) over all nodes.
            # A batched [N, N] @ [N, F] product reads the batch in place; `einsum` would copy it
            # to [N, B*F] and back.
            propagated = torch.bmm(adjacency.expand(flat.shape[0], n, n), flat)
            weight, bias = self.lin.weight, self.bias
            out = (torch.addmm(bias, propagated.reshape(-1, f), weight.T) if bias is not None
                   else propagated.reshape(-1, f) @ weight.T)
            return out.reshape(*batch, n, self.out_channels)
        # Fewer output features: transform first, then contract the graph dimension with einsum
        # (one GEMM over the batch, where `bmm` after the transform is one small product per graph).
        out = torch.einsum("ij,bjf->bif", adjacency, self.lin(flat)).reshape(*batch, n, self.out_channels)
        return out if self.bias is None else out + self.bias

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}"
