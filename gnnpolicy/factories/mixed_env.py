"""Robots of several sizes in one batch: ``make_mixed_env`` pads their graphs to the largest.

One GGNN policy trained on several Centipedes at once (SMP, AMORPHEUS: training on many bodies
makes a policy generalise) needs batches that hold graphs of different sizes. Each robot keeps
its own :func:`gnnpolicy.make_env` env; :class:`MixedBodyEnv` steps them as one batch and pads
what they return to the largest robot, with the per-sample graph beside the features, so that
the update stays one batched pass (:mod:`gnnpolicy.modules.mixed_ggnn`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, RewardSum, TransformedEnv

from gnnpolicy.graph import ObservationMap, RobotGraph
from gnnpolicy.graph.robot_graph import EDGE_TYPES
from gnnpolicy.factories.graph_env import GraphEnv, make_env
from gnnpolicy.transforms import GraphObservationNorm

__all__ = ["MixedBodyEnv", "MixedGraphEnv", "SharedNormalizer", "make_mixed_env", "mixed_name", "MIXED_GRAPH_KEYS", "MIXED_NORM_MODES"]

#: What a mixed batch carries for the networks: features, then the graph of each sample.
MIXED_GRAPH_KEYS = ("node_obs", "node_type", "adjacency", "node_mask", "actuator_nodes", "action_mask")
#: Per-element statistics belong to one robot's nodes; per node type they are shared by all robots.
MIXED_NORM_MODES = ("node_type",)


def mixed_name(names: Sequence[str]) -> str:
    """One name for several robots: ``["Centipede-4", "CpCentipede-8"]`` -> ``Centipede-4+Cp8``
    (the part of the first name up to its last ``-`` said once), else the names joined by ``+``."""
    prefix = names[0].rsplit("-", 1)[0] + "-" if "-" in names[0] else ""
    stem = prefix.rstrip("-")
    if not prefix or not all(stem in name for name in names):
        return "+".join(names)
    return prefix + "+".join(name.replace(prefix, "") for name in names)


class SharedNormalizer:
    """The robots' :class:`GraphObservationNorm` s of a mixed env as one: they read and update one
    set of per-type statistics, and freezing, unfreezing and loading statistics reach every
    robot's (each keeps its own cache of the normalisation). Everything else (``mode``,
    ``state_dict``, ``transfer_to``, ...) is the first robot's."""

    def __init__(self, normalizers: Sequence[GraphObservationNorm]):
        self.normalizers = list(normalizers)

    def __getattr__(self, name):
        normalizers = self.__dict__.get("normalizers")
        if not normalizers:
            raise AttributeError(name)
        return getattr(normalizers[0], name)

    def freeze(self) -> SharedNormalizer:
        for normalizer in self.normalizers:
            normalizer.freeze()
        return self

    def unfreeze(self) -> SharedNormalizer:
        for normalizer in self.normalizers:
            normalizer.unfreeze()
        return self

    def load_state_dict(self, state_dict, strict: bool = True):
        for normalizer in self.normalizers:  # into the one set, in place; each clears its cache
            result = normalizer.load_state_dict(state_dict, strict=strict)
        return result

    def use_statistics(self, statistics: dict, lock=None) -> SharedNormalizer:
        for normalizer in self.normalizers:
            normalizer.use_statistics(statistics, lock)
        return self

    def share_statistics(self, directory) -> dict:
        shared = self.normalizers[0].share_statistics(directory)
        for normalizer in self.normalizers[1:]:
            normalizer.use_statistics(shared)
        return shared

    def __repr__(self) -> str:
        return f"SharedNormalizer({self.normalizers[0]!r}, robots={len(self.normalizers)})"


class MixedBodyEnv(EnvBase):
    """Several :func:`gnnpolicy.make_env` envs, one per robot, stepped as one batch ``[B]``.

    The batch is the robots' envs one after the other (``env.rows[j]`` are robot ``j``'s). A step
    gives each env its rows of the action (the first ``nu_j`` entries: its own motors) and pads
    what comes back to the largest robot's ``N`` nodes and ``A`` motors:

    - ``node_obs`` ``[B, N, F]`` (zero on padding nodes), ``node_type`` ``[B, N]``,
      ``node_actuated`` ``[B, N]``, ``node_mask`` ``[B, N]`` (True on the robot's own nodes);
    - ``adjacency`` ``[B, K, N, N]``: each robot's :meth:`RobotGraph.message_adjacency` of the
      ``K`` edge types any robot has (``edge_types``), no edges at padding nodes;
    - ``actuator_nodes`` ``[B, A]`` (the node of each action) and ``action_mask`` ``[B, A]``
      (False past a robot's own motors: those action entries are ignored);
    - ``body`` ``[B, 1]``: the robot's index; ``reward``, ``done``, ``terminated``, ``truncated``.

    Every robot must have the same node feature width and type vocabulary, and the bounds of its
    motors must be the first ``nu_j`` of the largest robot's (true of all Centipedes).

    Args:
        envs: the robots' envs (made by :func:`gnnpolicy.make_env`).
        names: a name per robot (default: each graph's name).
    """

    def __init__(self, envs: Sequence[GraphEnv], names: Sequence[str] | None = None):
        envs = list(envs)
        if len(envs) < 1:
            raise ValueError("MixedBodyEnv needs at least one env")
        graphs = [env.graph for env in envs]
        widths = {env.obs_map.num_features for env in envs}
        vocabularies = {tuple(g.type_vocabulary) for g in graphs}
        if len(widths) > 1 or len(vocabularies) > 1:
            raise ValueError(
                "the robots of one batch need the same node feature width and node types; got widths "
                f"{sorted(widths)} and type vocabularies {[list(v) for v in vocabularies]} "
                f"({', '.join(g.describe() for g in graphs)})"
            )
        devices = {str(env.device) for env in envs}
        if len(devices) > 1:
            raise ValueError(f"the robots' envs are on different devices: {sorted(devices)}")
        sizes = [int(env.batch_size[0]) for env in envs]
        super().__init__(device=envs[0].device, batch_size=torch.Size([sum(sizes)]))
        self.envs, self.graphs = envs, graphs
        self.names = list(names) if names is not None else [g.name or f"robot {j}" for j, g in enumerate(graphs)]
        if len(self.names) != len(envs):
            raise ValueError(f"{len(self.names)} names for {len(envs)} envs")
        starts = torch.tensor([0, *sizes]).cumsum(0).tolist()
        self.rows = [slice(a, b) for a, b in zip(starts[:-1], starts[1:])]
        self.num_nodes = max(g.num_nodes for g in graphs)
        self.num_actions = max(g.num_actions for g in graphs)
        self.num_features = widths.pop()
        self.widest = max(range(len(envs)), key=lambda j: (graphs[j].num_actions, graphs[j].num_nodes))
        adjacencies = [g.message_adjacency() for g in graphs]
        self.edge_types = tuple(t for t in range(len(EDGE_TYPES)) if any(bool(a[t].any()) for a in adjacencies))
        self._graph_rows = TensorDict(
            {key: torch.stack(values) for key, values in
             zip(("node_type", "node_actuated", "node_mask", "adjacency", "actuator_nodes", "action_mask", "body"),
                 zip(*(self._padded_graph(j, a) for j, a in enumerate(adjacencies))))},
            batch_size=[len(envs)],
        ).to(self.device)
        self._graph_batches = [self._graph_rows[j].expand(size) for j, size in enumerate(sizes)]
        self._set_specs()
        self._raw: list[TensorDictBase | None] = [None] * len(envs)  # each robot's last outputs, unpadded

    def _padded_graph(self, j: int, adjacency: torch.Tensor):
        graph, n, a = self.graphs[j], self.num_nodes, self.num_actions
        nodes, motors = graph.num_nodes, graph.num_actions
        node_type = torch.zeros(n, dtype=torch.int64)
        node_type[:nodes] = graph.node_type
        actuated = torch.zeros(n, dtype=torch.bool)
        actuated[:nodes] = graph.actuated_mask
        mask = torch.arange(n) < nodes
        padded = torch.zeros(len(self.edge_types), n, n)
        padded[:, :nodes, :nodes] = adjacency[list(self.edge_types)]
        actuator_nodes = torch.zeros(a, dtype=torch.int64)
        actuator_nodes[:motors] = graph.actuator_nodes
        return node_type, actuated, mask, padded, actuator_nodes, torch.arange(a) < motors, torch.tensor([j])

    def _set_specs(self) -> None:
        b, n, a, f = self.batch_size[0], self.num_nodes, self.num_actions, self.num_features
        widest = self.envs[self.widest].action_spec
        low, high = widest.space.low[0], widest.space.high[0]
        for j, env in enumerate(self.envs):
            nu = self.graphs[j].num_actions
            own = env.action_spec.space
            if not (torch.equal(own.low[0], low[:nu]) and torch.equal(own.high[0], high[:nu])):
                raise ValueError(
                    f"{self.names[j]}'s motor bounds are not the first {nu} of {self.names[self.widest]}'s: one "
                    "action vector cannot drive both"
                )
        vocabulary = len(self.graphs[0].type_vocabulary)
        flag = lambda *shape: Categorical(2, shape=(b, *shape), dtype=torch.bool, device=self.device)  # noqa: E731
        self.action_spec = Bounded(low=low.expand(b, a), high=high.expand(b, a), shape=(b, a), dtype=torch.float32,
                                   device=self.device)
        self.observation_spec = Composite(
            node_obs=Unbounded(shape=(b, n, f), dtype=torch.float32, device=self.device),
            node_type=Categorical(vocabulary, shape=(b, n), dtype=torch.int64, device=self.device),
            node_actuated=flag(n), node_mask=flag(n),
            adjacency=Unbounded(shape=(b, len(self.edge_types), n, n), dtype=torch.float32, device=self.device),
            actuator_nodes=Categorical(n, shape=(b, a), dtype=torch.int64, device=self.device),
            action_mask=flag(a),
            body=Categorical(len(self.envs), shape=(b, 1), dtype=torch.int64, device=self.device),
            shape=(b,),
        )
        self.reward_spec = Unbounded(shape=(b, 1), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(done=flag(1), terminated=flag(1), truncated=flag(1), shape=(b,))

    # ---------------------------------------------------------------- stepping
    def _padded(self, j: int, td: TensorDictBase, reward: bool = False) -> TensorDictBase:
        """Robot ``j``'s outputs padded to the largest robot, with its graph."""
        node_obs = td.get("node_obs")
        pad = self.num_nodes - node_obs.shape[-2]
        out = self._graph_batches[j].clone(False)
        out.set("node_obs", torch.nn.functional.pad(node_obs, (0, 0, 0, pad)) if pad else node_obs)
        for key in ("done", "terminated", "truncated", *(("reward",) if reward else ())):
            out.set(key, td.get(key))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        parts = []
        for j, env in enumerate(self.envs):
            # what a collector would give robot j's env: its last outputs and its own motors' actions
            sub = self._raw[j].clone(False).set("action", action[self.rows[j], : self.graphs[j].num_actions])
            out = env.step(sub).get("next")
            self._raw[j] = out.exclude("reward")
            parts.append(self._padded(j, out, reward=True))
        return torch.cat(parts)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        for j, env in enumerate(self.envs):
            if mask is None or self._raw[j] is None:
                self._raw[j] = env.reset()
                continue
            own = mask.reshape(-1)[self.rows[j]]
            if own.any():
                self._raw[j] = env.reset(self._raw[j].clone(False).set("_reset", own.reshape(-1, 1)))
        return torch.cat([self._padded(j, raw) for j, raw in enumerate(self._raw)])

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        for j, env in enumerate(self.envs):  # robot j's copies: seed + row, as one env of B copies
            env.set_seed(seed + self.rows[j].start)

    # ---------------------------------------------------------- training state
    def get_sim_state(self) -> dict:
        """Every robot's env state (physics, clocks, generators, transforms) and last outputs, for
        checkpoints; :meth:`set_sim_state` restores it."""
        return {"robots": [{"sim": env.base_env.get_sim_state(),
                            "transforms": {k: v.clone() for k, v in env.transform.state_dict().items()},
                            "last": None if raw is None else raw.clone().to_dict()}
                           for env, raw in zip(self.envs, self._raw)]}

    def set_sim_state(self, state: dict) -> None:
        robots = state["robots"]
        if len(robots) != len(self.envs):
            raise ValueError(f"the saved state is of {len(robots)} robots; this env has {len(self.envs)}")
        for j, (env, saved) in enumerate(zip(self.envs, robots)):
            env.base_env.set_sim_state(saved["sim"])
            env.transform.load_state_dict(saved["transforms"])
            last = saved["last"]
            self._raw[j] = None if last is None else TensorDict(last, batch_size=env.batch_size, device=env.device)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self.envs:
            if not env.is_closed:
                env.close()
        super().close(raise_if_closed=raise_if_closed)


class MixedGraphEnv(TransformedEnv):
    """The env :func:`make_mixed_env` returns: a :class:`MixedBodyEnv` with ``episode_reward``.

    Like :class:`~gnnpolicy.factories.graph_env.GraphEnv` it names its robot's parts, here those of the largest
    robot (``graph``, ``obs_map``, ``env_id``, ``env_kwargs``: what a policy trained on the mix
    moves to another robot from), and ``normalizer`` is the robots' one shared set of per-type
    statistics (:class:`SharedNormalizer`). ``bodies`` are the robots' ``env_kwargs``, ``robots``
    their envs.
    """

    @property
    def robots(self) -> list[GraphEnv]:
        return self.base_env.envs

    @property
    def _widest(self) -> GraphEnv:
        return self.base_env.envs[self.base_env.widest]

    @property
    def graph(self) -> RobotGraph:
        return self._widest.graph

    @property
    def obs_map(self) -> ObservationMap:
        return self._widest.obs_map

    @property
    def env_id(self) -> str:
        return self._widest.env_id

    @property
    def env_kwargs(self) -> dict:
        return self._widest.env_kwargs

    @property
    def robot_name(self) -> str:
        """The robots' names joined: ``Centipede-4+6+8``, ``Centipede-6+Cp8``."""
        return mixed_name(self.base_env.names)

    @property
    def bodies(self) -> list[dict]:
        return [env.env_kwargs for env in self.robots]

    @property
    def make_args(self) -> dict:
        return self._widest.make_args

    @property
    def normalizer(self) -> SharedNormalizer | None:
        if self.robots[0].normalizer is None:
            return None
        return SharedNormalizer([robot.normalizer for robot in self.robots])

    @property
    def edge_types(self) -> tuple[int, ...]:
        return self.base_env.edge_types


def make_mixed_env(
    env_id: str,
    bodies: Sequence[Mapping],
    num_envs: int,
    *,
    normalize: str | None = "node_type",
    seed: int | None = None,
    device: torch.device | str | None = None,
    num_threads: int | None = None,
    **make_kwargs,
) -> MixedGraphEnv:
    """Robots of several sizes in one TorchRL env of batch ``[num_envs]``, split evenly.

    ``bodies`` are each robot's keyword arguments of :func:`gnnpolicy.make_env` (e.g.
    ``[{"num_legs": 4}, {"num_legs": 6}, {"num_legs": 8}]`` for ``gnnpolicy/Centipede-v0``); the
    ``num_envs`` copies are split as evenly as they go (the first robots take one more). With ``normalize="node_type"`` all robots
    read and update one set of per-type statistics, which moves to any robot of the same node
    types as it is; per-element statistics belong to one robot and are refused. See
    :class:`MixedBodyEnv` for the keys.

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", [{"num_legs": 4}, {"num_legs": 6}], 4)
        >>> td = env.reset()
        >>> td["node_obs"].shape, td["node_mask"].sum(-1).tolist(), env.action_spec.shape
        (torch.Size([4, 17, 17]), [11, 11, 17, 17], torch.Size([4, 16]))
    """
    bodies = [dict(body) for body in bodies]
    if not bodies:
        raise ValueError("bodies is empty: give each robot's keyword arguments, e.g. [{'num_legs': 4}, ...]")
    if normalize not in (*MIXED_NORM_MODES, None):
        raise ValueError(
            f"normalize={normalize!r} for robots of several sizes; allowed: {', '.join(MIXED_NORM_MODES)} or None "
            "(per-element statistics belong to one robot's nodes; per node type they are shared by all)"
        )
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < len(bodies):
        raise ValueError(f"num_envs={num_envs!r}: at least one copy of each of the {len(bodies)} robots is needed")
    each, extra = divmod(num_envs, len(bodies))
    envs = [make_env(env_id, each + (j < extra), normalize=normalize, device=device, num_threads=num_threads,
                     **make_kwargs, **body) for j, body in enumerate(bodies)]
    env = MixedGraphEnv(MixedBodyEnv(envs), RewardSum())
    if normalize is not None:
        env.normalizer.use_statistics(envs[0].normalizer.statistics())
    if seed is not None:
        env.set_seed(seed)
    return env
