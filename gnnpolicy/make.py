"""``make_env``: a batched TorchRL env of any gnnpolicy or Gymnasium MuJoCo robot, with its graph."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gymnasium as gym
import torch
from torchrl.envs import Compose, RewardSum, TransformedEnv

from gnnpolicy.envs import register_envs
from gnnpolicy.envs.batched import BatchedMujocoEnv
from gnnpolicy.graph import ObservationMap, RobotGraph, Segment, observation_layout
from gnnpolicy.transforms import GraphObservation, GraphObservationNorm

__all__ = ["make_env", "make_graph", "CENTIPEDE_NODE_TYPES"]

#: Node types shared by every Centipede-N, so that one policy's ids hold for all of them.
CENTIPEDE_NODE_TYPES = ("root", "lefthip", "ankle", "righthip", "body", "bodyupdown")


def _gym_spec(env_id: str):
    register_envs()
    try:
        return gym.spec(env_id)
    except gym.error.Error as err:
        gnn_ids = sorted(k for k in gym.registry if k.startswith("gnnpolicy/"))
        raise ValueError(
            f"unknown env id {env_id!r} ({err}). gnnpolicy's ids: {', '.join(gnn_ids)}; "
            "Gymnasium's MuJoCo ids such as 'Ant-v5' work too"
        ) from None


def make_graph(env_id: str, model=None, **graph_kwargs) -> RobotGraph:
    """The :class:`RobotGraph` of an env id (Centipedes share :data:`CENTIPEDE_NODE_TYPES`)."""
    if model is None:
        model = gym.make(env_id).unwrapped.model
    if env_id.startswith("gnnpolicy/") and "Centipede" in env_id:
        graph_kwargs.setdefault("type_vocabulary", CENTIPEDE_NODE_TYPES)
    return RobotGraph.from_mujoco(model, **graph_kwargs)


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
) -> TransformedEnv:
    """A batched TorchRL env of a MuJoCo robot that carries its graph observation.

    The env steps ``num_envs`` copies on worker threads (:class:`BatchedMujocoEnv`) and adds,
    through its transforms, ``node_obs`` ``[num_envs, N, F]``, ``node_type`` and
    ``node_actuated`` (:class:`GraphObservation`), optionally normalised
    (:class:`GraphObservationNorm`), and ``episode_reward`` (TorchRL's ``RewardSum``).
    ``env.graph`` and ``env.obs_map`` give the robot's graph and observation map.

    Args:
        env_id: ``gnnpolicy/Centipede-N-v0``, ``gnnpolicy/CpCentipede-N-v0``,
            ``gnnpolicy/Centipede-v0`` (with ``num_legs=``), or a Gymnasium MuJoCo id (v5).
        num_envs: number of robots stepped together; the batch size is ``[num_envs]``.
        normalize: ``"element"``, ``"node_type"`` or ``None``.
        graph_kwargs: keyword arguments of :meth:`RobotGraph.from_mujoco`.
        layout: the observation layout; default: the env's documented one.
        max_episode_steps: the time limit (a truncation); default: the registered one.
        num_threads: worker threads; default: one per core, at most ``num_envs``.
        device: device of the env's outputs.
        seed: seeds the copies with ``seed, seed + 1, ...``.
        **env_kwargs: passed to ``gymnasium.make`` (``num_legs``, ``disabled_legs``, ...).

    Example:
        >>> import gnnpolicy
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=8, seed=0)
        >>> from torchrl.envs.utils import check_env_specs
        >>> check_env_specs(env)
        >>> env.graph.num_nodes, env.rollout(10)["next", "node_obs"].shape
        (17, torch.Size([8, 10, 17, 17]))
    """
    spec = _gym_spec(env_id)
    if max_episode_steps is None:
        max_episode_steps = spec.max_episode_steps
    base = BatchedMujocoEnv(
        lambda: gym.make(env_id, **env_kwargs).unwrapped,
        num_envs,
        max_episode_steps=max_episode_steps,
        num_threads=num_threads,
        device=device,
    )
    graph = make_graph(env_id, base.model, **dict(graph_kwargs or {}))
    obs_map = ObservationMap.from_layout(
        base.model, graph, observation_layout(env_id) if layout is None else layout
    )
    obs_size = base.observation_spec["observation"].shape[-1]
    if obs_map.obs_size != obs_size:
        raise ValueError(
            f"{env_id} observations have {obs_size} values but the layout describes "
            f"{obs_map.obs_size}; pass the layout that matches the env's keyword arguments"
        )
    transforms = [GraphObservation(obs_map)]
    if normalize is not None:
        transforms.append(GraphObservationNorm(obs_map, normalize))
    transforms.append(RewardSum())
    base.graph, base.obs_map, base.env_id = graph, obs_map, env_id
    env = TransformedEnv(base, Compose(*transforms))
    if seed is not None:
        env.set_seed(seed)
    return env
