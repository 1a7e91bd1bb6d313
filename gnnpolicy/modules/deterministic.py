"""Deterministic actors and Q-value networks for TorchRL's ``TD3Loss`` (and DDPG), GGNN and MLP.

Rusinov's TD3 changes to the GGNN policy are the defaults: the output stage ends with ``tanh``
and the map onto the motor bounds (``output_stage="tanh"``; ``"linear"`` is the plain output,
clipped by the env), and the hidden activations are ``tanh`` (``activation="relu"`` broke
training in the report). The Q networks see the action relative to its bounds (``-1`` at the
low bound, ``1`` at the high one), so a robot with +-0.4 motors and one with +-1 motors give a
Q network the same inputs for the same relative command.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import ValueOperator

from gnnpolicy.graph.observation_map import ObservationMap
from gnnpolicy.graph.robot_graph import gather_actuators
from gnnpolicy.modules.actor_critic import (
    GRAPH_KEYS,
    MODELS,
    FlatNodeFeatures,
    GraphInputCheck,
    _graph_env,
    _keys,
    _record,
    OUTPUT_STAGES,
    BoundedOutput,
    action_bounds,
    orthogonal_init,
)
from gnnpolicy.nn.ggnn import ACTIVATIONS, GGNN, mlp

__all__ = ["td3_noise", "td3_exploration", "GGNNDeterministicNet", "GGNNQNet", "MLPDeterministicNet",
           "MLPQNet", "make_td3_actor_critic"]

class GGNNDeterministicNet(nn.Module):
    """A deterministic action from a :class:`~gnnpolicy.nn.GGNN`: one output per actuated node
    (the shared output MLP), gathered in the env's action order, then :class:`BoundedOutput`.

    Shapes: ``node_obs [*B, N, F]`` (``node_type``, ``node_actuated`` ``[*B, N]`` checked) ->
    ``action [*B, nu]``.
    """

    def __init__(self, obs_map: ObservationMap, low, high, *, output_stage: str = "tanh",
                 keys: Sequence[str] = GRAPH_KEYS, **ggnn_kwargs):
        super().__init__()
        graph = obs_map.graph
        self.check = GraphInputCheck(obs_map, keys)
        self.ggnn = GGNN(graph, obs_map.num_features, 1, readout="node", **ggnn_kwargs)
        self.head = BoundedOutput(low, high, output_stage)
        self.register_buffer("actuator_nodes", graph.actuator_nodes.clone(), persistent=False)

    def forward(self, node_obs, node_type=None, node_actuated=None):
        self.check(node_obs, node_type, node_actuated)
        return self.head(gather_actuators(self.ggnn(node_obs).squeeze(-1), self.actuator_nodes))


class GGNNQNet(nn.Module):
    """``Q(s, a)`` from a :class:`~gnnpolicy.nn.GGNN`: each motor's relative command is one
    more feature of its node (zero on the other nodes), node states mean-pooled, output MLP.

    The action reaches its nodes by a product with a fixed ``[nu, N]`` 0/1 matrix, not an
    indexed write, so the network runs under ``torch.vmap`` (TD3Loss's ensemble of critics).

    Shapes: ``node_obs [*B, N, F]``, ``action [*B, nu]`` -> ``[*B, 1]``.
    """

    def __init__(self, obs_map: ObservationMap, low, high, *, keys: Sequence[str] = GRAPH_KEYS, **ggnn_kwargs):
        super().__init__()
        graph = obs_map.graph
        self.check = GraphInputCheck(obs_map, keys)
        self.ggnn = GGNN(graph, obs_map.num_features + 1, 1, readout="mean", **ggnn_kwargs)
        self.bounds = BoundedOutput(low, high)
        to_nodes = torch.zeros(graph.num_actions, graph.num_nodes)
        to_nodes[torch.arange(graph.num_actions), graph.actuator_nodes] = 1.0
        self.register_buffer("action_to_nodes", to_nodes, persistent=False)

    def forward(self, *inputs):
        """``(node_obs, [node_type, node_actuated,] action)``, as the in_keys give them."""
        *graph_inputs, action = inputs
        self.check(*graph_inputs)
        node_obs = graph_inputs[0]
        command = (self.bounds.relative(action) @ self.action_to_nodes).unsqueeze(-1)
        return self.ggnn(torch.cat([node_obs, command.to(node_obs.dtype)], dim=-1))


class MLPDeterministicNet(nn.Module):
    """The MLP baseline actor: flattened node features -> MLP -> :class:`BoundedOutput`."""

    def __init__(self, obs_map: ObservationMap, low, high, *, hidden_sizes: Sequence[int] = (64, 64),
                 output_stage: str = "tanh", activation: str = "tanh", keys: Sequence[str] = GRAPH_KEYS):
        super().__init__()
        self.check = GraphInputCheck(obs_map, keys)
        self.flat = FlatNodeFeatures(obs_map)
        self.net = mlp(self.flat.out_features, tuple(hidden_sizes), len(low), activation=ACTIVATIONS[activation])
        self.head = BoundedOutput(low, high, output_stage)

    def forward(self, node_obs, node_type=None, node_actuated=None):
        self.check(node_obs, node_type, node_actuated)
        return self.head(self.net(self.flat(node_obs)))


class MLPQNet(nn.Module):
    """The MLP baseline Q network: flattened node features and the relative action -> MLP -> ``[*B, 1]``
    (``layer_norm``: a LayerNorm after each hidden layer's product, a remedy for Q estimates that run away)."""

    def __init__(self, obs_map: ObservationMap, low, high, *, hidden_sizes: Sequence[int] = (256, 256),
                 activation: str = "relu", keys: Sequence[str] = GRAPH_KEYS, layer_norm: bool = False):
        super().__init__()
        self.check = GraphInputCheck(obs_map, keys)
        self.flat = FlatNodeFeatures(obs_map)
        self.bounds = BoundedOutput(low, high)
        self.net = mlp(self.flat.out_features + len(low), tuple(hidden_sizes), 1, activation=ACTIVATIONS[activation],
                       layer_norm=layer_norm)

    def forward(self, *inputs):
        *graph_inputs, action = inputs
        self.check(*graph_inputs)
        node_obs = graph_inputs[0]
        return self.net(torch.cat([self.flat(node_obs), self.bounds.relative(action)], dim=-1))


def make_td3_actor_critic(
    model: str,
    env,
    *,
    hidden_size: int = 64,
    num_steps: int = 4,
    critic_steps: int = 4,
    obs_embedding: int = 32,
    type_embedding: int = 32,
    output_hidden_sizes: Sequence[int] = (64, 64),
    hidden_sizes: Sequence[int] = (256, 256),
    output_stage: str = "tanh",
    activation: str = "tanh",
    critic: str = "ggnn",
    critic_layer_norm: bool = False,
    in_keys: Sequence[str] = GRAPH_KEYS,
) -> tuple[TensorDictModule, ValueOperator]:
    """A deterministic actor and a Q-value network for ``torchrl.objectives.TD3Loss``.

    The actor reads ``in_keys`` and writes ``action``; the Q network reads ``in_keys`` and
    ``action`` and writes ``state_action_value`` ``[*B, 1]``. ``model="ggnn"``: both are GGNNs
    (``hidden_size``, ``num_steps`` for the actor, ``critic_steps`` for the Q network, ...), and
    no parameter depends on the number of nodes; ``model="mlp"``: MLPs of ``hidden_sizes`` on
    the flattened node features (one robot). ``output_stage`` (``"tanh"`` or ``"linear"``) and
    ``activation`` (``"tanh"`` or ``"relu"``, of the GGNNs and of the MLP actor; the MLP Q
    network uses ReLU as in Fujimoto's TD3) are Rusinov's ablation switches. ``critic="mlp"``
    with ``model="ggnn"``: a GGNN actor beside MLP Q networks of ``hidden_sizes`` on the flattened
    node features and the action (NerveNet's pairing for PPO; a Q network of one robot's size).
    ``critic_layer_norm``: a LayerNorm after each hidden layer of the MLP Q networks.

    Example:
        >>> import gnnpolicy
        >>> from torchrl.objectives import TD3Loss
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2)
        >>> actor, qvalue = make_td3_actor_critic("ggnn", env, num_steps=2, critic_steps=2)
        >>> td = qvalue(actor(env.reset()))
        >>> td["action"].shape, td["state_action_value"].shape
        (torch.Size([2, 16]), torch.Size([2, 1]))
        >>> loss = TD3Loss(actor, qvalue, action_spec=env.action_spec_unbatched)
    """
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; allowed: {MODELS}")
    if critic_layer_norm and model == "ggnn" and critic != "mlp":
        raise ValueError("critic_layer_norm applies to MLP Q networks: pass critic='mlp' (or model='mlp')")
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; allowed: {tuple(ACTIVATIONS)}")
    obs_map = _graph_env(env, "make_td3_actor_critic")
    low, high = action_bounds(env.action_spec)
    keys = _keys(in_keys)
    if model == "ggnn":
        sizes = dict(hidden_size=hidden_size, obs_embedding=obs_embedding, type_embedding=type_embedding,
                     output_hidden_sizes=tuple(output_hidden_sizes), activation=activation)
        actor_net = GGNNDeterministicNet(obs_map, low, high, output_stage=output_stage, keys=keys,
                                         num_steps=num_steps, **sizes)
        if critic == "mlp":
            q_net = MLPQNet(obs_map, low, high, hidden_sizes=hidden_sizes, keys=keys, layer_norm=critic_layer_norm)
        elif critic == "ggnn":
            q_net = GGNNQNet(obs_map, low, high, keys=keys, num_steps=critic_steps, **sizes)
        else:
            raise ValueError(f"unknown critic {critic!r}; allowed: ggnn, mlp")
        orthogonal_init(actor_net.ggnn.output, output_gain=0.01)
        kwargs = dict(sizes, num_steps=num_steps, critic_steps=critic_steps)
        if critic == "mlp":  # recorded only when it differs, so that earlier runs' specs stay as they were
            kwargs |= dict(critic="mlp", hidden_sizes=tuple(hidden_sizes))
    else:
        actor_net = MLPDeterministicNet(obs_map, low, high, hidden_sizes=hidden_sizes, output_stage=output_stage,
                                        activation=activation, keys=keys)
        q_net = MLPQNet(obs_map, low, high, hidden_sizes=hidden_sizes, keys=keys, layer_norm=critic_layer_norm)
        kwargs = dict(hidden_sizes=tuple(hidden_sizes), activation=activation)
    if critic_layer_norm:  # recorded only when on, so that earlier runs' specs stay as they were
        kwargs |= dict(critic_layer_norm=True)
    actor = TensorDictModule(actor_net, in_keys=list(keys), out_keys=["action"])
    qvalue = ValueOperator(q_net, in_keys=[*keys, "action"], out_keys=["state_action_value"])
    kwargs |= dict(output_stage=output_stage, in_keys=keys)
    actor.algorithm = qvalue.algorithm = "td3"  # gnnpolicy.training.agent_spec tells the two kinds of runs apart
    return _record(actor, model, kwargs), _record(qvalue, model, kwargs)


def td3_exploration(actor: TensorDictModule, action_spec, sigma: float = 0.1) -> TensorDictSequential:
    """``actor`` followed by TorchRL's ``AdditiveGaussianModule``: Gaussian noise of standard
    deviation ``sigma`` times the motors' half range (Fujimoto's ``N(0, 0.1 max_action)``;
    TorchRL's module takes absolute units), projected back onto the bounds. The noise acts when
    the exploration type is random (collectors), not in deterministic evaluation.

    Example:
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> spec = Bounded(-0.4, 0.4, shape=(3,))
        >>> actor = TensorDictModule(lambda x: x.new_zeros(x.shape[:-1] + (3,)), in_keys=["node_obs"], out_keys=["action"])
        >>> policy = td3_exploration(actor, spec)
        >>> round(policy[-1].sigma.item(), 6)
        0.04
    """
    from torchrl.modules import AdditiveGaussianModule

    half_range = _equal_half_range(action_spec, "the exploration noise")
    scale = sigma * half_range
    return TensorDictSequential(actor, AdditiveGaussianModule(action_spec, sigma_init=scale, sigma_end=scale,
                                                              annealing_num_steps=1, safe=True))


def _equal_half_range(action_spec, what: str) -> float:
    low, high = action_bounds(action_spec)
    half_range = (high - low) / 2
    if not torch.allclose(half_range, half_range.flatten()[0]):
        raise ValueError(
            f"the motors' ranges differ ({half_range.min().item():g} to {half_range.max().item():g} either side of "
            f"their middle); {what} takes one scale for all motors: scale the actions to [-1, 1] first"
        )
    return half_range.flatten()[0].item()


def td3_noise(action_spec, policy_noise: float = 0.2, noise_clip: float = 0.5) -> dict[str, float]:
    """TD3Loss's ``policy_noise`` and ``noise_clip`` in absolute action units, from Fujimoto's
    values relative to the bounds (his code scales them by the action range; TorchRL's
    ``TD3Loss`` takes them as they are): a robot with +-0.4 motors gets noise 0.08, clipped at
    0.2, the same relative smoothing as noise 0.2 on +-1 motors.

    ``TD3Loss`` takes one number for all motors, so the motors' ranges must be equal.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> {key: round(value, 6) for key, value in td3_noise(Bounded(-0.4, 0.4, shape=(17,))).items()}
        {'policy_noise': 0.08, 'noise_clip': 0.2}
    """
    scale = _equal_half_range(action_spec, "TD3Loss's policy_noise")
    return {"policy_noise": policy_noise * scale, "noise_clip": noise_clip * scale}
