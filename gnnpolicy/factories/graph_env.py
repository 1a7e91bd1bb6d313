"""``make_env``: a batched TorchRL env of any gnnpolicy or Gymnasium MuJoCo robot, with its graph."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gymnasium as gym
import torch
from gymnasium.envs.registration import load_env_creator
from torchrl.envs import Compose, RewardSum, TransformedEnv

from gnnpolicy.envs import register_envs
from gnnpolicy.envs.batched import BatchedMujocoEnv
from gnnpolicy.robots.facts import Segment, robot_facts, robot_name
from gnnpolicy.graph import ObservationMap, RobotGraph
from gnnpolicy.transforms import NORM_MODES, GraphObservation, GraphObservationNorm

__all__ = ["GraphEnv", "make_env", "make_graph"]


def _gym_spec(env_id: str):
    register_envs()
    if not isinstance(env_id, str):
        raise TypeError(f"env_id is a Gymnasium id such as 'gnnpolicy/Centipede-6-v0', got {env_id!r}")
    try:
        return gym.spec(env_id)
    except gym.error.Error as err:
        raise ValueError(
            f"unknown env id {env_id!r} ({err}). gnnpolicy's ids: gnnpolicy/Centipede-N-v0 and "
            "gnnpolicy/CpCentipede-N-v0 for N in 4..40, gnnpolicy/Centipede-v0 with num_legs=N for "
            "any N >= 4, gnnpolicy/PlanarReach-v0 and gnnpolicy/ArmReach-v0 (reaching with camera images); "
            "Gymnasium's MuJoCo ids such as 'Ant-v5' work too"
        ) from None


def _env_class(spec):
    entry = spec.entry_point
    return load_env_creator(entry) if isinstance(entry, str) else entry


def make_graph(env_id: str, model=None, **graph_kwargs) -> RobotGraph:
    """The :class:`RobotGraph` of an env id, with the robot's node types (gnnpolicy's robots
    declare their type vocabulary; Gymnasium's documented robots get types by function, see
    :data:`gnnpolicy.graph.GYMNASIUM_NODE_TYPES`). ``graph_kwargs`` override them.

    Example:
        >>> make_graph("Walker2d-v5").node_type_names
        ('root', 'thigh', 'leg', 'foot', 'thigh', 'leg', 'foot')
    """
    spec = _gym_spec(env_id)
    if model is None:
        model = gym.make(env_id).unwrapped.model
    facts = robot_facts(env_id, _env_class(spec))
    if facts.node_types is not None:
        graph_kwargs.setdefault("node_types", facts.node_types)
    if facts.type_vocabulary is not None:
        graph_kwargs.setdefault("type_vocabulary", facts.type_vocabulary)
    graph_kwargs.setdefault("name", robot_name(env_id))
    return RobotGraph.from_mujoco(model, **graph_kwargs)


class GraphEnv(TransformedEnv):
    """The env :func:`make_env` returns: TorchRL's ``TransformedEnv`` over a
    :class:`~gnnpolicy.envs.BatchedMujocoEnv`, with its robot's parts by name.

    Attributes:
        graph: the robot's :class:`~gnnpolicy.graph.RobotGraph`.
        obs_map: the :class:`~gnnpolicy.graph.ObservationMap` from observation to nodes.
        env_id, env_kwargs, make_args: what the env was made from.
        graph_observation: the :class:`~gnnpolicy.transforms.GraphObservation` transform.
        normalizer: the :class:`~gnnpolicy.transforms.GraphObservationNorm`, or ``None``.
    """

    @property
    def graph(self) -> RobotGraph:
        return self.base_env.graph

    @property
    def obs_map(self) -> ObservationMap:
        return self.base_env.obs_map

    @property
    def robot_name(self) -> str:
        """The robot's name (``Centipede-6``, ``CpCentipede-8``, ...)."""
        return self.graph.name

    @property
    def env_id(self) -> str:
        return self.base_env.env_id

    @property
    def env_kwargs(self) -> dict:
        return dict(self.base_env.env_kwargs)

    @property
    def make_args(self) -> dict:
        """The ``graph_kwargs``, ``layout`` and ``max_episode_steps`` it was made with."""
        return dict(self.base_env.make_args)

    @property
    def graph_observation(self) -> GraphObservation:
        return self._find(GraphObservation)

    @property
    def normalizer(self) -> GraphObservationNorm | None:
        return self._find(GraphObservationNorm)

    def _find(self, kind):
        transforms = self.transform if isinstance(self.transform, Compose) else [self.transform]
        return next((t for t in transforms if isinstance(t, kind)), None)


def _check_env_kwargs(env_id: str, spec, env_kwargs: Mapping) -> None:
    registered = spec.kwargs or {}
    def same(a, b):
        return tuple(a) == tuple(b) if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) else a == b

    clashes = {k: (registered[k], v) for k, v in env_kwargs.items() if k in registered and not same(registered[k], v)}
    if clashes:
        said = ", ".join(f"{k}={v!r} (the id has {k}={old!r})" for k, (old, v) in clashes.items())
        raise ValueError(
            f"{env_id} is registered with {dict(registered)}; the keyword arguments {said} would build "
            f"another robot under its name. Use gnnpolicy/Centipede-v0 with num_legs=... and "
            "disabled_legs=... for any Centipede"
        )


def make_env(
    env_id: str,
    num_envs: int = 1,
    *,
    normalize: str | None = "element",
    graph_kwargs: Mapping | None = None,
    layout: Sequence[Segment] | None = None,
    max_episode_steps: int | None = None,
    num_threads: int | None = None,
    device: torch.device | str | None = None,
    seed: int | None = None,
    **env_kwargs,
) -> GraphEnv:
    """A batched TorchRL env of a MuJoCo robot that carries its graph observation.

    The env steps ``num_envs`` copies on worker threads (:class:`BatchedMujocoEnv`) and adds,
    through its transforms, ``node_obs`` ``[num_envs, N, F]``, ``node_type`` and
    ``node_actuated`` (:class:`GraphObservation`; gnnpolicy's networks check the last two
    against their robot), optionally normalised (:class:`GraphObservationNorm`), and
    ``episode_reward`` (TorchRL's ``RewardSum``). ``env.graph``, ``env.obs_map`` and
    ``env.normalizer`` give the robot's graph, observation map and normaliser
    (:class:`GraphEnv`).

    Args:
        env_id: ``gnnpolicy/Centipede-N-v0``, ``gnnpolicy/CpCentipede-N-v0``,
            ``gnnpolicy/Centipede-v0`` (with ``num_legs=``), the reaching tasks
            ``gnnpolicy/PlanarReach-v0`` and ``gnnpolicy/ArmReach-v0`` (their ``pixels``,
            ``joints``, ``target`` and ``state`` stay in the tensordict; the graph reads
            ``joints``), or a Gymnasium MuJoCo id (v5).
        num_envs: number of robots stepped together; the batch size is ``[num_envs]``.
        normalize: ``"element"``, ``"node_type"`` or ``None``.
        graph_kwargs: keyword arguments of :meth:`RobotGraph.from_mujoco`.
        layout: the observation layout; default: the robot's documented one.
        max_episode_steps: the time limit (a truncation); default: the registered one.
        num_threads: worker threads; default: one per core, at most ``num_envs``.
        device: device of the env's outputs (the physics runs on the CPU).
        seed: an int; seeds the copies with ``seed, seed + 1, ...``.
        **env_kwargs: passed to ``gymnasium.make`` (``num_legs``, ``disabled_legs``, ...); they
            may not contradict the id's own (``Centipede-6`` with ``num_legs=8``).

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=8, seed=0)
        >>> from torchrl.envs.utils import check_env_specs
        >>> check_env_specs(env)
        >>> env.graph.num_nodes, env.rollout(10, break_when_any_done=False)["next", "node_obs"].shape
        (17, torch.Size([8, 10, 17, 17]))
        >>> env.normalizer
        GraphObservationNorm(mode='element', groups=17, frozen=False)
    """
    spec = _gym_spec(env_id)
    if normalize not in (*NORM_MODES, None):
        raise ValueError(f"normalize={normalize!r}; allowed: {', '.join(NORM_MODES)} or None")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise TypeError(f"seed must be an int or None, got {seed!r} ({type(seed).__name__})")
    _check_env_kwargs(env_id, spec, env_kwargs)
    if max_episode_steps is None:
        max_episode_steps = spec.max_episode_steps
    base = BatchedMujocoEnv(
        lambda: gym.make(env_id, **env_kwargs).unwrapped,
        num_envs,
        max_episode_steps=max_episode_steps,
        num_threads=num_threads,
        device=device,
    )
    facts = robot_facts(env_id, base.envs[0])
    given_graph_kwargs = dict(graph_kwargs or {})
    graph_kwargs = {"name": getattr(base.envs[0], "robot_name", robot_name(env_id)), **given_graph_kwargs}
    graph = make_graph(env_id, base.model, **graph_kwargs)
    obs_map = ObservationMap.from_layout(base.model, graph, facts.layout if layout is None else layout)
    graph_input = getattr(base.envs[0], "GRAPH_INPUT", "observation")  # the reaching tasks': "joints"
    obs_size = base.observation_spec[graph_input].shape[-1]
    if obs_map.obs_size != obs_size:
        raise ValueError(
            f"{env_id} observations have {obs_size} values but the layout describes "
            f"{obs_map.obs_size}; pass the layout that matches the env's keyword arguments"
        )
    transforms = [GraphObservation(obs_map, in_key=graph_input)]
    if normalize is not None:
        transforms.append(GraphObservationNorm(obs_map, normalize))
    transforms.append(RewardSum())
    base.graph, base.obs_map, base.env_id, base.env_kwargs = graph, obs_map, env_id, dict(env_kwargs)
    base.make_args = {"graph_kwargs": given_graph_kwargs, "layout": None if layout is None else tuple(layout),
                      "max_episode_steps": max_episode_steps}
    env = GraphEnv(base, Compose(*transforms))
    if seed is not None:
        env.set_seed(seed)
    return env
