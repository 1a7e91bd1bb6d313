"""A GGNN actor and critic for batches of robots of several sizes (:func:`gnnpolicy.make_mixed_env`).

The networks are :class:`GGNNPolicyNet` and :class:`GGNNValueNet` run on one graph per sample
(:class:`~gnnpolicy.nn.PaddedGraphs`): the same parameters under the same names, so a policy
trained on the mix loads into :func:`make_ggnn_actor` of any one robot (and
:func:`gnnpolicy.transfer_policy` moves it), and each robot's rows of a mixed batch get the
actions its own graph would give them alone.
"""

from __future__ import annotations

from typing import Unpack

import torch
from torch import nn

from gnnpolicy.modules.actor_critic import (
    GGNNSizes,
    GGNNPolicyNet,
    GGNNValueNet,
    GraphInputCheck,
    _actor,
    _record,
    action_bounds,
    ggnn_sizes,
)
from gnnpolicy.nn.ggnn import PaddedGraphs
from torchrl.modules import ValueOperator

__all__ = ["MixedGraphCheck", "MixedGGNNPolicyNet", "MixedGGNNValueNet", "make_mixed_ggnn_actor",
           "make_mixed_ggnn_critic", "make_mixed_actor_critic"]


class MixedGraphCheck(GraphInputCheck):
    """Raises when a mixed batch does not fit the network: its node feature width, node count
    (the largest robot's), edge types or number of motors differ from what it was built for."""

    def __init__(self, env):
        super().__init__(env.obs_map, keys=("node_obs", "node_type", "adjacency"))
        self.num_nodes = env.base_env.num_nodes
        self.num_actions = env.base_env.num_actions
        self.edge_types = tuple(env.edge_types)

    def forward(self, node_obs: torch.Tensor, adjacency: torch.Tensor, actuator_nodes: torch.Tensor | None = None) -> None:
        n, f, k = self.num_nodes, self.in_features, len(self.edge_types)
        if node_obs.dim() < 2 or tuple(node_obs.shape[-2:]) != (n, f):
            raise ValueError(f"'node_obs' has shape {tuple(node_obs.shape)}; this network reads batches padded to "
                             f"{n} nodes of {f} features (gnnpolicy.make_mixed_env's)")
        if tuple(adjacency.shape[-3:]) != (k, n, n):
            raise ValueError(f"'adjacency' has shape {tuple(adjacency.shape)}; this network reads [..., {k} edge "
                             f"types {list(self.edge_types)}, {n}, {n}]")
        if actuator_nodes is not None and actuator_nodes.shape[-1] != self.num_actions:
            raise ValueError(f"'actuator_nodes' has {actuator_nodes.shape[-1]} motors; this network drives "
                             f"{self.num_actions}")


class MixedGGNNPolicyNet(GGNNPolicyNet):
    """:class:`GGNNPolicyNet` on a mixed batch: one action per entry of ``actuator_nodes``; past
    a robot's own motors (``action_mask`` False) the distribution is a constant (what the head
    gives for a zero output and log-std: with ``"normal"`` the middle of the bounds and half their
    width), so those entries add nothing to the PPO ratio, the KL or the gradient.

    Shapes: ``node_obs [*B, N, F]``, ``node_type [*B, N]``, ``adjacency [*B, K, N, N]``,
    ``node_mask [*B, N]``, ``actuator_nodes [*B, A]``, ``action_mask [*B, A]`` ->
    ``(loc [*B, A], scale [*B, A])``.
    """

    def __init__(self, env, low: torch.Tensor, high: torch.Tensor, **kwargs):
        super().__init__(env.obs_map, low, high, **kwargs)
        self.check = MixedGraphCheck(env)
        padding_loc, padding_scale = self.head(torch.zeros_like(low), torch.zeros_like(low))
        self.register_buffer("padding_loc", padding_loc.detach(), persistent=False)
        self.register_buffer("padding_scale", padding_scale.detach(), persistent=False)

    def forward(self, node_obs, node_type, adjacency, node_mask, actuator_nodes, action_mask):
        self.check(node_obs, adjacency, actuator_nodes)
        graphs = PaddedGraphs(node_type, adjacency, node_mask, self.check.edge_types)
        raw = self.ggnn(node_obs, graphs).squeeze(-1).gather(-1, actuator_nodes)
        log_std = self.log_std[node_type.gather(-1, actuator_nodes)]
        loc, scale = self.head(raw, log_std)
        return (torch.where(action_mask, loc, self.padding_loc.expand_as(loc)),
                torch.where(action_mask, scale, self.padding_scale.expand_as(scale)))


class MixedGGNNValueNet(GGNNValueNet):
    """:class:`GGNNValueNet` on a mixed batch: each robot's own node states mean-pooled.

    Shapes: ``node_obs [*B, N, F]``, ``node_type [*B, N]``, ``adjacency [*B, K, N, N]``,
    ``node_mask [*B, N]`` -> ``[*B, 1]``.
    """

    def __init__(self, env, **ggnn_kwargs):
        super().__init__(env.obs_map, **ggnn_kwargs)
        self.check = MixedGraphCheck(env)

    def forward(self, node_obs, node_type, adjacency, node_mask):
        self.check(node_obs, adjacency)
        return self.ggnn(node_obs, PaddedGraphs(node_type, adjacency, node_mask, self.check.edge_types))


ACTOR_KEYS = ("node_obs", "node_type", "adjacency", "node_mask", "actuator_nodes", "action_mask")
CRITIC_KEYS = ACTOR_KEYS[:4]


def _mixed_env(env, builder: str):
    if not hasattr(env, "robots") or not hasattr(env, "edge_types"):
        raise TypeError(f"{builder} takes an env made by gnnpolicy.make_mixed_env; got {type(env).__name__} "
                        "(for one robot use make_ggnn_actor / make_ggnn_critic)")


def make_mixed_ggnn_actor(
    env,
    *,
    distribution: str = "normal",
    init_log_std: float = 0.0,
    **sizes: Unpack[GGNNSizes],
) -> nn.Module:
    """A stochastic GGNN actor for a :func:`gnnpolicy.make_mixed_env` env (the arguments of
    :func:`make_ggnn_actor`). Reads the mixed batch's graph keys, writes ``loc``, ``scale``,
    ``action`` ``[*B, A]`` and ``action_log_prob``.

    Example:
        >>> import gnnpolicy
        >>> from gnnpolicy.modules.mixed_ggnn import make_mixed_ggnn_actor
        >>> env = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", [{"num_legs": 4}, {"num_legs": 6}], 2)
        >>> td = make_mixed_ggnn_actor(env, num_steps=2)(env.reset())
        >>> td["action"].shape, td["action_mask"].sum(-1).tolist()
        (torch.Size([2, 16]), [10, 16])
    """
    _mixed_env(env, "make_mixed_ggnn_actor")
    low, high = action_bounds(env.action_spec)
    sizes = ggnn_sizes("make_mixed_ggnn_actor", sizes)
    net = MixedGGNNPolicyNet(env, low, high, distribution=distribution, init_log_std=init_log_std, **sizes)
    actor = _actor(net, ACTOR_KEYS, env.action_spec, distribution, low, high)
    # recorded as a GGNN actor: its weights are one, and gnnpolicy.transfer_policy builds one for a robot
    return _record(actor, "ggnn", dict(sizes, distribution=distribution, init_log_std=init_log_std))


def make_mixed_ggnn_critic(
    env,
    *,
    out_key: str = "state_value",
    **sizes: Unpack[GGNNSizes],
) -> ValueOperator:
    """A GGNN state-value critic for a :func:`gnnpolicy.make_mixed_env` env (the arguments of
    :func:`make_ggnn_critic`)."""
    _mixed_env(env, "make_mixed_ggnn_critic")
    sizes = ggnn_sizes("make_mixed_ggnn_critic", sizes)
    critic = ValueOperator(MixedGGNNValueNet(env, **sizes), in_keys=list(CRITIC_KEYS), out_keys=[out_key])
    return _record(critic, "ggnn", dict(sizes, out_key=out_key))


def make_mixed_actor_critic(model: str, env, critic: str | None = None, *, actor_kwargs=None, critic_kwargs=None):
    """:func:`make_actor_critic` for a mixed env: both networks GGNNs (an MLP reads one robot's
    observation size, so it cannot span several)."""
    critic = model if critic is None else critic
    if (model, critic) != ("ggnn", "ggnn"):
        raise ValueError(f"robots of several sizes need a GGNN actor and critic, got model={model!r}, "
                         f"critic={critic!r}: an MLP is tied to one robot's observation size")
    return (make_mixed_ggnn_actor(env, **dict(actor_kwargs or {})),
            make_mixed_ggnn_critic(env, **dict(critic_kwargs or {})))
