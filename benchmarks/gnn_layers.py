"""Forward+backward time of gnnpolicy's dense GNN layers beside PyTorch Geometric's, on the same
batch of Centipede-6 graphs (benchmark-only dependency: ``pip install -e ".[bench]"``).

    python benchmarks/gnn_layers.py                  # 5120 graphs, hidden 64, 4 GGNN steps

- GGNN: gnnpolicy's DenseGatedGraphConv (a message function per edge type, as NerveNet) beside
  PyG's GatedGraphConv (one message function for all edges: less work), 4 steps, GRU update.
- GCN: gnnpolicy's DenseGCNConv beside PyG's GCNConv, 64 -> 64: with its normalisation cached
  (possible only while the batch of graphs stays the same) and with PyG's default (normalised
  on every call, as an RL loop whose batch size changes between collection and update needs);
  as a first layer (input without gradient) and as an inner layer.
PyG sees the batch as one disjoint union graph (edge_index of all 5120 copies), as a PyG user
would build it.
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import gnnpolicy

import argparse
import os
import platform
import statistics
import time

import torch

from gnnpolicy.graph import EDGE_TYPES
from gnnpolicy.nn import DenseGatedGraphConv, DenseGCNConv


def timed(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` runs, after two warm-ups."""
    fn()
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def forward_backward(layer, *inputs, forward=None):
    def run():
        layer.zero_grad(set_to_none=True)
        out = layer(*inputs) if forward is None else forward(inputs[0])
        out.sum().backward()
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--graphs", type=int, default=5120)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    from torch_geometric.nn import GatedGraphConv, GCNConv

    graph = gnnpolicy.make_graph("gnnpolicy/Centipede-6-v0")
    n, b, h = graph.num_nodes, args.graphs, args.hidden
    x = torch.randn(b, n, h, requires_grad=False)
    offsets = (torch.arange(b) * n).repeat_interleave(graph.num_edges)
    edge_index = graph.edge_index.repeat(1, b) + offsets  # the disjoint union
    flat = x.reshape(b * n, h)

    message = graph.message_adjacency()
    used = [t for t in range(len(EDGE_TYPES)) if bool(message[t].any())]
    rows = []
    ours = DenseGatedGraphConv(h, len(EDGE_TYPES), args.steps)
    pyg = GatedGraphConv(h, num_layers=args.steps, aggr="mean")
    pyg_ggnn = timed(forward_backward(pyg, flat, edge_index), args.repeats)
    rows.append(("GGNN, a message function per edge type (NerveNet's)",
                 timed(forward_backward(ours, x, message[used], used), args.repeats), pyg_ggnn))
    # PyG's model: one message function for all edges, mean over all incoming edges.
    merged = message.sum(0, keepdim=True)
    rows.append(("GGNN, one message function (PyG's model)",
                 timed(forward_backward(ours, x, merged, [0]), args.repeats), pyg_ggnn))
    ours = DenseGCNConv(h, h)
    adjacency = graph.adjacency()
    gcn = timed(forward_backward(ours, x, adjacency), args.repeats)
    pyg_cached = GCNConv(h, h, cached=True)
    rows.append(("GCN, first layer (input without gradient); PyG GCNConv(cached=True)",
                 gcn, timed(forward_backward(pyg_cached, flat, edge_index), args.repeats)))
    rows.append(("GCN, first layer; PyG GCNConv() (its default: normalisation each call)",
                 gcn, timed(forward_backward(GCNConv(h, h), flat, edge_index), args.repeats)))
    x_grad, flat_grad = x.clone().requires_grad_(), flat.clone().requires_grad_()
    # The same layer with the graph product as an einsum after the transform (the earlier code).
    def einsum_gcn(inputs):
        return torch.einsum("ij,bjf->bif", adjacency, ours.lin(inputs)) + ours.bias

    variants = [(label, timed(forward_backward(ours, inputs, adjacency), args.repeats),
                 timed(forward_backward(ours, inputs, adjacency, forward=einsum_gcn), args.repeats),
                 timed(forward_backward(ours.lin, inputs), args.repeats))
                for label, inputs in (("first layer", x), ("inner layer", x_grad))]
    rows.append(("GCN, inner layer (input needs its gradient); PyG GCNConv(cached=True)",
                 timed(forward_backward(ours, x_grad, adjacency), args.repeats),
                 timed(forward_backward(pyg_cached, flat_grad, edge_index), args.repeats)))

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; {b} graphs of Centipede-6 ({n} nodes), hidden {h}, "
          f"GGNN steps {args.steps}; forward+backward, median of {args.repeats}")
    print(f"# {process_settings()}")
    print("| layer | gnnpolicy (dense) ms | PyG ms | PyG / gnnpolicy |")
    print("|---|---|---|---|")
    for name, mine, theirs in rows:
        print(f"| {name} | {mine * 1e3:.1f} | {theirs * 1e3:.1f} | {theirs / mine:.1f}x |")
    print("\n| DenseGCNConv, 64 -> 64 | graph product first, bmm (the layer) ms | einsum after the transform ms "
          "| einsum / bmm | its Linear alone ms |")
    print("|---|---|---|---|---|")
    for name, mine, theirs, linear in variants:
        print(f"| {name} | {mine * 1e3:.1f} | {theirs * 1e3:.1f} | {theirs / mine:.1f}x | {linear * 1e3:.1f} |")


if __name__ == "__main__":
    main()
