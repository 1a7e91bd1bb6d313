"""GNN layers and networks: shapes, equivariance, weight sharing across robot sizes."""

import pytest
import torch

import gnnpolicy
from gnnpolicy.graph import RobotGraph
from gnnpolicy.nn import GGNN, DenseGatedGraphConv, DenseGCNConv


def graph(n=6, **kwargs):
    return gnnpolicy.make_graph(f"gnnpolicy/Centipede-{n}-v0", **kwargs)


@pytest.mark.parametrize("sizes", [(5, 7), (7, 5), (6, 6)])  # propagate first / transform first
@pytest.mark.parametrize("bias", [True, False])
def test_gcn_matches_the_formula(sizes, bias):
    g = graph()
    conv = DenseGCNConv(*sizes, bias=bias)
    if bias:
        torch.nn.init.normal_(conv.bias)
    x = torch.randn(2, 3, g.num_nodes, sizes[0], requires_grad=True)
    a = g.adjacency()
    expected = a @ (x @ conv.lin.weight.T) + (conv.bias if bias else 0)
    out = conv(x, a)
    torch.testing.assert_close(out, expected)
    assert out.shape == (2, 3, g.num_nodes, sizes[1]) and out.dtype == torch.float32
    grad, = torch.autograd.grad(out.square().sum(), x)
    expected_grad, = torch.autograd.grad(expected.square().sum(), x)
    torch.testing.assert_close(grad, expected_grad)
    assert conv(x[0, 0], a).shape == (g.num_nodes, sizes[1])  # no batch dimension


def test_gated_conv_matches_a_loop_over_edges():
    g = graph(4)
    conv = DenseGatedGraphConv(6, num_edge_types=4, num_steps=2)
    a = g.message_adjacency()
    x = torch.randn(2, g.num_nodes, 6)
    w = conv.message_weight.view(4, 6, 6)
    state = x.clone()
    for _ in range(2):
        message = torch.zeros_like(state)
        for (src, dst), etype in zip(g.edge_index.T.tolist(), g.edge_type.tolist()):
            weight = a[etype, dst, src]
            message[:, dst] += weight * (state[:, src] @ w[etype] + conv.message_bias[etype])
        state = conv.gru(message.reshape(-1, 6), state.reshape(-1, 6)).reshape(state.shape)
    torch.testing.assert_close(conv(x, a), state, rtol=1e-5, atol=1e-5)


def test_gru_update_matches_torch_gru_cell():
    conv = DenseGatedGraphConv(6, num_edge_types=4)
    m, h = torch.randn(2, 5, 6), torch.randn(2, 5, 6)
    expected = conv.gru(m.reshape(-1, 6), h.reshape(-1, 6)).reshape(2, 5, 6)
    torch.testing.assert_close(conv.gru_update(m, h), expected)


def permute_graph(g: RobotGraph, perm: torch.Tensor):
    """Adjacencies of the graph with nodes renumbered: new node i is old node perm[i]."""
    return g.message_adjacency()[:, perm][:, :, perm], g.adjacency()[perm][:, perm]


@pytest.mark.parametrize("layer", ["gcn", "ggnn"])
def test_layers_are_permutation_equivariant(layer):
    g = graph()
    perm = torch.randperm(g.num_nodes)
    typed, sym = permute_graph(g, perm)
    x = torch.randn(4, g.num_nodes, 8)
    if layer == "gcn":
        conv = DenseGCNConv(8, 8)
        out, out_perm = conv(x, g.adjacency()), conv(x[:, perm], sym)
    else:
        conv = DenseGatedGraphConv(8, num_edge_types=4, num_steps=3)
        out, out_perm = conv(x, g.message_adjacency()), conv(x[:, perm], typed)
    torch.testing.assert_close(out[:, perm], out_perm, rtol=1e-5, atol=1e-5)


def test_ggnn_shapes_and_readouts():
    g = graph()
    x = torch.randn(2, 3, g.num_nodes, 17)
    assert GGNN(g, 17, 2)(x).shape == (2, 3, 17, 2)
    assert GGNN(g, 17, 1, readout="mean")(x).shape == (2, 3, 1)
    assert GGNN(g, 17, 1, hidden_size=48)(x).shape == (2, 3, 17, 1)
    with pytest.raises(ValueError, match="unknown readout 'max'"):
        GGNN(g, 17, 1, readout="max")


def test_ggnn_parameters_do_not_depend_on_the_robot():
    nets = {n: GGNN(graph(n), 17, 1) for n in (4, 6, 8, 40)}
    shapes = {n: {k: getattr(v, 'shape', v) for k, v in net.state_dict().items()} for n, net in nets.items()}
    assert shapes[4] == shapes[6] == shapes[8] == shapes[40]
    nets[8].load_state_dict(nets[6].state_dict())  # strict: same keys, same shapes
    # the same weights are the same function: the Centipede-6 network moved onto the 8-legged graph
    # computes what the Centipede-8 network with its loaded weights computes
    x8 = torch.randn(2, graph(8).num_nodes, 17)
    out8 = nets[8](x8)
    nets[6].set_graph(graph(8))
    torch.testing.assert_close(nets[6](x8), out8, rtol=0, atol=0)
    assert not torch.allclose(GGNN(graph(8), 17, 1)(x8), out8), "another network's weights compute another function"


def test_ggnn_uses_the_graph():
    g = graph(8)
    net = GGNN(g, 17, 1)
    x = torch.randn(1, g.num_nodes, 17)
    base = net(x)
    x2 = x.clone()
    x2[0, g.node_names.index("ankle_7")] += 1.0
    changed = (net(x2) - base).abs().squeeze() > 1e-7
    # ankle_7 -> righthip_7 -> body_3 -> body_2 -> body_1 -> root: 4 steps reach body_1, not the root
    assert changed[g.node_names.index("body_1")] and not changed[0]
    assert not changed[g.node_names.index("ankle_0")]


def test_ggnn_rejects_another_vocabulary():
    other = RobotGraph.from_mujoco(gnnpolicy.make_env("Ant-v5").model)
    net = GGNN(graph(), 17, 1)
    with pytest.raises(ValueError, match="differ from the network's"):
        net.set_graph(other)


def test_ggnn_under_torch_compile():
    g = graph()
    net = GGNN(g, 17, 1)
    compiled = torch.compile(net, backend="aot_eager", fullgraph=True)
    x = torch.randn(8, g.num_nodes, 17)
    torch.testing.assert_close(compiled(x), net(x))
    compiled(x).sum().backward()
    assert net.propagation.message_weight.grad is not None


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_ggnn_on_cuda():
    g = graph()
    net = GGNN(g, 17, 1).cuda()
    x = torch.randn(8, g.num_nodes, 17)
    torch.testing.assert_close(net(x.cuda()).cpu(), net.cpu()(x), rtol=1e-4, atol=1e-4)
