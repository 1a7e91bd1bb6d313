"""Actor and critic builders for TorchRL's losses."""

from gnnpolicy.modules.actor_critic import (
    ACTION_DISTRIBUTIONS,
    GRAPH_KEYS,
    MODELS,
    ActionHead,
    FlatNodeFeatures,
    GGNNPolicyNet,
    GGNNValueNet,
    GraphInputCheck,
    MLPPolicyNet,
    MLPValueNet,
    action_bounds,
    make_actor_critic,
    make_ggnn_actor,
    make_ggnn_critic,
    make_mlp_actor,
    make_mlp_critic,
)

__all__ = [
    "ACTION_DISTRIBUTIONS",
    "GRAPH_KEYS",
    "MODELS",
    "ActionHead",
    "FlatNodeFeatures",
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
]
