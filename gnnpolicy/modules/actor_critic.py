"""TorchRL actors and critics built from GGNN and MLP networks, ready for the losses.

Every builder takes a :func:`gnnpolicy.make_env` env (its ``graph``, ``obs_map`` and
``action_spec``) and reads, by default, the three keys that env writes: ``node_obs``,
``node_type`` and ``node_actuated``. The node features' shape and the last two (node type ids
and motor mask) are checked against the robot the network was built for at every call outside
``torch.vmap`` and ``torch.compile``,
so a network on the env of another size, of disabled legs or of another robot with other node
types fails at its first step. (Two robots with the same nodes, types and motors but other
edges are not told apart; with ``in_keys`` of one key only the shape is checked.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypedDict, Unpack

import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator

from gnnpolicy.compat import is_vmapped
from gnnpolicy.graph.observation_map import ObservationMap
from gnnpolicy.graph.robot_graph import gather_actuators
from gnnpolicy.nn.ggnn import GGNN, mlp

__all__ = [
    "ACTION_DISTRIBUTIONS",
    "OUTPUT_STAGES",
    "BoundedOutput",
    "GRAPH_KEYS",
    "MODELS",
    "ActionHead",
    "FlatNodeFeatures",
    "GGNN_SIZES",
    "GGNNSizes",
    "GGNNPolicyNet",
    "GGNNValueNet",
    "GraphInputCheck",
    "MLPPolicyNet",
    "MLPValueNet",
    "action_bounds",
    "make_actor_critic",
    "make_ggnn_actor",
    "make_ggnn_critic",
    "make_mlp_actor",
    "make_mlp_critic",
    "ggnn_sizes",
]

MODELS = ("ggnn", "mlp")
#: ``"normal"``: a Gaussian whose mean is kept inside the bounds; ``"tanh_normal"``: TorchRL's
#: ``TanhNormal``, whose samples are inside the bounds too.
ACTION_DISTRIBUTIONS = ("normal", "tanh_normal")
#: The keys a :func:`gnnpolicy.make_env` env writes and the networks read.
GRAPH_KEYS = ("node_obs", "node_type", "node_actuated")


def orthogonal_init(module: nn.Module, output_gain: float) -> None:
    """Orthogonal weights (gain sqrt 2), zero biases, ``output_gain`` on the last Linear
    (the PPO convention of SB3 and of Oliva et al.)."""
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    for layer in linears:
        nn.init.orthogonal_(layer.weight, gain=math.sqrt(2))
        nn.init.zeros_(layer.bias)
    nn.init.orthogonal_(linears[-1].weight, gain=output_gain)


def action_bounds(action_spec: TensorSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """``(low, high)``, each ``[nu]`` float32, of a batched env's ``Bounded`` action spec."""
    if not isinstance(action_spec, Bounded):
        raise ValueError(
            f"the actors need a Bounded action spec (the robot's motor limits), got "
            f"{type(action_spec).__name__}"
        )
    low, high = (b.reshape(-1, b.shape[-1]).to("cpu", torch.float32) for b in (action_spec.space.low, action_spec.space.high))
    if not (torch.equal(low, low[:1].expand_as(low)) and torch.equal(high, high[:1].expand_as(high))):
        raise ValueError("the action bounds differ between the env's copies; one actor needs one set of bounds")
    if not bool((high[0] > low[0]).all()):
        raise ValueError(f"every action's high bound must exceed its low bound, got low {low[0].tolist()}, high {high[0].tolist()}")
    return low[0].clone(), high[0].clone()


#: ``"tanh"``: ``mid + half_range * tanh(raw)``, inside the bounds; ``"linear"``: ``raw``, clipped by the env.
OUTPUT_STAGES = ("tanh", "linear")


class BoundedOutput(nn.Module):
    """Raw per-motor outputs ``[*B, nu]`` to actions: ``"tanh"`` maps them onto ``[low, high]``
    (any bounds, asymmetric ones too), ``"linear"`` passes them on unbounded."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor, stage: str = "tanh"):
        super().__init__()
        if stage not in OUTPUT_STAGES:
            raise ValueError(f"unknown output stage {stage!r}; allowed: {OUTPUT_STAGES}")
        self.stage = stage
        self.register_buffer("mid", ((high + low) / 2).float(), persistent=False)
        self.register_buffer("half_range", ((high - low) / 2).float(), persistent=False)

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        return self.mid + self.half_range * torch.tanh(raw) if self.stage == "tanh" else raw

    def relative(self, action: torch.Tensor) -> torch.Tensor:
        """``action`` relative to the bounds: -1 at ``low``, 1 at ``high``."""
        return (action - self.mid) / self.half_range


class ActionHead(nn.Module):
    """Per-action raw outputs and log-stds -> the ``loc`` and ``scale`` of the action distribution.

    * ``"normal"`` (a Gaussian, :class:`~torchrl.modules.IndependentNormal`):
      ``loc = mid + half * tanh(raw)`` and ``scale = half * exp(log_std)``, where ``mid`` and
      ``half`` are the centre and half-width of each action's bounds. The mean (the
      deterministic action) stays inside the bounds and the spread is relative to the range:
      ``log_std = 0`` is a standard deviation of half the range on every robot. Samples can
      leave the bounds; the env clips them.
    * ``"tanh_normal"`` (:class:`~torchrl.modules.TanhNormal` on ``[low, high]``): ``loc`` and
      ``scale = exp(log_std)`` are those of the Gaussian before the squash, so every sample is
      inside the bounds.

    Shapes: ``raw [*B, nu]``, ``log_std [*B, nu]`` -> ``(loc [*B, nu], scale [*B, nu])``.
    """

    def __init__(self, low: torch.Tensor, high: torch.Tensor, distribution: str = "normal"):
        super().__init__()
        if distribution not in ACTION_DISTRIBUTIONS:
            raise ValueError(f"unknown action distribution {distribution!r}; allowed: {ACTION_DISTRIBUTIONS}")
        self.distribution = distribution
        self.bounds = BoundedOutput(low, high)

    def forward(self, raw: torch.Tensor, log_std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.distribution == "normal":
            return self.bounds(raw), self.bounds.half_range * log_std.exp()
        return raw, log_std.exp()


class GraphInputCheck(nn.Module):
    """Raises when a network's inputs are not the node features of the robot it was built for.

    Compares the shape of the node features and, when given, the env's node types and motor
    mask (``node_type``, ``node_actuated``, of the first batch element: a batch comes from one
    env) with the network's graph, so an actor built for one robot fails at the first step on
    the env of another size, of disabled legs or of a robot with other node types, naming both.
    Robots with the same nodes, types and motors but other edges pass. The type and motor check
    is skipped under ``torch.vmap`` and ``torch.compile`` (the eager calls of collection make it).
    """

    def __init__(self, obs_map: ObservationMap, keys: Sequence[str] = GRAPH_KEYS):
        super().__init__()
        graph = obs_map.graph
        self.graph = graph
        self.in_features = obs_map.num_features
        self.obs_size = obs_map.obs_size
        self.keys = tuple(keys)
        self.register_buffer("node_type", graph.node_type.clone(), persistent=False)
        self.register_buffer("actuated", graph.actuated_mask, persistent=False)

    def forward(self, node_obs: torch.Tensor, node_type=None, node_actuated=None) -> None:
        n, f = self.graph.num_nodes, self.in_features
        if node_obs.dim() < 2 or tuple(node_obs.shape[-2:]) != (n, f):
            hint = ""
            # [B, obs_size] or [obs_size]: a batch of node features has a node dimension besides
            if 1 <= node_obs.dim() <= 2 and node_obs.shape[-1] == self.obs_size:
                hint = " It looks like the flat observation: the graph env writes node features to 'node_obs'."
            raise ValueError(
                f"{self.keys[0]!r} has shape {tuple(node_obs.shape)}, but this network reads the node "
                f"features of {self.graph.describe()}: [..., {n} nodes, {f} features].{hint}"
            )
        if node_type is None or torch.compiler.is_compiling() or is_vmapped(node_type):
            return  # under vmap (GAE, TD3's critics) or compile: the eager calls checked the robot
        types = node_type.reshape(-1, node_type.shape[-1])[0]
        motors = None if node_actuated is None else node_actuated.reshape(-1, node_actuated.shape[-1])[0]
        same_types = types.shape[-1] == n and torch.equal(types, self.node_type)
        same_motors = motors is None or (motors.shape[-1] == n and torch.equal(motors, self.actuated))
        if not (same_types and same_motors):
            problems = []
            if not same_types:
                problems.append(f"node type ids {types.tolist()} (this network's: {self.node_type.tolist()})")
            if not same_motors:
                problems.append(f"motors on nodes {motors.nonzero().flatten().tolist()} (this network's: "
                                f"{self.actuated.nonzero().flatten().tolist()})")
            raise ValueError(
                f"this network was built for {self.graph.describe()}, but the env's robot differs: its "
                f"{' and '.join(problems)}, read from {self.keys[1]!r} and {self.keys[-1]!r}. "
                "Build the network from this env (gnnpolicy.transfer_policy moves trained weights to another robot)."
            )


class GGNNPolicyNet(nn.Module):
    """Per-actuator action parameters from a :class:`GGNN`, in the env's actuator order.

    One raw output per node, gathered at each actuator's node, then :class:`ActionHead`. The
    log-std is shared by node type, so no parameter depends on the number of legs.

    Shapes: ``node_obs [*B, N, F]`` (and optionally ``node_type [*B, N]``,
    ``node_actuated [*B, N]``, checked) -> ``(loc [*B, nu], scale [*B, nu])``.

    Args:
        obs_map: the robot's observation map (its graph and node feature width).
        low, high: ``[nu]`` action bounds.
        distribution, init_log_std: see :class:`ActionHead`.
        keys: the input keys, for error messages.
        **ggnn_kwargs: sizes of the :class:`~gnnpolicy.nn.GGNN`.
    """

    def __init__(
        self,
        obs_map: ObservationMap,
        low: torch.Tensor,
        high: torch.Tensor,
        *,
        distribution: str = "normal",
        init_log_std: float = 0.0,
        keys: Sequence[str] = GRAPH_KEYS,
        **ggnn_kwargs,
    ):
        super().__init__()
        graph = obs_map.graph
        if len(low) != graph.num_actions:
            raise ValueError(f"{graph.describe()} has {graph.num_actions} motors but the action bounds have {len(low)}")
        self.check = GraphInputCheck(obs_map, keys)
        self.ggnn = GGNN(graph, obs_map.num_features, 1, readout="node", **ggnn_kwargs)
        orthogonal_init(self.ggnn.output, output_gain=0.01)
        self.head = ActionHead(low, high, distribution)
        self.log_std = nn.Parameter(torch.full((len(graph.type_vocabulary),), float(init_log_std)))
        self.register_buffer("actuator_nodes", graph.actuator_nodes.clone(), persistent=False)
        self.register_buffer("actuator_type", graph.node_type[graph.actuator_nodes].clone(), persistent=False)

    def forward(self, node_obs: torch.Tensor, node_type=None, node_actuated=None):
        self.check(node_obs, node_type, node_actuated)
        raw = gather_actuators(self.ggnn(node_obs).squeeze(-1), self.actuator_nodes)
        return self.head(raw, self.log_std[self.actuator_type].expand_as(raw))


class GGNNValueNet(nn.Module):
    """A state value from a :class:`GGNN`: node states mean-pooled, then the output MLP.

    Shapes: ``node_obs [*B, N, F]`` -> ``[*B, 1]``.
    """

    def __init__(self, obs_map: ObservationMap, *, keys: Sequence[str] = GRAPH_KEYS, **ggnn_kwargs):
        super().__init__()
        self.check = GraphInputCheck(obs_map, keys)
        self.ggnn = GGNN(obs_map.graph, obs_map.num_features, 1, readout="mean", **ggnn_kwargs)
        orthogonal_init(self.ggnn.output, output_gain=1.0)

    def forward(self, node_obs: torch.Tensor, node_type=None, node_actuated=None) -> torch.Tensor:
        self.check(node_obs, node_type, node_actuated)
        return self.ggnn(node_obs)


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
    """The two-layer tanh MLP baseline on the flattened node features, a log-std per action.

    Shapes: ``node_obs [*B, N, F]`` -> ``(loc [*B, nu], scale [*B, nu])``.
    """

    def __init__(
        self,
        obs_map: ObservationMap,
        low: torch.Tensor,
        high: torch.Tensor,
        *,
        hidden_sizes: Sequence[int] = (64, 64),
        distribution: str = "normal",
        init_log_std: float = 0.0,
        keys: Sequence[str] = GRAPH_KEYS,
    ):
        super().__init__()
        if len(low) != obs_map.graph.num_actions:
            raise ValueError(f"{obs_map.graph.describe()} has {obs_map.graph.num_actions} motors but the action bounds "
                             f"have {len(low)}")
        self.check = GraphInputCheck(obs_map, keys)
        self.flat = FlatNodeFeatures(obs_map)
        self.net = mlp(self.flat.out_features, tuple(hidden_sizes), len(low))
        orthogonal_init(self.net, output_gain=0.01)
        self.head = ActionHead(low, high, distribution)
        self.log_std = nn.Parameter(torch.full((len(low),), float(init_log_std)))

    def forward(self, node_obs: torch.Tensor, node_type=None, node_actuated=None):
        self.check(node_obs, node_type, node_actuated)
        raw = self.net(self.flat(node_obs))
        return self.head(raw, self.log_std.expand_as(raw))


class MLPValueNet(nn.Module):
    """The MLP baseline critic on the flattened node features. ``[*B, N, F]`` -> ``[*B, 1]``."""

    def __init__(self, obs_map: ObservationMap, *, hidden_sizes: Sequence[int] = (64, 64), keys: Sequence[str] = GRAPH_KEYS):
        super().__init__()
        self.check = GraphInputCheck(obs_map, keys)
        self.flat = FlatNodeFeatures(obs_map)
        self.net = mlp(self.flat.out_features, tuple(hidden_sizes), 1)
        orthogonal_init(self.net, output_gain=1.0)

    def forward(self, node_obs: torch.Tensor, node_type=None, node_actuated=None) -> torch.Tensor:
        self.check(node_obs, node_type, node_actuated)
        return self.net(self.flat(node_obs))


# ------------------------------------------------------------------------------ builders
def _graph_env(env, builder: str):
    for attr in ("graph", "obs_map", "action_spec"):
        if not hasattr(env, attr):
            raise TypeError(
                f"{builder} takes an env made by gnnpolicy.make_env (it has .graph, .obs_map and "
                f".action_spec); got {type(env).__name__} without .{attr}"
            )
    if hasattr(env, "robots"):
        raise TypeError(
            f"{builder} builds a network for one robot; this env steps several ({env.robot_name}): use "
            "gnnpolicy.make_mixed_actor_critic (or gnnpolicy.modules.mixed_ggnn's builders)"
        )
    return env.obs_map


def _keys(in_keys: Sequence[str]) -> tuple[str, ...]:
    in_keys = (in_keys,) if isinstance(in_keys, str) else tuple(in_keys)
    if len(in_keys) not in (1, 3):
        raise ValueError(
            f"in_keys are (node features,) or (node features, node types, motor mask), got {list(in_keys)}"
        )
    return in_keys


def _record(module: nn.Module, model: str, kwargs: dict) -> nn.Module:
    """Remember how a builder made ``module`` (``module.build_args``), so that
    :func:`gnnpolicy.transfer_policy` can build the same network for another robot."""
    module.build_args = (model, kwargs)
    return module


def _actor(net: nn.Module, in_keys, action_spec, distribution: str, low, high) -> ProbabilisticActor:
    module = TensorDictModule(net, in_keys=list(in_keys), out_keys=["loc", "scale"])
    if distribution == "normal":
        dist_class, dist_kwargs = IndependentNormal, {}
    else:
        dist_class, dist_kwargs = TanhNormal, {"low": low, "high": high}
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=dist_class,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,
        # Sample unless told otherwise (e.g. ExplorationType.DETERMINISTIC for evaluation),
        # also in env.rollout, where TorchRL would otherwise take the mode.
        default_interaction_type=InteractionType.RANDOM,
    )


class GGNNSizes(TypedDict, total=False):
    """The :class:`~gnnpolicy.nn.GGNN`'s sizes, keywords of every GGNN actor and critic builder
    (defaults in :data:`GGNN_SIZES`)."""

    hidden_size: int
    num_steps: int
    obs_embedding: int
    type_embedding: int
    output_hidden_sizes: Sequence[int]


#: The GGNN builders' default sizes (NerveNet's: 64 hidden units, 4 propagation steps).
GGNN_SIZES: dict = dict(hidden_size=64, num_steps=4, obs_embedding=32, type_embedding=32, output_hidden_sizes=(64, 64))


def ggnn_sizes(builder: str, given: dict) -> dict:
    """``given`` sizes over :data:`GGNN_SIZES`; a keyword that is not a size raises, naming them."""
    unknown = sorted(set(given) - set(GGNN_SIZES))
    if unknown:
        raise TypeError(f"{builder}() got an unexpected keyword argument {unknown[0]!r}; besides its own arguments "
                        f"it takes the GGNN sizes {', '.join(GGNN_SIZES)}")
    sizes = {**GGNN_SIZES, **given}
    return dict(sizes, output_hidden_sizes=tuple(sizes["output_hidden_sizes"]))


def make_ggnn_actor(
    env,
    *,
    distribution: str = "normal",
    init_log_std: float = 0.0,
    in_keys: Sequence[str] = GRAPH_KEYS,
    **sizes: Unpack[GGNNSizes],
) -> ProbabilisticActor:
    """A stochastic GGNN actor for a :func:`gnnpolicy.make_env` env: one output per actuated
    node, in the env's action order.

    Reads ``in_keys`` (default ``node_obs``, ``node_type``, ``node_actuated``); writes ``loc``,
    ``scale``, ``action`` (a sample, or the mode under ``ExplorationType.DETERMINISTIC``) and
    ``action_log_prob``. ``distribution`` and ``init_log_std``: see :class:`ActionHead` (with
    ``"normal"``, ``init_log_std=0`` starts every motor's std at half its range).

    Args:
        env: the env (its graph, observation map and action bounds).
        sizes: the :class:`~gnnpolicy.nn.GGNN`'s sizes (:class:`GGNNSizes`; defaults
            :data:`GGNN_SIZES`).
        distribution: ``"normal"`` or ``"tanh_normal"``.
        init_log_std: initial log-std, one per node type.
        in_keys: the node feature key, or the three keys of the node features, the node types
            and the motor mask (checked against the actor's robot at every call).

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2)
        >>> actor = make_ggnn_actor(env, num_steps=2)
        >>> td = actor(env.reset())
        >>> td["action"].shape, bool(env.action_spec.is_in(td["loc"]))
        (torch.Size([2, 16]), True)
    """
    obs_map = _graph_env(env, "make_ggnn_actor")
    low, high = action_bounds(env.action_spec)
    keys = _keys(in_keys)
    sizes = ggnn_sizes("make_ggnn_actor", sizes)
    net = GGNNPolicyNet(obs_map, low, high, distribution=distribution, init_log_std=init_log_std, keys=keys, **sizes)
    actor = _actor(net, keys, env.action_spec, distribution, low, high)
    return _record(actor, "ggnn", dict(sizes, distribution=distribution, init_log_std=init_log_std, in_keys=keys))


def make_ggnn_critic(
    env,
    *,
    in_keys: Sequence[str] = GRAPH_KEYS,
    out_key: str = "state_value",
    **sizes: Unpack[GGNNSizes],
) -> ValueOperator:
    """A GGNN state-value critic (:class:`GGNNValueNet`) for a :func:`gnnpolicy.make_env` env.

    Reads ``in_keys``, writes ``out_key`` ``[*B, 1]``. Its weights, like the actor's, move to a
    robot of another size.
    """
    obs_map = _graph_env(env, "make_ggnn_critic")
    keys = _keys(in_keys)
    sizes = ggnn_sizes("make_ggnn_critic", sizes)
    critic = ValueOperator(GGNNValueNet(obs_map, keys=keys, **sizes), in_keys=list(keys), out_keys=[out_key])
    return _record(critic, "ggnn", dict(sizes, in_keys=keys, out_key=out_key))


def make_mlp_actor(
    env,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    distribution: str = "normal",
    init_log_std: float = 0.0,
    in_keys: Sequence[str] = GRAPH_KEYS,
) -> ProbabilisticActor:
    """The MLP baseline actor on the flattened (normalised) node features of one robot."""
    obs_map = _graph_env(env, "make_mlp_actor")
    low, high = action_bounds(env.action_spec)
    keys = _keys(in_keys)
    net = MLPPolicyNet(obs_map, low, high, hidden_sizes=hidden_sizes, distribution=distribution,
                       init_log_std=init_log_std, keys=keys)
    actor = _actor(net, keys, env.action_spec, distribution, low, high)
    return _record(actor, "mlp", dict(hidden_sizes=tuple(hidden_sizes), distribution=distribution,
                                      init_log_std=init_log_std, in_keys=keys))


def make_mlp_critic(
    env,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    in_keys: Sequence[str] = GRAPH_KEYS,
    out_key: str = "state_value",
) -> ValueOperator:
    """The MLP baseline critic on the flattened (normalised) node features of one robot."""
    obs_map = _graph_env(env, "make_mlp_critic")
    keys = _keys(in_keys)
    critic = ValueOperator(MLPValueNet(obs_map, hidden_sizes=hidden_sizes, keys=keys), in_keys=list(keys), out_keys=[out_key])
    return _record(critic, "mlp", dict(hidden_sizes=tuple(hidden_sizes), in_keys=keys, out_key=out_key))


ACTOR_BUILDERS = {"ggnn": make_ggnn_actor, "mlp": make_mlp_actor}
CRITIC_BUILDERS = {"ggnn": make_ggnn_critic, "mlp": make_mlp_critic}


def make_actor_critic(
    model: str, env, critic: str | None = None, *, actor_kwargs=None, critic_kwargs=None
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Actor of ``model`` and critic of ``critic`` (each ``"ggnn"`` or ``"mlp"``; the critic
    defaults to the actor's kind) for a :func:`gnnpolicy.make_env` env.

    ``actor_kwargs`` go to :func:`make_ggnn_actor` or :func:`make_mlp_actor`, ``critic_kwargs``
    to :func:`make_ggnn_critic` or :func:`make_mlp_critic`. NerveNet's own code pairs the GGNN
    policy with an MLP value network by default (``use_gnn_as_value=0``); an MLP critic sees the
    flattened node features, so unlike the GGNN it is tied to one robot.

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2)
        >>> actor, critic = make_actor_critic("ggnn", env, critic="mlp", actor_kwargs={"num_steps": 4})
        >>> td = critic(actor(env.reset()))
        >>> td["action"].shape, td["state_value"].shape
        (torch.Size([2, 16]), torch.Size([2, 1]))
    """
    critic = model if critic is None else critic
    for role, name in (("model", model), ("critic", critic)):
        if name not in MODELS:
            raise ValueError(f"unknown {role} {name!r}; allowed: {MODELS}")
    actor = ACTOR_BUILDERS[model](env, **dict(actor_kwargs or {}))
    value = CRITIC_BUILDERS[critic](env, **dict(critic_kwargs or {}))
    return actor, value
