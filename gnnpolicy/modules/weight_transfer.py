"""Trained weights for another robot's networks: the GGNNs as they are, the MLPs by NerveNet's MLPAA.

A GGNN's weights are per node type, so they load into the GGNN of any robot with the same type
vocabulary. An MLP's first layer reads one robot's flattened node features and its last layer
writes one robot's actions. MLPAA (NerveNet's "MLP Activation Assigning" baseline) moves it to
another robot with the same hidden layers:

* an input (a node feature, found by node name and feature slot) or action (found by the name of
  its actuated node) that both robots have keeps its weights; for a Q network's action inputs
  the same holds;
* the weights of inputs and outputs that the source robot lacked start at zero, and so does the
  bias of a new output: a new motor's raw output starts at 0 (the middle of its bounds);
* the hidden layers are copied; a new action's log-std (PPO actors) starts at the mean of the
  source's log-stds.

Inputs and outputs the target lacks are dropped.
"""

from __future__ import annotations

import torch
from torch import nn

from gnnpolicy.modules.actor_critic import GraphInputCheck, MLPPolicyNet, MLPValueNet
from gnnpolicy.modules.deterministic import MLPDeterministicNet, MLPQNet

__all__ = ["graph_net", "load_transferred", "mlpaa_transfer"]

MLP_NETS = (MLPPolicyNet, MLPValueNet, MLPDeterministicNet, MLPQNet)


def graph_net(module: nn.Module) -> nn.Module:
    """The network inside an actor or critic of gnnpolicy's builders (the module that checks its
    robot's inputs)."""
    for sub in module.modules():
        if isinstance(dict(sub.named_children()).get("check"), GraphInputCheck):  # not wrappers that forward attributes
            return sub
    raise TypeError(f"{type(module).__name__} holds no gnnpolicy graph network (made by gnnpolicy's builders?)")


def _input_names(net: nn.Module) -> list[tuple]:
    graph, width = net.check.graph, net.check.in_features
    names = [("node", graph.node_names[int(i) // width], int(i) % width) for i in net.flat.flat_index]
    if isinstance(net, MLPQNet):
        names += [("action", name) for name in _action_names(net)]
    return names


def _action_names(net: nn.Module) -> list[str]:
    graph = net.check.graph
    return [graph.node_names[int(i)] for i in graph.actuator_nodes]


def _output_names(net: nn.Module) -> list:
    return _action_names(net) if isinstance(net, (MLPPolicyNet, MLPDeterministicNet)) else ["value"]


def _linears(net: nn.Module) -> list[nn.Linear]:
    return [m for m in net.net.modules() if isinstance(m, nn.Linear)]


@torch.no_grad()
def mlpaa_transfer(source: nn.Module, target: nn.Module) -> nn.Module:
    """Load ``source``'s MLP weights into ``target`` (built for another robot) by the MLPAA rule
    (module docstring); both are actors or critics of the same kind, or their networks. Returns
    ``target``.

    Example:
        >>> import gnnpolicy
        >>> env6 = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=1)
        >>> env8 = gnnpolicy.make_env("gnnpolicy/Centipede-8-v0", num_envs=1)
        >>> actor8 = mlpaa_transfer(gnnpolicy.make_mlp_actor(env6), gnnpolicy.make_mlp_actor(env8))
        >>> actor8(env8.reset())["action"].shape
        torch.Size([1, 22])
    """
    src, dst = graph_net(source), graph_net(target)
    if type(src) is not type(dst) or not isinstance(src, MLP_NETS):
        raise TypeError(f"MLPAA moves an MLP network to an MLP network of the same kind; got {type(src).__name__} "
                        f"into {type(dst).__name__}")
    src_layers, dst_layers = _linears(src), _linears(dst)
    src_hidden = [layer.out_features for layer in src_layers[:-1]]
    dst_hidden = [layer.out_features for layer in dst_layers[:-1]]
    if src_hidden != dst_hidden:
        raise ValueError(f"MLPAA keeps the hidden layers: the source MLP has hidden sizes {src_hidden}, the target "
                         f"{dst_hidden}; build the target with hidden_sizes={src_hidden}")
    last = len(src_layers) - 1
    for index, (a, b) in enumerate(zip(src_layers, dst_layers)):
        rows = _matches(_output_names(src), _output_names(dst)) if index == last else _identity(a.out_features)
        cols = _matches(_input_names(src), _input_names(dst)) if index == 0 else _identity(a.in_features)
        b.weight.zero_()
        b.bias.zero_()
        b.weight[rows[1][:, None], cols[1]] = a.weight[rows[0][:, None], cols[0]]
        b.bias[rows[1]] = a.bias[rows[0]]
    if isinstance(src, MLPPolicyNet):
        rows = _matches(_output_names(src), _output_names(dst))
        dst.log_std.fill_(src.log_std.mean())
        dst.log_std[rows[1]] = src.log_std[rows[0]]
    return target


def _identity(size: int) -> tuple[torch.Tensor, torch.Tensor]:
    index = torch.arange(size)
    return index, index


def _matches(source_names: list, target_names: list) -> tuple[torch.Tensor, torch.Tensor]:
    """``(source index, target index)`` of the names both lists hold."""
    where = {name: i for i, name in enumerate(source_names)}
    pairs = [(where[name], j) for j, name in enumerate(target_names) if name in where]
    if not pairs:
        return torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long)
    source, target = zip(*pairs)
    return torch.tensor(source), torch.tensor(target)


def load_transferred(target: nn.Module, state: dict, *, what: str = "the network") -> nn.Module:
    """``target.load_state_dict(state)`` with an error that names each weight whose shape differs
    (another GNN width, another number of propagation steps, ...)."""
    own = target.state_dict()
    wrong = [f"{key}: saved {tuple(value.shape)}, here {tuple(own[key].shape)}" for key, value in state.items()
             if key in own and hasattr(value, "shape") and tuple(value.shape) != tuple(own[key].shape)]
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if wrong or missing or unexpected:
        parts = [f"shapes differ ({'; '.join(wrong[:4])}{' ...' if len(wrong) > 4 else ''})"] if wrong else []
        parts += [f"weights missing from the saved ones: {missing[:4]}"] if missing else []
        parts += [f"saved weights this network has no place for: {unexpected[:4]}"] if unexpected else []
        raise ValueError(f"the saved weights do not fit {what}: " + "; ".join(parts)
                         + ". Build it with the sizes the weights were trained with")
    target.load_state_dict(state)
    return target
