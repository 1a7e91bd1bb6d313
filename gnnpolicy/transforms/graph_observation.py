"""TorchRL transform: flat observation -> per-node features."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import Transform

from gnnpolicy.graph.observation_map import ObservationMap

__all__ = ["GraphObservation"]


class GraphObservation(Transform):
    """Turn a flat observation into per-node features ``[*batch, nodes, features]``.

    Rows are zero-padded to a common width. Beside them it writes the node type ids and a
    mask of the actuated nodes (both constant, expanded to the batch): gnnpolicy's networks
    read them and check them against the robot they were built for.

    Args:
        obs_map: the graph's map from observation entries to nodes.
        in_key: the flat observation. Default ``"observation"``.
        node_obs_key: out key of the node features ``[*B, N, F]`` float32.
        node_type_key: out key of the node type ids ``[*B, N]`` int64.
        actuated_key: out key of the actuated-node mask ``[*B, N]`` bool.

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, normalize=None)
        >>> td = env.reset()
        >>> td["node_obs"].shape, td["node_type"].shape, td["node_actuated"].sum(-1).tolist()
        (torch.Size([2, 17, 17]), torch.Size([2, 17]), [16, 16])
    """

    def __init__(
        self,
        obs_map: ObservationMap,
        *,
        in_key: str = "observation",
        node_obs_key: str = "node_obs",
        node_type_key: str = "node_type",
        actuated_key: str = "node_actuated",
    ):
        super().__init__(in_keys=[in_key], out_keys=[node_obs_key, node_type_key, actuated_key])
        self.obs_map = obs_map
        self.register_buffer("node_type", obs_map.graph.node_type.clone(), persistent=False)
        self.register_buffer("actuated", obs_map.graph.actuated_mask, persistent=False)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = next_tensordict.get(self.in_keys[0])
        node_obs_key, node_type_key, actuated_key = self.out_keys
        batch = obs.shape[:-1]
        next_tensordict.set(node_obs_key, self.obs_map(obs))
        next_tensordict.set(node_type_key, self.node_type.expand(*batch, -1))
        next_tensordict.set(actuated_key, self.actuated.expand(*batch, -1))
        return next_tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs_spec = observation_spec[self.in_keys[0]]
        batch = obs_spec.shape[:-1]
        if obs_spec.shape[-1] != self.obs_map.obs_size:
            raise ValueError(
                f"the env's {self.in_keys[0]!r} has {obs_spec.shape[-1]} values but the graph's "
                f"map expects {self.obs_map.obs_size}"
            )
        n, f = self.obs_map.index.shape
        node_obs_key, node_type_key, actuated_key = self.out_keys
        device = obs_spec.device
        observation_spec[node_obs_key] = Unbounded(shape=(*batch, n, f), dtype=obs_spec.dtype, device=device)
        observation_spec[node_type_key] = Categorical(
            len(self.obs_map.graph.type_vocabulary), shape=(*batch, n), dtype=torch.int64, device=device
        )
        observation_spec[actuated_key] = Categorical(2, shape=(*batch, n), dtype=torch.bool, device=device)
        return observation_spec
