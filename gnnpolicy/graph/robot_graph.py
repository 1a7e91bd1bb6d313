"""The morphology graph of a MuJoCo robot, read from its compiled kinematic tree."""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import mujoco
import torch

__all__ = ["RobotGraph", "EDGE_TYPES", "ROOT", "name_stem", "gather_actuators"]

ROOT = "root"
#: Edge kinds, in the order of their ids in :attr:`RobotGraph.edge_type`.
EDGE_TYPES = ("to_child", "to_parent", "self", "broadcast")
_TO_CHILD, _TO_PARENT, _SELF, _BROADCAST = range(len(EDGE_TYPES))

_STEM = re.compile(r"[_\-]?\d+$")


def name_stem(name: str) -> str:
    """The joint name without its trailing index: ``lefthip_3`` -> ``lefthip``."""
    stem = _STEM.sub("", name)
    return stem or name


@dataclass(frozen=True, eq=False)
class RobotGraph:
    """A robot's body as a graph: one root node, one node per (non-root) joint.

    Node 0 is the root: it stands for the robot's base and owns its free joint, or the
    unactuated joints of a body hanging from the world (the ``rootx/rootz/rooty`` slides of
    the planar robots); a fixed-base robot's root owns none. Every other joint is a node, in
    MuJoCo's (document) order. A joint's parent is the first joint of its body, or, for the
    first joint of a body, the first joint of the nearest ancestor body that has one (the root
    when none has). Bodies are not nodes (NerveNet prunes them).

    Build it with :meth:`from_mujoco`; all fields are read-only.

    Attributes:
        node_names: ``[N]`` names: ``"root"``, then the joint names.
        node_type_names: ``[N]`` type name of each node (the joint's name stem by default).
        type_vocabulary: the type names that :attr:`node_type` indexes into. Share one
            vocabulary between robots whose policies share weights.
        node_type: ``[N]`` int64 type ids.
        parent: ``[N]`` int64 tree parent of each node, ``-1`` for the root.
        edge_index: ``[2, E]`` int64 (source, target) of every directed edge: each tree edge in
            both directions, then self loops and broadcast edges when asked for.
        edge_type: ``[E]`` int64 ids into :data:`EDGE_TYPES`.
        node_joints: MuJoCo joint ids of each node.
        actuator_nodes: ``[nu]`` int64 node of each actuator, in actuator order.
        body_nodes: the nodes that read each MuJoCo body's quantities (contact forces, ...):
            the body's joint nodes, the root for the root body, the nearest ancestor's for a
            body without joints, none for the world.
        name: the robot's name (``make_graph`` gives the env id), used in error messages.

    Example:
        >>> import mujoco
        >>> from gnnpolicy.robots import centipede_xml
        >>> graph = RobotGraph.from_mujoco(mujoco.MjModel.from_xml_string(centipede_xml(6)))
        >>> graph.num_nodes, graph.num_tree_edges, graph.edge_index.shape
        (17, 16, torch.Size([2, 32]))
        >>> graph.type_vocabulary
        ('root', 'lefthip', 'ankle', 'righthip', 'body', 'bodyupdown')
    """

    node_names: tuple[str, ...]
    node_type_names: tuple[str, ...]
    type_vocabulary: tuple[str, ...]
    node_type: torch.Tensor
    parent: torch.Tensor
    edge_index: torch.Tensor
    edge_type: torch.Tensor
    node_joints: tuple[tuple[int, ...], ...]
    actuator_nodes: torch.Tensor
    body_nodes: tuple[tuple[int, ...], ...] = field(repr=False)
    name: str = ""

    @classmethod
    def from_mujoco(
        cls,
        model: mujoco.MjModel,
        *,
        root_joints: Sequence[str] | None = None,
        node_types: Mapping[str, str] | Callable[[str], str] | None = None,
        type_vocabulary: Sequence[str] | None = None,
        self_loops: bool = False,
        broadcast_from: str | None = None,
        name: str = "",
    ) -> RobotGraph:
        """Read the graph of a compiled MuJoCo model.

        Args:
            model: the compiled model.
            root_joints: names of the joints merged into the root node. Default: every free
                joint, and every unactuated joint of a body whose parent is the world.
            node_types: type name of each node, as a map from node name to type (missing names
                fall back to the stem) or a function of the node name. Default: the joint
                name's stem (``lefthip_0`` -> ``lefthip``); the root's type is ``"root"``.
            type_vocabulary: the type names, in id order. Default: the types in order of first
                appearance. Pass the same vocabulary to graphs whose policies share weights.
            self_loops: add an edge from every node to itself (the GCN of Oliva et al.'s CNN-GN).
            broadcast_from: a node name, or ``"last"`` for the last joint node: add edges
                from it to every other node (Oliva et al.'s end-effector edges).
            name: the robot's name, for error messages.
        """
        if model.njnt == 0:
            raise ValueError(
                "the model has no joints: a robot graph needs at least one joint "
                "(free, ball, slide or hinge)"
            )
        joint_names = [model.joint(j).name or f"joint_{j}" for j in range(model.njnt)]
        actuated = _actuated_joints(model)
        if root_joints is None:
            root_set = {
                j for j in range(model.njnt)
                if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE)
                or (j not in actuated and model.body_parentid[model.jnt_bodyid[j]] == 0)
            }
        else:
            unknown = [name for name in root_joints if name not in joint_names]
            if unknown:
                raise ValueError(
                    f"root_joints {unknown} are not joints of the model; its joints are {joint_names}"
                )
            root_set = {joint_names.index(name) for name in root_joints}

        node_of_joint: dict[int, int] = {j: 0 for j in root_set}
        node_joints: list[list[int]] = [sorted(root_set)]
        names = [ROOT]
        for j in range(model.njnt):
            if j not in root_set:
                node_of_joint[j] = len(names)
                node_joints.append([j])
                names.append(joint_names[j])
        if len(set(names)) != len(names):
            raise ValueError(f"node names must be unique; the joints give {names}")

        # First joint node of each body, and the node that stands for each body (its own first
        # joint, else its nearest ancestor's, else the root).
        first_node_of_body: dict[int, int] = {}
        for j in range(model.njnt):
            if j not in root_set:
                first_node_of_body.setdefault(int(model.jnt_bodyid[j]), node_of_joint[j])

        def anchor(body: int) -> int:
            while body != 0:
                if body in first_node_of_body:
                    return first_node_of_body[body]
                body = int(model.body_parentid[body])
            return 0

        parent = [-1] * len(names)
        for j in range(model.njnt):
            if j in root_set:
                continue
            node, body = node_of_joint[j], int(model.jnt_bodyid[j])
            first = first_node_of_body[body]
            parent[node] = first if first != node else anchor(int(model.body_parentid[body]))

        # Nodes that read each body's quantities (cfrc_ext, cinert, ...): all joint nodes of the
        # body; the root for a body with only root joints; the nearest ancestor's nodes for a
        # body without joints. The world body feeds no node.
        joints_by_body: dict[int, list[int]] = {}
        for j in range(model.njnt):
            joints_by_body.setdefault(int(model.jnt_bodyid[j]), []).append(node_of_joint[j])
        body_nodes: list[tuple[int, ...]] = [()]
        for body in range(1, model.nbody):
            b = body
            while b != 0 and b not in joints_by_body:
                b = int(model.body_parentid[b])
            body_nodes.append(tuple(dict.fromkeys(joints_by_body[b])) if b else (0,))

        types = [_node_type(name, node_types) for name in names]
        if node_types is None or not _has_override(node_types, ROOT):
            types[0] = ROOT
        if type_vocabulary is None:
            vocabulary = tuple(dict.fromkeys(types))
        else:
            vocabulary = tuple(type_vocabulary)
            missing = sorted(set(types) - set(vocabulary))
            if missing:
                raise ValueError(
                    f"node types {missing} are not in type_vocabulary {list(vocabulary)}"
                )

        edges: list[tuple[int, int, int]] = []
        for node, p in enumerate(parent):
            if p >= 0:
                edges += [(p, node, _TO_CHILD), (node, p, _TO_PARENT)]
        if self_loops:
            edges += [(node, node, _SELF) for node in range(len(names))]
        if broadcast_from is not None:
            source = len(names) - 1 if broadcast_from == "last" else None
            if source is None:
                if broadcast_from not in names:
                    raise ValueError(
                        f"broadcast_from={broadcast_from!r} is not a node; nodes are {names} or 'last'"
                    )
                source = names.index(broadcast_from)
            edges += [(source, node, _BROADCAST) for node in range(len(names)) if node != source]
        edge_tensor = torch.tensor(edges, dtype=torch.long).reshape(-1, 3)

        actuator_nodes = [node_of_joint[int(model.actuator_trnid[a, 0])] for a in range(model.nu)]
        return cls(
            node_names=tuple(names),
            node_type_names=tuple(types),
            type_vocabulary=vocabulary,
            node_type=torch.tensor([vocabulary.index(t) for t in types], dtype=torch.long),
            parent=torch.tensor(parent, dtype=torch.long),
            edge_index=edge_tensor[:, :2].T.contiguous(),
            edge_type=edge_tensor[:, 2].contiguous(),
            node_joints=tuple(tuple(js) for js in node_joints),
            actuator_nodes=torch.tensor(actuator_nodes, dtype=torch.long),
            body_nodes=tuple(body_nodes),
            name=name,
        )

    # ------------------------------------------------------------------ sizes
    @property
    def num_nodes(self) -> int:
        return len(self.node_names)

    @property
    def num_edges(self) -> int:
        """Number of directed edges (columns of :attr:`edge_index`)."""
        return self.edge_index.shape[1]

    @property
    def num_tree_edges(self) -> int:
        """Number of undirected edges of the kinematic tree."""
        return int((self.parent >= 0).sum())

    @property
    def num_actions(self) -> int:
        return len(self.actuator_nodes)

    @property
    def actuated_mask(self) -> torch.Tensor:
        """``[N]`` bool: nodes that drive at least one actuator."""
        mask = torch.zeros(self.num_nodes, dtype=torch.bool)
        mask[self.actuator_nodes] = True
        return mask

    # --------------------------------------------------------------- matrices
    def adjacency(self, *, add_self_loops: bool = True) -> torch.Tensor:
        """``[N, N]`` GCN adjacency ``D^-1/2 (A + I) D^-1/2`` (Kipf & Welling), float32.

        Row ``i`` holds the weights with which node ``i`` gathers its neighbours, so
        ``adjacency() @ x`` is one GCN propagation. Edges of every type count, each once.
        """
        n = self.num_nodes
        a = torch.zeros(n, n)
        src, dst = self.edge_index
        a[dst, src] = 1.0
        if add_self_loops:
            a = torch.maximum(a, torch.eye(n))
        deg = a.sum(dim=1)
        inv_sqrt = torch.where(deg > 0, deg.rsqrt(), torch.zeros_like(deg))
        return inv_sqrt[:, None] * a * inv_sqrt[None, :]

    def message_adjacency(self) -> torch.Tensor:
        """``[len(EDGE_TYPES), N, N]`` mean-aggregation weights, per edge type, float32.

        ``out[t, i, j] = 1 / indeg(i)`` when there is an edge ``j -> i`` of type ``t``, so
        ``sum_t out[t] @ message_t`` is the mean of the incoming messages of node ``i``.
        """
        n = self.num_nodes
        a = torch.zeros(len(EDGE_TYPES), n, n)
        src, dst = self.edge_index
        a[self.edge_type, dst, src] = 1.0
        indeg = a.sum(dim=(0, 2))
        return a / indeg.clamp(min=1.0)[None, :, None]

    # ---------------------------------------------------------------- actions
    def node_values_to_action(self, values: torch.Tensor) -> torch.Tensor:
        """Per-node values ``[..., N]`` to the env's action vector ``[..., nu]``.

        Actuators come in the model's actuator order; nodes without a motor are dropped.
        """
        if values.shape[-1] != self.num_nodes:
            raise ValueError(
                f"expected per-node values with last dimension {self.num_nodes} (the nodes), "
                f"got shape {tuple(values.shape)}"
            )
        return gather_actuators(values, self.actuator_nodes.to(values.device))

    def describe(self) -> str:
        """A one-line description for error messages: name, nodes, actuators, types."""
        actuated = [self.node_names[i] for i in self.actuator_nodes.tolist()]
        return (
            f"{self.name or 'a robot'} ({self.num_nodes} nodes, {self.num_actions} motors on "
            f"{_short(actuated)}, node types {_short(self.type_vocabulary)})"
        )

    def same_robot(self, other: RobotGraph) -> bool:
        """Whether two graphs have the same nodes, types, edges and motors."""
        return (
            self.node_names == other.node_names
            and self.node_type_names == other.node_type_names
            and self.type_vocabulary == other.type_vocabulary
            and torch.equal(self.edge_index, other.edge_index)
            and torch.equal(self.edge_type, other.edge_type)
            and torch.equal(self.actuator_nodes, other.actuator_nodes)
        )

    def __repr__(self) -> str:
        return (
            f"RobotGraph(num_nodes={self.num_nodes}, num_tree_edges={self.num_tree_edges}, "
            f"num_actions={self.num_actions}, types={list(self.type_vocabulary)})"
        )


def gather_actuators(values: torch.Tensor, actuator_nodes: torch.Tensor) -> torch.Tensor:
    """Per-node values ``[..., N]`` to actions ``[..., nu]``: the value of each actuator's node."""
    return values.index_select(-1, actuator_nodes)


def _short(names: Sequence[str], limit: int = 6) -> str:
    names = list(names)
    head = ", ".join(names[:limit])
    return f"[{head}, ... {len(names) - limit} more]" if len(names) > limit else f"[{head}]"


_JOINT_TRANSMISSIONS = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))


def _actuated_joints(model: mujoco.MjModel) -> set[int]:
    joints = set()
    for a in range(model.nu):
        if int(model.actuator_trntype[a]) not in _JOINT_TRANSMISSIONS:
            name = model.actuator(a).name or f"actuator {a}"
            raise ValueError(
                f"{name} drives a {mujoco.mjtTrn(model.actuator_trntype[a]).name} transmission; "
                "only joint actuators can be mapped to graph nodes"
            )
        joints.add(int(model.actuator_trnid[a, 0]))
    return joints


def _has_override(node_types, name: str) -> bool:
    return callable(node_types) or name in node_types


def _node_type(name: str, node_types) -> str:
    if node_types is None:
        return name_stem(name)
    if callable(node_types):
        return node_types(name)
    return node_types.get(name, name_stem(name))
