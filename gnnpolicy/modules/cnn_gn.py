"""The models of Oliva et al.'s CNN-GN paper for the reaching tasks, as TorchRL actors and critics.

Five models (:data:`REACH_MODELS`), each an actor and a critic for a
``gnnpolicy.make_env("gnnpolicy/PlanarReach-v0" | "gnnpolicy/ArmReach-v0")`` env:

* ``cnn-gn``: the image feature (:class:`~gnnpolicy.nn.ImageEncoder`, trained on its own) through
  the global input model ``Linear(128 -> 128) + tanh``, each joint's state through the joint
  input model ``Linear(F -> 32) + tanh``; node features ``u' || q'_i``; two GCN layers (hidden
  256, ReLU) over the arm's joints (the chain, self loops, and edges from the last joint into
  every other); mean pool; ``Linear(256 -> n)``: the action means.
* ``cnn-mlp``: the same inputs, an MLP (two 256 ReLU layers) on ``u' || q'_1 || ... || q'_n``.
* ``cnn-mlp-img``: the image only: the MLP on ``u'``.
* ``gn``: ``cnn-gn`` with the full numeric ``state`` (target included) in place of the image
  feature.
* ``mlp``: the MLP on ``state``.

Every critic is an MLP (two 256 ReLU layers) on ``u' || q'`` with input models of its own (on
``state`` for ``mlp``). Actions: a Gaussian with one learned standard deviation for all joints
(:class:`~gnnpolicy.modules.ActionHead`, ``"normal"``: the mean inside the bounds). Orthogonal
initialisation, gains sqrt(2), 1 for the value output and 0.01 for the policy output.

The ablations of ``cnn-gn`` and ``gn``: ``input_models=False`` (raw ``u || q_i`` into the GCN),
``output="shared"`` (each node's action from one output layer shared by the nodes) and
``output="per_node"`` (each node's action from its own output layer).

The image models read ``image_feature``. The actor and critic a builder returns compute it
from ``pixels`` themselves (the encoder is their first module, always without gradient), so
they run on a plain env and a checkpoint of them is a whole policy; in training the env
computes it once per frame (:class:`~gnnpolicy.transforms.ImageFeatures` on the same encoder) and the loss uses
:func:`without_encoder` of each, so PPO never recomputes it and never reaches the encoder.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator

from tensordict.nn import InteractionType
from torchrl.modules import IndependentNormal

from gnnpolicy.modules.actor_critic import ActionHead, _graph_env, _record, action_bounds
from gnnpolicy.nn.gcn_conv import DenseGCNConv
from gnnpolicy.nn.image_encoder import ImageEncoder
from gnnpolicy.transforms.image_features import pixels_to_image

__all__ = [
    "IMAGE_FEATURE",
    "IMAGE_MODELS",
    "OUTPUT_MODELS",
    "REACH_MODELS",
    "PixelFeatures",
    "ReachPolicyNet",
    "ReachValueNet",
    "joint_adjacency",
    "make_reach_actor_critic",
    "reach_encoder",
    "without_encoder",
]

REACH_MODELS = ("cnn-gn", "cnn-mlp", "cnn-mlp-img", "gn", "mlp")
#: How a graph model turns node states into actions: ``"pooled"`` (mean pool, one linear layer
#: to the n actions: the paper's), ``"shared"`` (one linear layer per node, shared), ``"per_node"``.
OUTPUT_MODELS = ("pooled", "shared", "per_node")
IMAGE_FEATURE = "image_feature"
#: The models that read camera images (their envs render them).
IMAGE_MODELS = ("cnn-gn", "cnn-mlp", "cnn-mlp-img")
_GRAPH_MODELS = ("cnn-gn", "gn")


class PixelFeatures(nn.Module):
    """``pixels`` ``[*B, H, W, C]`` uint8 -> the encoder's feature ``[*B, m]``, never with
    gradient: the encoder trains on its own (:class:`~gnnpolicy.training.reach_encoder.EncoderStep`)."""

    def __init__(self, encoder: ImageEncoder):
        super().__init__()
        self.encoder = encoder

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.encoder(pixels_to_image(pixels))


def joint_adjacency(graph, *, end_effector_edges: bool = True) -> torch.Tensor:
    """The GCN adjacency ``D^-1/2 (A + I) D^-1/2`` ``[n, n]`` of the graph's actuated joints (in
    action order), the robot's edges between them; ``end_effector_edges`` adds an edge from the
    last joint (the one that carries the end effector) into every other, as Oliva et al. do (the
    default; ``False``: the chain and self loops only). Row
    ``i`` holds what node ``i`` gathers; ``D`` is the diagonal of the row sums (in-degrees), so
    with those edges the matrix is no longer symmetric."""
    nodes = graph.actuator_nodes
    full = torch.zeros(graph.num_nodes, graph.num_nodes)
    src, dst = graph.edge_index
    full[dst, src] = 1.0
    a = full[nodes][:, nodes]
    if end_effector_edges:
        a[:, -1] = 1.0
    a = torch.maximum(a, torch.eye(len(nodes)))
    inv_sqrt = a.sum(1).rsqrt()
    return inv_sqrt[:, None] * a * inv_sqrt[None, :]


def _mlp(in_features: int, hidden: Sequence[int], out_features: int) -> nn.Sequential:
    layers, size = [], in_features
    for width in hidden:
        layers += [nn.Linear(size, width), nn.ReLU()]
        size = width
    return nn.Sequential(*layers, nn.Linear(size, out_features))


def _orthogonal(module: nn.Module, output: nn.Linear | nn.Parameter | None, gain: float) -> None:
    """Orthogonal weights with gain sqrt 2 and zero biases; ``gain`` for ``output``."""
    for layer in module.modules():
        if isinstance(layer, (nn.Linear, DenseGCNConv)):
            linear = layer.lin if isinstance(layer, DenseGCNConv) else layer
            nn.init.orthogonal_(linear.weight, gain=math.sqrt(2))
            bias = layer.bias
            if bias is not None:
                nn.init.zeros_(bias)
    if isinstance(output, nn.Linear):
        nn.init.orthogonal_(output.weight, gain=gain)
    elif output is not None:  # the per-node output layers' weights, [n, hidden]
        nn.init.orthogonal_(output, gain=gain)


class InputModels(nn.Module):
    """The global and joint input models: ``Linear + tanh`` each (``enabled=False``: identity).
    ``global_in`` ``[*B, G]``, ``node_obs`` ``[*B, N, F]`` (all the robot's nodes; the joints'
    rows are taken) -> ``(u' [*B, G'], q' [*B, n, F'])``; ``q'`` is ``None`` without joints."""

    def __init__(self, global_size: int, joint_size: int | None, joint_nodes: torch.Tensor, *,
                 global_out: int = 128, joint_out: int = 32, enabled: bool = True):
        super().__init__()
        self.enabled = enabled
        self.register_buffer("joint_nodes", joint_nodes.clone(), persistent=False)
        self.global_model = nn.Linear(global_size, global_out) if enabled else nn.Identity()
        self.joint_model = nn.Linear(joint_size, joint_out) if enabled and joint_size is not None else nn.Identity()
        self.global_size = global_out if enabled else global_size
        self.joint_size = None if joint_size is None else (joint_out if enabled else joint_size)

    def forward(self, global_in: torch.Tensor, node_obs: torch.Tensor | None = None):
        u = torch.tanh(self.global_model(global_in)) if self.enabled else global_in
        if node_obs is None:
            return u, None
        q = node_obs.index_select(-2, self.joint_nodes)
        return u, torch.tanh(self.joint_model(q)) if self.enabled else q


class ReachPolicyNet(nn.Module):
    """Inputs -> ``(loc, scale)`` of the action distribution: a GCN (``body="gcn"``) or an MLP
    (``body="mlp"``) on the input models' outputs (module docstring).

    Shapes: ``global_in [*B, G]`` and, with joints, ``node_obs [*B, N, F]`` ->
    ``loc, scale [*B, n]``.
    """

    def __init__(self, body: str, inputs: InputModels, adjacency: torch.Tensor | None, low: torch.Tensor,
                 high: torch.Tensor, *, hidden: int = 256, output: str = "pooled", init_log_std: float = 0.0):
        super().__init__()
        if output not in OUTPUT_MODELS:
            raise ValueError(f"output={output!r}; allowed: {', '.join(OUTPUT_MODELS)}")
        if body == "mlp" and output != "pooled":
            raise ValueError(f"output={output!r} needs a graph model (cnn-gn or gn): an MLP has no per-node states")
        self.body, self.output, self.inputs = body, output, inputs
        n = len(low)
        if body == "gcn":
            self.register_buffer("adjacency", adjacency.clone(), persistent=False)
            node_size = inputs.global_size + inputs.joint_size
            self.convs = nn.ModuleList([DenseGCNConv(node_size, hidden), DenseGCNConv(hidden, hidden)])
            if output == "per_node":
                self.node_weight = nn.Parameter(torch.empty(n, hidden))
                self.node_bias = nn.Parameter(torch.zeros(n))
                output_layer = self.node_weight
            else:
                self.out = output_layer = nn.Linear(hidden, n if output == "pooled" else 1)
        else:
            size = inputs.global_size + (0 if inputs.joint_size is None else n * inputs.joint_size)
            self.mlp = _mlp(size, (hidden, hidden), n)
            output_layer = self.mlp[-1]
        self.log_std = nn.Parameter(torch.full((1,), float(init_log_std)))  # one for every joint
        self.head = ActionHead(low, high, "normal")
        _orthogonal(self, output_layer, 0.01)

    def forward(self, global_in: torch.Tensor, node_obs: torch.Tensor | None = None):
        u, q = self.inputs(global_in, node_obs)
        if self.body == "mlp":
            x = u if q is None else torch.cat([u, q.flatten(-2)], -1)
            raw = self.mlp(x)
        else:
            x = torch.cat([u.unsqueeze(-2).expand(*q.shape[:-1], u.shape[-1]), q], -1)
            for conv in self.convs:
                x = torch.relu(conv(x, self.adjacency))
            if self.output == "pooled":
                raw = self.out(x.mean(-2))
            elif self.output == "shared":
                raw = self.out(x).squeeze(-1)
            else:
                raw = (x * self.node_weight).sum(-1) + self.node_bias
        return self.head(raw, self.log_std.expand_as(raw))


class ReachValueNet(nn.Module):
    """The critic: an MLP (two 256 ReLU layers) on ``u' || q'`` of its own input models.
    Shapes as :class:`ReachPolicyNet`'s inputs -> ``[*B, 1]``."""

    def __init__(self, inputs: InputModels, num_joints: int, *, hidden: int = 256):
        super().__init__()
        self.inputs = inputs
        size = inputs.global_size + (0 if inputs.joint_size is None else num_joints * inputs.joint_size)
        self.mlp = _mlp(size, (hidden, hidden), 1)
        _orthogonal(self, self.mlp[-1], 1.0)

    def forward(self, global_in: torch.Tensor, node_obs: torch.Tensor | None = None) -> torch.Tensor:
        u, q = self.inputs(global_in, node_obs)
        return self.mlp(u if q is None else torch.cat([u, q.flatten(-2)], -1))


def reach_encoder(actor: nn.Module) -> ImageEncoder | None:
    """The image encoder inside an actor or critic of :func:`make_reach_actor_critic`."""
    for module in actor.modules():
        if isinstance(module, PixelFeatures):
            return module.encoder
    return None


def without_encoder(module: ProbabilisticActor | TensorDictSequential) -> nn.Module:
    """The actor or critic of :func:`make_reach_actor_critic` minus its image encoder (the same
    parameters): it reads ``image_feature`` from the tensordict, as the loss does. A model
    without images is returned as it is."""
    if reach_encoder(module) is None:
        return module
    if isinstance(module, ProbabilisticActor):
        return _probabilistic(module.module[0][-1], module.spec["action"])  # (features, net) -> net
    return module[-1]


def _probabilistic(module, action_spec) -> ProbabilisticActor:
    # Sample unless told otherwise (ExplorationType.DETERMINISTIC for evaluation), as the Centipede actors do.
    return ProbabilisticActor(module, in_keys=["loc", "scale"], spec=action_spec, distribution_class=IndependentNormal,
                              return_log_prob=True, default_interaction_type=InteractionType.RANDOM)


def _in_keys(model: str) -> list[str]:
    first = IMAGE_FEATURE if model in IMAGE_MODELS else "state"
    return [first] if model in ("cnn-mlp-img", "mlp") else [first, "node_obs"]


def make_reach_actor_critic(
    model: str,
    env,
    *,
    input_models: bool = True,
    output: str = "pooled",
    hidden: int = 256,
    image_size: int | None = None,
    image_features: int = 128,
    init_log_std: float = 0.0,
    end_effector_edges: bool = True,
) -> tuple[ProbabilisticActor, nn.Module]:
    """The actor and critic of ``model`` (:data:`REACH_MODELS`) for a reaching env.

    The actor reads ``pixels`` (image models) or ``state``, and ``node_obs`` (models with
    joint states); writes ``loc``, ``scale``, ``action`` and ``action_log_prob``. The critic
    reads the same and writes ``state_value``. The image models' actor and critic share one
    :class:`~gnnpolicy.nn.ImageEncoder` (``reach_encoder(actor)``), run without gradient, and
    also write ``image_feature``. For training, give the loss :func:`without_encoder` of each
    and the env :class:`~gnnpolicy.transforms.ImageFeatures` of the encoder (as
    ``recipes/ppo_reach.py`` does): the whole actor in ``ClipPPOLoss`` would put the encoder's
    parameters in the optimiser and encode the images again in every epoch.

    Args:
        model: ``"cnn-gn"``, ``"cnn-mlp"``, ``"cnn-mlp-img"``, ``"gn"`` or ``"mlp"``.
        env: a ``gnnpolicy.make_env`` env of a reaching task (its graph and action bounds).
        input_models: the ablation without input models when ``False``.
        output: :data:`OUTPUT_MODELS` (graph models only).
        hidden: the GCN's and the MLPs' width (256).
        image_size: the images' side (default: the env's).
        image_features: the encoder's feature size m (128).
        init_log_std: the initial log of the standard deviation, relative to half the action
            range.
        end_effector_edges: the graph models' GCN has edges from the last joint to every other
            node (the paper's; ``False``: the kinematic chain only).

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/PlanarReach-v0", num_envs=2, normalize=None, pixels=False)
        >>> actor, critic = make_reach_actor_critic("gn", env)
        >>> td = critic(actor(env.reset()))
        >>> td["action"].shape, td["state_value"].shape
        (torch.Size([2, 2]), torch.Size([2, 1]))
    """
    if model not in REACH_MODELS:
        raise ValueError(f"model={model!r} is not a reaching model; allowed: {', '.join(REACH_MODELS)}")
    if output != "pooled" and model not in _GRAPH_MODELS:
        raise ValueError(f"output={output!r} is an ablation of the graph models (cnn-gn, gn), not of {model}")
    _graph_env(env, "make_reach_actor_critic")
    spec = env.observation_spec
    if model in IMAGE_MODELS and "pixels" not in spec.keys():
        raise ValueError(f"model={model!r} reads camera images, and this env has none: make it with pixels=True")
    if "state" not in spec.keys():
        raise ValueError("make_reach_actor_critic takes a reaching task's env (gnnpolicy/PlanarReach-v0 or "
                         f"gnnpolicy/ArmReach-v0, with 'state' and 'joints'); this one has {sorted(spec.keys())}")
    graph = env.graph
    joint_nodes = graph.actuator_nodes
    joint_size = spec["node_obs"].shape[-1]
    if model in IMAGE_MODELS:
        side = spec["pixels"].shape[-2] if image_size is None else image_size
        encoder = ImageEncoder(in_channels=spec["pixels"].shape[-1], image_size=side, features=image_features)
        global_size = image_features
    else:
        encoder, global_size = None, spec["state"].shape[-1]
    joints = None if model in ("cnn-mlp-img", "mlp") else joint_size
    uses_inputs = input_models and model != "mlp"  # the MLP baseline reads the raw state

    def inputs():
        return InputModels(global_size, joints, joint_nodes, enabled=uses_inputs)

    low, high = action_bounds(env.action_spec)
    body = "gcn" if model in _GRAPH_MODELS else "mlp"
    adjacency = joint_adjacency(graph, end_effector_edges=end_effector_edges) if body == "gcn" else None
    policy = ReachPolicyNet(body, inputs(), adjacency, low, high, hidden=hidden, output=output,
                            init_log_std=init_log_std)
    value = ReachValueNet(inputs(), len(joint_nodes), hidden=hidden)
    keys = _in_keys(model)
    net = TensorDictModule(policy, in_keys=keys, out_keys=["loc", "scale"])
    value_op = ValueOperator(value, in_keys=keys, out_keys=["state_value"])
    if encoder is not None:
        features = TensorDictModule(PixelFeatures(encoder), in_keys=["pixels"], out_keys=[IMAGE_FEATURE])
        actor, critic = _probabilistic(TensorDictSequential(features, net), env.action_spec), TensorDictSequential(features, value_op)
    else:
        actor, critic = _probabilistic(net, env.action_spec), value_op
    kwargs = dict(input_models=input_models, output=output, hidden=hidden, image_size=image_size,
                  image_features=image_features, init_log_std=init_log_std, end_effector_edges=end_effector_edges)
    return _record(actor, model, kwargs), _record(critic, model, kwargs)
