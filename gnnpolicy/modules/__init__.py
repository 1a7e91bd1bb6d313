"""Actor and critic builders for TorchRL's losses."""

from gnnpolicy.modules.actor_critic import (
    MODELS,
    FlatNodeFeatures,
    GGNNPolicyNet,
    MLPPolicyNet,
    make_actor_critic,
    make_ggnn_actor,
    make_ggnn_critic,
    make_mlp_actor,
    make_mlp_critic,
)

__all__ = [
    "MODELS",
    "FlatNodeFeatures",
    "GGNNPolicyNet",
    "MLPPolicyNet",
    "make_actor_critic",
    "make_ggnn_actor",
    "make_ggnn_critic",
    "make_mlp_actor",
    "make_mlp_critic",
]
