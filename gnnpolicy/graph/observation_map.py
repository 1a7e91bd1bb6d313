"""Which entries of a flat observation belong to which graph node."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import torch

from gnnpolicy.robots.facts import Segment, check_layout
from gnnpolicy.graph.robot_graph import RobotGraph

__all__ = ["ObservationMap", "Segment"]

#: Per-body quantities of ``mjData`` and their number of values per body.
_BODY_FIELDS = {"cfrc_ext": 6, "cinert": 10, "cvel": 6}
#: Per-dof quantities.
_DOF_FIELDS = {"qvel", "qfrc_actuator", "qfrc_constraint"}
#: Per-qpos-entry quantities (sin/cos of a joint angle are one value per qpos entry).
_QPOS_FIELDS = {"qpos", "sin_qpos", "cos_qpos"}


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
        >>> from gnnpolicy.envs import CentipedeEnv
        >>> from gnnpolicy.robots import centipede_xml
        >>> model = mujoco.MjModel.from_xml_string(centipede_xml(6))
        >>> graph = RobotGraph.from_mujoco(model)
        >>> obs_map = ObservationMap.from_layout(model, graph, CentipedeEnv.OBSERVATION_LAYOUT)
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
        joints (:attr:`RobotGraph.body_nodes`); ``global`` entries to the root, ``broadcast``
        entries to every joint's node. Entries of the
        world body go nowhere (they are constant). ``graph`` must be the graph of ``model``.
        """
        layout = check_layout(layout)
        _check_graph_of_model(model, graph)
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
            elif seg.field == "broadcast":  # e.g. the end effector's position, to every joint's node
                for node in features[1:] if graph.num_nodes > 1 else features:
                    node.extend(range(offset, offset + seg.size))
                offset += seg.size
            else:
                allowed = sorted(_QPOS_FIELDS | _DOF_FIELDS | set(_BODY_FIELDS) | {"global", "broadcast"})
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


def _check_graph_of_model(model: mujoco.MjModel, graph: RobotGraph) -> None:
    """Raise unless ``graph`` was read from a model with ``model``'s joints, bodies and motors."""
    joints = [model.joint(j).name or f"joint_{j}" for j in range(model.njnt)]
    graph_joints = sorted(j for node in graph.node_joints for j in node)
    problems = []
    if graph_joints != list(range(model.njnt)):
        problems.append(f"the graph's nodes hold {len(graph_joints)} joints, the model has {model.njnt}")
    else:
        for node, name in enumerate(graph.node_names[1:], start=1):
            (joint,) = graph.node_joints[node]
            if joints[joint] != name:
                problems.append(f"node {node} is {name!r} but the model's joint {joint} is {joints[joint]!r}")
                break
    if len(graph.body_nodes) != model.nbody:
        problems.append(f"the graph knows {len(graph.body_nodes)} bodies, the model has {model.nbody}")
    if graph.num_actions != model.nu:
        problems.append(f"the graph has {graph.num_actions} motors, the model has {model.nu}")
    if problems:
        raise ValueError(
            f"the graph {graph.describe()} is not the graph of this model ({'; '.join(problems)}): "
            "build both from the same robot"
        )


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
