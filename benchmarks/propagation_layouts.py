"""Other ways to write the GGNN's propagation, timed beside DenseGatedGraphConv's, in one run.

    python benchmarks/propagation_layouts.py                 # minibatch 64, eager and compiled
    python benchmarks/propagation_layouts.py --batch 256 --no-compile

The throughput issue's candidate levers for the propagation (4 steps, Centipede-6's 17 nodes and
2 edge types, hidden 64), each checked against the layer's output first, then forward + backward
timed (median of about 2 s after warm-up):

- ``dense`` (the layer): ``[N*K, N] @ state`` per sample, then one product with the stacked
  message weights, then the GRU's two products.
- ``node_major``: the state as ``[N, B, H]``, each edge type's message weight first, then one
  ``[N, K*N] @ [K*N, B*H]`` aggregation: one product for the whole batch instead of one per sample.
- ``gather``: each node's few in-neighbours gathered by index (padded to the largest degree) and
  summed with their weights, instead of the dense ``[N, N]`` products.
- ``folded``: the message weights folded into the GRU's input weights (``W_msg @ W_ih^T``): one
  product fewer per step, 12% more multiply-adds per step.
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import gnnpolicy

import argparse

import torch
from torch.nn import functional as F
from update_rate import timed  # benchmarks/: the same median-of-calls timing

from gnnpolicy.nn import GGNN


def layouts(net: GGNN, batch: int) -> dict:
    conv, adjacency, used = net.propagation, net.adjacency, net.edge_types
    k, n, _ = adjacency.shape
    h, e, gru = conv.channels, conv.num_edge_types, conv.gru

    def weights():  # per call: the parameters' graph is freed by each backward
        return conv.message_weight.view(e, h, h)[used], adjacency.sum(-1).T @ conv.message_bias[used]  # [K, H, H], [N, H]

    def gru_gates(input_gates, state):  # conv.gru_update, from the input gates (the folded layout computes them)
        input_r, input_z, input_n = input_gates.chunk(3, -1)
        hidden_r, hidden_z, hidden_n = F.linear(state, gru.weight_hh, gru.bias_hh).chunk(3, -1)
        reset, update = torch.sigmoid(input_r + hidden_r), torch.sigmoid(input_z + hidden_z)
        candidate = torch.tanh(input_n + reset * hidden_n)
        return candidate + update * (state - candidate)

    def dense(x):
        return conv(x, adjacency, used)

    def node_major(x):
        message_weight, bias = weights()
        by_source = adjacency.permute(1, 0, 2).reshape(n, k * n)  # [i, (k, j)]
        state = x.transpose(0, 1).reshape(n * batch, h)
        for _ in range(conv.num_steps):
            transformed = torch.stack([state @ message_weight[t] for t in range(k)])  # [K, N*B, H]
            message = (by_source @ transformed.reshape(k * n, batch * h)).view(n * batch, h)
            message = (message.view(n, batch, h) + bias.unsqueeze(1)).reshape(n * batch, h)
            state = conv.gru_update(message, state)
        return state.view(n, batch, h).transpose(0, 1)

    neighbours = [[torch.nonzero(adjacency[t, i]).flatten().tolist() for i in range(n)] for t in range(k)]
    degree = max(len(row) for rows in neighbours for row in rows)
    index = torch.zeros(n, k, degree, dtype=torch.long)
    weight = torch.zeros(n, k, degree, 1)
    for t in range(k):
        for i in range(n):
            for d, j in enumerate(neighbours[t][i]):
                index[i, t, d], weight[i, t, d] = j, adjacency[t, i, j]

    def gather(x):
        message_weight, bias = weights()
        stacked = message_weight.reshape(k * h, h)
        state = x
        for _ in range(conv.num_steps):
            gathered = (state[:, index.reshape(-1)].view(batch, n, k, degree, h) * weight).sum(3)
            message = gathered.reshape(batch, n, k * h) @ stacked + bias
            state = conv.gru_update(message, state)
        return state

    def folded(x):
        message_weight, bias = weights()
        stacked = message_weight.reshape(k * h, h)
        flat = adjacency.permute(1, 0, 2).reshape(n * k, n)
        input_weight = stacked @ gru.weight_ih.T  # [K*H, 3H]
        input_bias = bias @ gru.weight_ih.T + gru.bias_ih  # [N, 3H]
        state = x
        for _ in range(conv.num_steps):
            gathered = (flat @ state).reshape(batch, n, k * h)
            state = gru_gates(gathered @ input_weight + input_bias, state)
        return state

    return {"dense": dense, "node_major": node_major, "gather": gather, "folded": folded}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--no-compile", action="store_true")
    args = parser.parse_args()
    torch.manual_seed(0)
    graph = gnnpolicy.make_graph("gnnpolicy/Centipede-6-v0")
    net = GGNN(graph, in_features=17, out_features=1)
    fns = layouts(net, args.batch)
    x0 = torch.randn(args.batch, graph.num_nodes, net.propagation.channels)
    reference = fns["dense"](x0)
    print(f"# torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{process_settings()}; batch {args.batch} x {graph.num_nodes} nodes")
    print("| layout | max abs difference from the layer | eager ms | compiled ms |")
    print("|---|---|---|---|")
    for name, fn in fns.items():
        difference = (fn(x0) - reference).abs().max().item()

        def step(fn=fn):
            x = x0.clone().requires_grad_(True)
            fn(x).sum().backward()
            net.zero_grad(set_to_none=True)

        eager = timed(step)
        compiled_fn = torch.compile(fn)
        compiled = "" if args.no_compile else f"{timed(lambda: step(compiled_fn)) * 1e3:.2f}"
        print(f"| {name} | {difference:.1e} | {eager * 1e3:.2f} | {compiled} |", flush=True)


if __name__ == "__main__":
    main()
