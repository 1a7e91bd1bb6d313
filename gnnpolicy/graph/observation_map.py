"""Which entries of a flat observation belong to which graph node."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import torch

from gnnpolicy.graph.robot_graph import RobotGraph

__all__ = [
    "Segment",
    "ObservationMap",
    "observation_layout",
    "CENTIPEDE_LAYOUT",
    "GYMNASIUM_LAYOUTS",
]

#: Per-body quantities of ``mjData`` and their number of values per body.
_BODY_FIELDS = {"cfrc_ext": 6, "cinert": 10, "cvel": 6}
#: Per-dof quantities.
_DOF_FIELDS = {"qvel", "qfrc_actuator", "qfrc_constraint"}
#: Per-qpos-entry quantities (sin/cos of a joint angle are one value per qpos entry).
_QPOS_FIELDS = {"qpos", "sin_qpos", "cos_qpos"}


@dataclass(frozen=True)
class Segment:
    """A contiguous run of the observation taken from one ``mjData`` field.

    ``field`` is a per-qpos field (``qpos``, ``sin_qpos``, ``cos_qpos``), a per-dof field
    (``qvel``, ``qfrc_actuator``, ``qfrc_constraint``), a per-body field (``cfrc_ext``,
    ``cinert``, ``cvel``; ``start``/``stop`` count bodies) or ``global``: ``size`` values that
    belong to no joint (a target position, say), given to the root node.
    """

    field: str
    start: int = 0
    stop: int | None = None
    size: int = 0


#: gnnpolicy's Centipede: qpos[2:], qvel, cfrc_ext of every body (the world included).
CENTIPEDE_LAYOUT = (Segment("qpos", 2), Segment("qvel"), Segment("cfrc_ext"))

#: The documented observation layouts of the MuJoCo robots that ship with Gymnasium (v5,
#: default keyword arguments).
GYMNASIUM_LAYOUTS: dict[str, tuple[Segment, ...]] = {
    "Ant": (Segment("qpos", 2), Segment("qvel"), Segment("cfrc_ext", 1)),
    "HalfCheetah": (Segment("qpos", 1), Segment("qvel")),
    "Hopper": (Segment("qpos", 1), Segment("qvel")),
    "Walker2d": (Segment("qpos", 1), Segment("qvel")),
    "Swimmer": (Segment("qpos", 2), Segment("qvel")),
    "Humanoid": (
        Segment("qpos", 2), Segment("qvel"), Segment("cinert", 1), Segment("cvel", 1),
        Segment("qfrc_actuator", 6), Segment("cfrc_ext", 1),
    ),
    "HumanoidStandup": (
        Segment("qpos", 2), Segment("qvel"), Segment("cinert", 1), Segment("cvel", 1),
        Segment("qfrc_actuator", 6), Segment("cfrc_ext", 1),
    ),
    "InvertedPendulum": (Segment("qpos"), Segment("qvel")),
    "InvertedDoublePendulum": (
        Segment("qpos", 0, 1), Segment("sin_qpos", 1), Segment("cos_qpos", 1), Segment("qvel"),
        Segment("qfrc_constraint", 0, 1),
    ),
    "Reacher": (
        Segment("cos_qpos", 0, 2), Segment("sin_qpos", 0, 2), Segment("qpos", 2),
        Segment("qvel", 0, 2), Segment("global", size=2),
    ),
    "Pusher": (Segment("qpos", 0, 7), Segment("qvel", 0, 7), Segment("global", size=9)),
}


def observation_layout(env_id: str) -> tuple[Segment, ...]:
    """The observation layout of a gnnpolicy or Gymnasium v5 MuJoCo env id."""
    name = env_id.split("/")[-1]
    if name.startswith(("Centipede", "CpCentipede")):
        return CENTIPEDE_LAYOUT
    base, _, version = name.rpartition("-v")
    if base in GYMNASIUM_LAYOUTS and version == "5":
        return GYMNASIUM_LAYOUTS[base]
    known = ", ".join(f"{k}-v5" for k in GYMNASIUM_LAYOUTS)
    raise ValueError(
        f"no observation layout is known for {env_id!r}: pass `layout=` (a sequence of Segment) "
        f"or use one of gnnpolicy/[Cp]Centipede-N-v0, {known}"
    )


@dataclass(frozen=True, eq=False)
class ObservationMap:
    """The map from a flat observation to per-node feature rows.

    Attributes:
        obs_size: length of the flat observation.
        index: ``[N, F]`` int64 observation index of each node feature; padding points at
            ``obs_size`` (a zero appended to the observation).
        mask: ``[N, F]`` bool, True where ``index`` is a real entry.
        graph: the graph whose nodes the rows belong to.

    Example:
        >>> import mujoco
        >>> from gnnpolicy.envs import centipede_xml
        >>> model = mujoco.MjModel.from_xml_string(centipede_xml(6))
        >>> graph = RobotGraph.from_mujoco(model)
        >>> obs_map = ObservationMap.from_layout(model, graph, CENTIPEDE_LAYOUT)
        >>> obs_map.obs_size, tuple(obs_map.index.shape), obs_map.mask.sum(1)[:2].tolist()
        (139, (17, 17), [17, 8])
    """

    obs_size: int
    index: torch.Tensor
    mask: torch.Tensor
    graph: RobotGraph

    @classmethod
    def from_layout(
        cls, model: mujoco.MjModel, graph: RobotGraph, layout: Sequence[Segment]
    ) -> ObservationMap:
        """Assign every entry of an observation laid out as ``layout`` to its nodes.

        Joint quantities go to the joint's node; body quantities to the nodes of the body's
        joints (:attr:`RobotGraph.body_nodes`); ``global`` entries to the root. Entries of the
        world body go nowhere (they are constant).
        """
        node_of_joint = {j: n for n, joints in enumerate(graph.node_joints) for j in joints}
        features: list[list[int]] = [[] for _ in range(graph.num_nodes)]
        offset = 0
        for seg in layout:
            if seg.field in _QPOS_FIELDS or seg.field in _DOF_FIELDS:
                per_qpos = seg.field in _QPOS_FIELDS
                total = model.nq if per_qpos else model.nv
                owner = _qpos_joint(model) if per_qpos else model.dof_jntid
                for i in range(seg.start, total if seg.stop is None else seg.stop):
                    features[node_of_joint[int(owner[i])]].append(offset)
                    offset += 1
            elif seg.field in _BODY_FIELDS:
                width = _BODY_FIELDS[seg.field]
                for body in range(seg.start, model.nbody if seg.stop is None else seg.stop):
                    for node in graph.body_nodes[body]:
                        features[node].extend(range(offset, offset + width))
                    offset += width
            elif seg.field == "global":
                features[0].extend(range(offset, offset + seg.size))
                offset += seg.size
            else:
                allowed = sorted(_QPOS_FIELDS | _DOF_FIELDS | set(_BODY_FIELDS) | {"global"})
                raise ValueError(f"unknown segment field {seg.field!r}; allowed: {allowed}")
        width = max(len(f) for f in features)
        index = torch.full((graph.num_nodes, width), offset, dtype=torch.long)
        for node, feats in enumerate(features):
            index[node, : len(feats)] = torch.tensor(feats, dtype=torch.long)
        return cls(obs_size=offset, index=index, mask=index < offset, graph=graph)

    @property
    def num_features(self) -> int:
        return self.index.shape[1]

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """``[*batch, obs_size]`` -> ``[*batch, N, F]`` node features (padding is zero)."""
        if observation.shape[-1] != self.obs_size:
            raise ValueError(
                f"observation has {observation.shape[-1]} values but the graph's map expects "
                f"{self.obs_size}; was the env built with other keyword arguments than the layout?"
            )
        padded = torch.nn.functional.pad(observation, (0, 1))
        flat = padded.index_select(-1, self.index.view(-1).to(observation.device))
        return flat.view(*observation.shape[:-1], *self.index.shape)


def _qpos_joint(model: mujoco.MjModel) -> list[int]:
    """The joint that owns each qpos entry."""
    sizes = {
        int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4,
        int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1,
    }
    owner = [0] * model.nq
    for j in range(model.njnt):
        adr = int(model.jnt_qposadr[j])
        for i in range(adr, adr + sizes[int(model.jnt_type[j])]):
            owner[i] = j
    return owner
