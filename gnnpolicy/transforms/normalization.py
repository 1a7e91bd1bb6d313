"""Running normalisation of node features: per element, or shared per node type."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from gnnpolicy.graph.observation_map import ObservationMap

__all__ = ["GraphObservationNorm", "NORM_MODES"]

NORM_MODES = ("element", "node_type")


class GraphObservationNorm(Transform):
    """Z-score node features with running statistics, then clip.

    Two modes:

    * ``"element"``: one mean and variance per (node, feature), like TorchRL's ``VecNorm`` on
      the flat observation.
    * ``"node_type"``: one mean and variance per (node type, feature), shared by all nodes of a
      type. A node that a robot never had still gets its type's statistics, so a policy moves
      to a larger robot without new statistics (the first seed's experiment 3).

    Statistics update on every observation the env emits until :meth:`freeze` is called. They
    are buffers, so they save and load with ``state_dict`` (and in gnnpolicy's checkpoints).
    Padding features stay zero.

    Args:
        obs_map: the graph's observation map (gives node types, names and the padding mask).
        mode: ``"element"`` or ``"node_type"``.
        key: the node feature key, normalised in place. Default ``"node_obs"``.
        clip: outputs are clipped to ``[-clip, clip]``. Default 5 (NerveNet).
        eps: added to the variance.

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, normalize="node_type")
        >>> _ = env.rollout(5)
        >>> norm = env.transform[1]
        >>> norm.mean.shape  # one row per node type
        torch.Size([6, 17])
    """

    def __init__(
        self,
        obs_map: ObservationMap,
        mode: str = "element",
        *,
        key: str = "node_obs",
        clip: float = 5.0,
        eps: float = 1e-8,
    ):
        if mode not in NORM_MODES:
            raise ValueError(f"unknown normalisation mode {mode!r}; allowed: {NORM_MODES}")
        super().__init__(in_keys=[key], out_keys=[key])
        graph = obs_map.graph
        self.mode = mode
        self.clip = clip
        self.eps = eps
        self.node_names = graph.node_names
        self.node_types = graph.node_types
        self.type_vocabulary = graph.type_vocabulary
        self.frozen = False
        num_groups = graph.num_nodes if mode == "element" else len(graph.type_vocabulary)
        group = torch.arange(graph.num_nodes) if mode == "element" else graph.node_type.clone()
        width = obs_map.num_features
        self.register_buffer("group", group, persistent=False)
        self.register_buffer("mask", obs_map.mask.clone(), persistent=False)
        self.register_buffer("count", torch.zeros(num_groups, 1, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(num_groups, width, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(num_groups, width, dtype=torch.float64))

    # ------------------------------------------------------------- statistics
    def freeze(self) -> GraphObservationNorm:
        """Stop updating the statistics (for evaluation envs)."""
        self.frozen = True
        return self

    def unfreeze(self) -> GraphObservationNorm:
        self.frozen = False
        return self

    @property
    def var(self) -> torch.Tensor:
        return torch.where(self.count > 1, self.m2 / self.count.clamp(min=1), torch.ones_like(self.m2))

    @torch.no_grad()
    def update(self, node_obs: torch.Tensor) -> None:
        """Merge a batch ``[*B, N, F]`` into the running statistics (Chan et al.)."""
        x = node_obs.reshape(-1, *node_obs.shape[-2:])
        if x.shape[0] == 0:
            return
        if self.mode == "element":
            batch_count = torch.full_like(self.count, float(x.shape[0]))
            batch_mean32 = x.mean(0)
            batch_m2 = ((x - batch_mean32) ** 2).sum(0).to(torch.float64)
            batch_mean = batch_mean32.to(torch.float64)
        else:
            x = x.to(torch.float64)
            group = self.group.to(x.device)
            ones = torch.full((len(group), 1), float(x.shape[0]), dtype=x.dtype, device=x.device)
            batch_count = torch.zeros_like(self.count).index_add_(0, group, ones)
            batch_mean = torch.zeros_like(self.mean).index_add_(0, group, x.sum(0))
            batch_mean /= batch_count.clamp(min=1)
            batch_m2 = torch.zeros_like(self.m2).index_add_(
                0, group, ((x - batch_mean[group]) ** 2).sum(0)
            )
        total = self.count + batch_count
        weight = batch_count / total.clamp(min=1)  # 0 for groups absent from the batch
        delta = batch_mean - self.mean
        self.mean += delta * weight
        self.m2 += batch_m2 + delta**2 * self.count * weight
        self.count.copy_(total)

    def normalize(self, node_obs: torch.Tensor) -> torch.Tensor:
        mean, std = self.mean, (self.var + self.eps).sqrt()
        if self.mode == "node_type":
            mean, std = mean[self.group], std[self.group]
        mean, std = mean.to(node_obs.dtype), std.to(node_obs.dtype)
        out = ((node_obs - mean) / std).clamp(-self.clip, self.clip)
        return out * self.mask

    # -------------------------------------------------------------- transform
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        node_obs = next_tensordict.get(key)
        if not self.frozen:
            self.update(node_obs)
        next_tensordict.set(key, self.normalize(node_obs))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Normalise without updating (use inside a deployed policy)."""
        key = self.in_keys[0]
        return tensordict.set(key, self.normalize(tensordict.get(key)))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        node_obs = tensordict_reset.get(key)
        if not self.frozen:
            # On a partial reset the other envs' observations were counted when they came.
            mask = tensordict.get("_reset", None)
            self.update(node_obs if mask is None else node_obs[mask.reshape(node_obs.shape[:-2])])
        return tensordict_reset.set(key, self.normalize(node_obs))

    # --------------------------------------------------------------- transfer
    def transfer_to(self, obs_map: ObservationMap) -> GraphObservationNorm:
        """These statistics, for another robot's graph (size or disability transfer).

        Nodes are matched by name. In ``"element"`` mode a node the source robot lacks gets
        the statistics averaged over the source's nodes of its type (NerveNet's rule); in
        ``"node_type"`` mode types are matched by name.
        """
        new = GraphObservationNorm(obs_map, self.mode, key=self.in_keys[0], clip=self.clip, eps=self.eps)
        if new.mean.shape[1] != self.mean.shape[1]:
            raise ValueError(
                f"feature widths differ ({self.mean.shape[1]} here, {new.mean.shape[1]} there): "
                "statistics transfer only between robots with the same node feature layout"
            )
        if self.mode == "element":
            source_rows = {name: i for i, name in enumerate(self.node_names)}
            rows_of_type: dict[str, list[int]] = {}
            for i, t in enumerate(self.node_types):
                rows_of_type.setdefault(t, []).append(i)
            targets = zip(obs_map.graph.node_names, obs_map.graph.node_types)
            for row, (name, node_type) in enumerate(targets):
                rows = [source_rows[name]] if name in source_rows else rows_of_type.get(node_type)
                if rows:
                    self._copy_rows(new, row, rows)
        else:
            for row, node_type in enumerate(new.type_vocabulary):
                if node_type in self.type_vocabulary:
                    self._copy_rows(new, row, [self.type_vocabulary.index(node_type)])
        new.frozen = self.frozen
        return new

    def _copy_rows(self, new: GraphObservationNorm, row: int, rows: list[int]) -> None:
        count = self.count[rows].mean(0)
        new.count[row] = count
        new.mean[row] = self.mean[rows].mean(0)
        new.m2[row] = self.var[rows].mean(0) * count

    def __repr__(self) -> str:
        return f"{type(self).__name__}(mode={self.mode!r}, groups={self.mean.shape[0]}, frozen={self.frozen})"
