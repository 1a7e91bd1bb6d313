"""What a graph needs to know of each robot: its observation layout and its node types.

gnnpolicy's own robots declare both as class attributes of their Gymnasium env
(``OBSERVATION_LAYOUT``, ``NODE_TYPE_VOCABULARY``); the MuJoCo robots that ship with Gymnasium
get theirs from the tables below. :func:`robot_facts` finds them for an env id. Nothing here
imports torch, so Gymnasium's workers can import the envs cheaply.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = [
    "Segment",
    "RobotFacts",
    "GYMNASIUM_LAYOUTS",
    "GYMNASIUM_NODE_TYPES",
    "robot_facts",
    "robot_name",
]


@dataclass(frozen=True)
class Segment:
    """A contiguous run of the observation taken from one ``mjData`` field.

    ``field`` is a per-qpos field (``qpos``, ``sin_qpos``, ``cos_qpos``), a per-dof field
    (``qvel``, ``qfrc_actuator``, ``qfrc_constraint``), a per-body field (``cfrc_ext``,
    ``cinert``, ``cvel``; ``start``/``stop`` count bodies), ``global``: ``size`` values that
    belong to no joint (a target position, say), given to the root node, or ``broadcast``:
    ``size`` values given to every joint's node (an arm's end-effector position).
    """

    field: str
    start: int = 0
    stop: int | None = None
    size: int = 0


@dataclass(frozen=True)
class RobotFacts:
    """A robot's observation layout, node type rule and type vocabulary (``None``: defaults)."""

    layout: tuple[Segment, ...]
    node_types: Callable[[str], str] | None = None
    type_vocabulary: tuple[str, ...] | None = None


def _strip(*patterns: str) -> Callable[[str], str]:
    """A node type rule: the joint name with each regex pattern removed."""

    def node_type(name: str) -> str:
        for pattern in patterns:
            name = re.sub(pattern, "", name)
        return name

    node_type.__qualname__ = f"strip{patterns}"
    return node_type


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

#: Node types by function: joints that do the same job on either side of the body share a
#: type (and so their weights), as NerveNet's types do for its own robots. Robots not listed
#: (Ant, HalfCheetah, InvertedPendulum, ...) keep the default, the joint name's stem.
GYMNASIUM_NODE_TYPES: dict[str, Callable[[str], str]] = {
    "Walker2d": _strip(r"_left", r"_joint$"),  # thigh, leg, foot on both legs
    "Hopper": _strip(r"_joint$"),
    "Humanoid": _strip(r"^(left|right)_"),  # hip_x, knee, shoulder1, elbow, ... on both sides
    "HumanoidStandup": _strip(r"^(left|right)_"),
    "Swimmer": _strip(r"^motor\d+_"),  # every body joint is a "rot"
    "Pusher": _strip(r"^r_", r"_joint$"),
}


def robot_name(env_id: str) -> str:
    """``"gnnpolicy/Centipede-6-v0"`` -> ``"Centipede-6"``, ``"Ant-v5"`` -> ``"Ant"``."""
    return re.sub(r"-v\d+$", "", env_id.split("/")[-1])


def robot_facts(env_id: str, env=None) -> RobotFacts:
    """The observation layout and node types of an env id.

    ``env`` (the unwrapped Gymnasium env) is asked first: a class that declares
    ``OBSERVATION_LAYOUT`` (and optionally ``NODE_TYPE_VOCABULARY``) describes itself. Gymnasium's
    robots are looked up by name, v5 only (the version whose layout is documented here).
    """
    layout = getattr(env, "OBSERVATION_LAYOUT", None)
    if layout is not None:
        return RobotFacts(tuple(layout), None, getattr(env, "NODE_TYPE_VOCABULARY", None))
    name = env_id.split("/")[-1]
    base, _, version = name.rpartition("-v")
    if base in GYMNASIUM_LAYOUTS and version == "5":
        return RobotFacts(GYMNASIUM_LAYOUTS[base], GYMNASIUM_NODE_TYPES.get(base))
    known = ", ".join(f"{k}-v5" for k in GYMNASIUM_LAYOUTS)
    raise ValueError(
        f"no observation layout is known for {env_id!r}: pass `layout=` (a sequence of Segment) "
        f"or use one of gnnpolicy/[Cp]Centipede-N-v0, {known}"
    )


def check_layout(layout: Sequence[Segment]) -> tuple[Segment, ...]:
    layout = tuple(layout)
    bad = [s for s in layout if not isinstance(s, Segment)]
    if bad:
        raise TypeError(f"a layout is a sequence of Segment, got {bad[0]!r}")
    return layout
