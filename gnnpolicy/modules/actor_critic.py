"""TorchRL actors and critics built from GGNN and MLP networks, ready for the losses."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

from gnnpolicy.graph.observation_map import ObservationMap
from gnnpolicy.graph.robot_graph import RobotGraph
from gnnpolicy.nn.ggnn import GGNN, mlp

__all__ = [
    "GGNNPolicyNet",
    "MLPPolicyNet",
    "FlatNodeFeatures",
    "make_ggnn_actor",
    "make_ggnn_critic",
    "make_mlp_actor",
    "make_mlp_critic",
    "make_actor_critic",
    "MODELS",
]

MODELS = ("ggnn", "mlp")


def orthogonal_init(module: nn.Module, output_gain: float) -> None:
    """Orthogonal weights (gain sqrt 2), zero biases, ``output_gain`` on the last Linear
    (the PPO convention that SB3 and the second seed follow)."""
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    for layer in linears:
        nn.init.orthogonal_(layer.weight, gain=math.sqrt(2))
        nn.init.zeros_(layer.bias)
    nn.init.orthogonal_(linears[-1].weight, gain=output_gain)


class GGNNPolicyNet(nn.Module):
    """Per-node action means from a :class:`GGNN`, in the env's actuator order, with a
    log-std shared by node type (so it, too, does not depend on the number of actions).

    Shapes: ``node_obs [*B, N, F]`` -> ``(loc [*B, nu], scale [*B, nu])``.
    """

    def __init__(self, graph: RobotGraph, in_features: int, init_log_std: float = 0.0, **ggnn_kwargs):
        super().__init__()
        self.ggnn = GGNN(graph, in_features, 1, readout="node", **ggnn_kwargs)
        orthogonal_init(self.ggnn.output, output_gain=0.01)
        self.log_std = nn.Parameter(torch.full((len(graph.type_vocabulary),), float(init_log_std)))
        self.set_graph(graph)

    def set_graph(self, graph: RobotGraph) -> None:
        self.ggnn.set_graph(graph)
        device = self.log_std.device
        self.register_buffer("actuator_nodes", graph.actuator_nodes.to(device), persistent=False)
        self.register_buffer(
            "actuator_type", graph.node_type[graph.actuator_nodes].to(device), persistent=False
        )

    def forward(self, node_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.ggnn(node_obs).squeeze(-1)[..., self.actuator_nodes]
        scale = self.log_std[self.actuator_type].exp().expand_as(loc)
        return loc, scale


class FlatNodeFeatures(nn.Module):
    """The real (unpadded) entries of ``node_obs [*B, N, F]`` as one vector ``[*B, K]``."""

    def __init__(self, obs_map: ObservationMap):
        super().__init__()
        self.register_buffer("flat_index", obs_map.mask.reshape(-1).nonzero().reshape(-1), persistent=False)

    @property
    def out_features(self) -> int:
        return len(self.flat_index)

    def forward(self, node_obs: torch.Tensor) -> torch.Tensor:
        return node_obs.flatten(-2).index_select(-1, self.flat_index)


class MLPPolicyNet(nn.Module):
    """The two-layer tanh MLP baseline on the flattened node features, with a per-action
    log-std. Shapes: ``node_obs [*B, N, F]`` -> ``(loc [*B, nu], scale [*B, nu])``."""

    def __init__(self, obs_map: ObservationMap, num_actions: int, hidden: Sequence[int] = (64, 64), init_log_std: float = 0.0):
        super().__init__()
        self.flat = FlatNodeFeatures(obs_map)
        self.net = mlp(self.flat.out_features, tuple(hidden), num_actions)
        orthogonal_init(self.net, output_gain=0.01)
        self.log_std = nn.Parameter(torch.full((num_actions,), float(init_log_std)))

    def forward(self, node_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(self.flat(node_obs))
        return loc, self.log_std.exp().expand_as(loc)


def _actor(net: nn.Module, in_keys, action_spec) -> ProbabilisticActor:
    module = TensorDictModule(net, in_keys=list(in_keys), out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=IndependentNormal,
        return_log_prob=True,
        # Sample unless told otherwise (e.g. ExplorationType.DETERMINISTIC for evaluation),
        # also in env.rollout, where TorchRL would otherwise take the mode.
        default_interaction_type=InteractionType.RANDOM,
    )


def make_ggnn_actor(
    graph: RobotGraph,
    in_features: int,
    *,
    action_spec: TensorSpec | None = None,
    in_keys: Sequence[str] = ("node_obs",),
    **ggnn_kwargs,
) -> ProbabilisticActor:
    """A stochastic GGNN actor: one Gaussian per actuated node, in the env's action order.

    Reads ``in_keys`` (default ``"node_obs"``), writes ``loc``, ``scale``, ``action`` and
    ``action_log_prob``. ``ggnn_kwargs`` go to :class:`GGNN` (``hidden``, ``num_steps``...).
    """
    return _actor(GGNNPolicyNet(graph, in_features, **ggnn_kwargs), in_keys, action_spec)


def make_ggnn_critic(
    graph: RobotGraph,
    in_features: int,
    *,
    in_keys: Sequence[str] = ("node_obs",),
    out_key: str = "state_value",
    **ggnn_kwargs,
) -> ValueOperator:
    """A GGNN state-value critic: node states mean-pooled, then the output MLP."""
    net = GGNN(graph, in_features, 1, readout="mean", **ggnn_kwargs)
    orthogonal_init(net.output, output_gain=1.0)
    return ValueOperator(net, in_keys=list(in_keys), out_keys=[out_key])


def make_mlp_actor(
    obs_map: ObservationMap,
    num_actions: int,
    *,
    action_spec: TensorSpec | None = None,
    in_keys: Sequence[str] = ("node_obs",),
    hidden: Sequence[int] = (64, 64),
) -> ProbabilisticActor:
    """The MLP baseline actor on the flattened (normalised) node features."""
    return _actor(MLPPolicyNet(obs_map, num_actions, hidden), in_keys, action_spec)


def make_mlp_critic(
    obs_map: ObservationMap,
    *,
    in_keys: Sequence[str] = ("node_obs",),
    out_key: str = "state_value",
    hidden: Sequence[int] = (64, 64),
) -> ValueOperator:
    """The MLP baseline critic on the flattened (normalised) node features."""
    flat = FlatNodeFeatures(obs_map)
    net = mlp(flat.out_features, tuple(hidden), 1)
    orthogonal_init(net, output_gain=1.0)
    return ValueOperator(nn.Sequential(flat, net), in_keys=list(in_keys), out_keys=[out_key])


def make_actor_critic(
    model: str, env, *, critic: str | None = None, critic_steps: int | None = None, **kwargs
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Actor of ``model`` and critic of ``critic`` (each ``"ggnn"`` or ``"mlp"``; the critic
    defaults to the actor's kind) for a :func:`gnnpolicy.make_env` env.

    ``kwargs`` go to the GGNN (``hidden``, ``num_steps``, ...) or to the MLP (``hidden``);
    ``critic_steps`` gives a GGNN critic its own number of propagation steps. NerveNet's own
    code pairs the GGNN policy with an MLP value network by default (``use_gnn_as_value=0``);
    an MLP critic sees the flattened node features, so unlike the GGNN it is tied to one robot.

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2)
        >>> actor, critic = make_actor_critic("ggnn", env, critic="mlp")
        >>> td = critic(actor(env.reset()))
        >>> td["action"].shape, td["state_value"].shape
        (torch.Size([2, 16]), torch.Size([2, 1]))
    """
    critic = model if critic is None else critic
    for role, name in (("model", model), ("critic", critic)):
        if name not in MODELS:
            raise ValueError(f"unknown {role} {name!r}; allowed: {MODELS}")
    if model == "mlp" and set(kwargs) - {"hidden"}:
        raise ValueError(f"the mlp model takes only `hidden`, got {sorted(set(kwargs) - {'hidden'})}")
    in_features = env.obs_map.num_features
    if model == "ggnn":
        actor = make_ggnn_actor(env.graph, in_features, action_spec=env.action_spec, **kwargs)
    else:
        actor = make_mlp_actor(env.obs_map, env.graph.num_actions, action_spec=env.action_spec,
                               hidden=kwargs.get("hidden", (64, 64)))
    if critic == "ggnn":
        critic_kwargs = {k: v for k, v in kwargs.items() if k != "init_log_std"}
        if model == "mlp":
            critic_kwargs.pop("hidden", None)  # the MLP's hidden sizes are not a GGNN width
        if critic_steps is not None:
            critic_kwargs["num_steps"] = critic_steps
        value = make_ggnn_critic(env.graph, in_features, **critic_kwargs)
    else:
        hidden = kwargs.get("hidden", (64, 64)) if model == "mlp" else (64, 64)
        value = make_mlp_critic(env.obs_map, hidden=hidden)
    return actor, value
