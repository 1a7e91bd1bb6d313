"""Running normalisation of node features: per element, or shared per node type."""

from __future__ import annotations

import os

import numpy as np
import torch
from tensordict import MemoryMappedTensor, TensorDictBase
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
      to a larger robot without new statistics (Rusinov's experiment 3).

    Statistics update on every observation the env emits until :meth:`freeze` is called. They
    are buffers, so they save and load with ``state_dict`` (and in gnnpolicy's checkpoints).
    They stay on the CPU when the transform moves to another device (their arithmetic runs in
    numpy); the normalised features come out on the device of the observation. Padding
    features stay zero.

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
        >>> norm = env.normalizer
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
        self.node_type_names = graph.node_type_names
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
        self.register_state_dict_post_hook(_plain_statistics)
        self.register_load_state_dict_post_hook(_forget_cache)
        self._cache = None
        self._lock = None
        self._group_np = group.numpy().copy()

    # ------------------------------------------------------------- statistics
    def freeze(self) -> GraphObservationNorm:
        """Stop updating the statistics (for evaluation envs)."""
        self.frozen = True
        return self

    def unfreeze(self) -> GraphObservationNorm:
        self.frozen = False
        return self

    def share_statistics(self, directory: str | os.PathLike) -> dict[str, torch.Tensor]:
        """Move the statistics into memory-mapped files in ``directory`` and return them.

        The tensors (tensordict's ``MemoryMappedTensor``) pickle by file name, so another
        process's normaliser given them with :meth:`use_statistics` reads and updates the same
        numbers: collector workers then share one set of statistics, as TorchRL's ``VecNorm``
        with shared data does. ``state_dict`` still holds plain tensors.
        """
        shared = {}
        for name in self._STATISTICS:
            path = os.path.join(os.fspath(directory), f"{name}.memmap")
            shared[name] = MemoryMappedTensor.from_tensor(getattr(self, name), filename=path)
            setattr(self, name, shared[name])
        self._cache = None
        return shared

    def statistics(self) -> dict[str, torch.Tensor]:
        """The statistics tensors themselves (not copies): ``count``, ``mean``, ``m2``."""
        return {name: getattr(self, name) for name in self._STATISTICS}

    def use_statistics(self, statistics: dict[str, torch.Tensor], lock=None) -> GraphObservationNorm:
        """Read and update ``statistics`` (another normaliser's :meth:`statistics`, e.g. in
        shared memory) from now on, in place of this normaliser's own; ``lock`` (a
        ``multiprocessing.Lock`` shared by the processes) makes each update one step."""
        for name in self._STATISTICS:
            tensor = statistics[name]
            own = getattr(self, name)
            if tensor.shape != own.shape or tensor.dtype != own.dtype or tensor.device.type != "cpu":
                raise ValueError(
                    f"statistics {name!r} of shape {tuple(tensor.shape)} ({tensor.dtype}, {tensor.device}) do not "
                    f"fit this normaliser's {tuple(own.shape)} ({own.dtype}, cpu): use the statistics of the "
                    "same robot and mode"
                )
            setattr(self, name, tensor)
        self._lock = lock
        self._cache = None
        return self

    @property
    def var(self) -> torch.Tensor:
        return torch.from_numpy(self._np_var())

    def _np_var(self) -> np.ndarray:
        """Population variance per group; 1 where fewer than two samples came."""
        count = self._np_count
        return np.where(count > 1, self._np_m2 / np.maximum(count, 1.0), 1.0)

    def update(self, node_obs: torch.Tensor) -> None:
        """Merge a batch ``[*B, N, F]`` into the running statistics (Chan et al.).

        The arithmetic runs in numpy on views of the float64 buffers: on tensors this small
        torch's per-op dispatch would cost more than the env step's whole transform budget.
        """
        x = node_obs.detach().reshape(-1, *node_obs.shape[-2:]).cpu().numpy().astype(np.float64)
        if x.shape[0] == 0:
            return
        if self._lock is not None:
            with self._lock:
                self._merge(x)
        else:
            self._merge(x)
        self._cache = None

    def _merge(self, x: np.ndarray) -> None:
        n = float(x.shape[0])
        total_sum = x.sum(0)
        mean = total_sum / n
        m2 = np.maximum(np.einsum("bnf,bnf->nf", x, x) - total_sum * mean, 0.0)
        count = np.full((x.shape[1], 1), n)
        if self.mode == "node_type":  # pool the nodes of each type
            group = self._group_np
            node_mean, node_m2 = mean, m2
            count = np.zeros((len(self.type_vocabulary), 1))
            np.add.at(count, group, n)
            mean = np.zeros_like(self._np_mean)
            np.add.at(mean, group, node_mean * n)
            mean /= np.maximum(count, 1.0)
            m2 = np.zeros_like(mean)
            np.add.at(m2, group, node_m2 + (node_mean - mean[group]) ** 2 * n)
        old_count, old_mean, old_m2 = self._np_count, self._np_mean, self._np_m2
        total = old_count + count
        weight = count / np.maximum(total, 1.0)  # 0 for groups absent from the batch
        delta = mean - old_mean
        old_m2 += m2 + delta**2 * old_count * weight
        old_mean += delta * weight
        old_count[:] = total

    @property
    def _np_count(self) -> np.ndarray:
        return self.count.numpy()

    @property
    def _np_mean(self) -> np.ndarray:
        return self.mean.numpy()

    @property
    def _np_m2(self) -> np.ndarray:
        return self.m2.numpy()

    def _loc_scale(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-node ``(mean, mask / std)`` on ``like``'s device and dtype, cached until the
        statistics change (here; shared statistics that another process updates are read again
        at this normaliser's next update, i.e. every step unless frozen)."""
        key = (like.device, like.dtype)
        if self._cache is None:
            self._cache = {}
        if key not in self._cache:
            if self._lock is not None:  # shared statistics: read a consistent snapshot
                with self._lock:
                    mean, var = self._np_mean.copy(), self._np_var()
            else:
                mean, var = self._np_mean, self._np_var()
            inv_std = 1.0 / np.sqrt(var + self.eps)
            if self.mode == "node_type":
                mean, inv_std = mean[self._group_np], inv_std[self._group_np]
            loc = torch.from_numpy(mean.astype(np.float32))
            inv_scale = torch.from_numpy(inv_std.astype(np.float32)) * self.mask.cpu()
            self._cache[key] = (loc.to(like), inv_scale.to(like))
        return self._cache[key]

    def normalize(self, node_obs: torch.Tensor) -> torch.Tensor:
        loc, inv_scale = self._loc_scale(node_obs)
        return ((node_obs - loc) * inv_scale).clamp(-self.clip, self.clip)

    def _apply(self, fn, recurse=True):
        # nn.Module's one hook for .to()/.cuda()/.double() alike (pinned in tests/test_compat.py):
        # TorchRL moves transforms to the env's device; the statistics stay CPU float64 tensors,
        # since update() works on numpy views of them.
        stats = {name: getattr(self, name) for name in self._STATISTICS}
        out = super()._apply(fn, recurse)
        for name, tensor in stats.items():
            setattr(self, name, tensor)
        self._cache = None
        return out

    _STATISTICS = ("count", "mean", "m2")

    def mark_weight_update(self) -> None:
        """Forget the cached ``(mean, 1 / std)``: TorchRL's weight synchronisation calls this on every
        module of a collector's policy after writing new weights into it in place, so that a
        normaliser inside a remote policy (:class:`~gnnpolicy.training.collectors.NormalizedPolicy`) acts
        with the statistics that came with them."""
        self._cache = None

    def clone(self) -> GraphObservationNorm:
        """A normaliser outside any env that reads these same statistics tensors (not copies)."""
        out = super().clone()
        out._cache = None
        return out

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
            for i, t in enumerate(self.node_type_names):
                rows_of_type.setdefault(t, []).append(i)
            targets = zip(obs_map.graph.node_names, obs_map.graph.node_type_names)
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
        new._cache = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(mode={self.mode!r}, groups={self.mean.shape[0]}, frozen={self.frozen})"


def _plain_statistics(module, state_dict, prefix, local_metadata) -> None:
    """Shared (memory-mapped) statistics saved as plain tensors: checkpoints load with ``weights_only=True``."""
    for name in GraphObservationNorm._STATISTICS:
        if isinstance(state_dict.get(prefix + name), MemoryMappedTensor):
            state_dict[prefix + name] = state_dict[prefix + name].as_subclass(torch.Tensor)


def _forget_cache(module, incompatible_keys) -> None:
    module._cache = None

