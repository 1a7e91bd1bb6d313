"""MJCF generator for NerveNet's Centipede-N robot.

The facts (bodies, joints, ranges, densities, actuator order and gears) are those of NerveNet's
Centipede (Wang et al., ICLR 2018), listed in ``docs/robots.md``; the XML is written from
them, nothing is copied.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from xml.etree import ElementTree as ET

#: The legs NerveNet's ``CpCentipede-N`` disables: the two back legs, on ``torso_0``.
CP_DISABLED_LEGS = (0, 1)

__all__ = ["CP_DISABLED_LEGS", "centipede_name", "centipede_xml", "check_num_legs", "check_disabled_legs", "leg_joint_names"]



def centipede_name(num_legs: int, disabled_legs: Iterable[int] = ()) -> str:
    """The robot's name: ``Centipede-N``, ``CpCentipede-N`` (NerveNet's disabled back legs), or
    ``Centipede-N (legs [...] disabled)`` for other disabled legs.

    Example:
        >>> centipede_name(8, CP_DISABLED_LEGS), centipede_name(6)
        ('CpCentipede-8', 'Centipede-6')
    """
    disabled_legs = tuple(disabled_legs)
    if not disabled_legs:
        return f"Centipede-{num_legs}"
    if disabled_legs == CP_DISABLED_LEGS:
        return f"CpCentipede-{num_legs}"
    return f"Centipede-{num_legs} (legs {list(disabled_legs)} disabled)"


TORSO_SPACING = 0.5
TORSO_RADIUS = 0.25
LEG_OFFSET = 0.28
THIGH_LENGTH = 0.28
SHIN_LENGTH = 0.6
LIMB_RADIUS = 0.08
LEG_GEAR = 150
BODY_GEAR = 100


def check_num_legs(num_legs) -> int:
    """Return ``num_legs`` as an int, or raise a clear error."""
    if isinstance(num_legs, bool) or not isinstance(num_legs, int):
        if isinstance(num_legs, float) and num_legs.is_integer():
            num_legs = int(num_legs)
        else:
            raise ValueError(
                f"num_legs must be an integer >= 4, got {num_legs!r} ({type(num_legs).__name__})"
            )
    if num_legs < 4:
        raise ValueError(f"num_legs must be an integer >= 4, got {num_legs}")
    return num_legs


def check_disabled_legs(num_legs: int, disabled_legs: Iterable[int]) -> tuple[int, ...]:
    """Return the sorted, unique disabled legs, or raise if one does not exist."""
    if isinstance(disabled_legs, (str, bytes)) or not isinstance(disabled_legs, Iterable):
        raise ValueError(
            f"disabled_legs is a collection of leg indices such as (0, 1), got {disabled_legs!r} "
            f"({type(disabled_legs).__name__}); a Centipede-{num_legs} has legs 0..{num_legs - 1}"
        )
    legs = []
    for leg in disabled_legs:
        if isinstance(leg, bool) or not isinstance(leg, int) or not 0 <= leg < num_legs:
            raise ValueError(
                f"cannot disable leg {leg!r}: a Centipede-{num_legs} has legs 0..{num_legs - 1}"
            )
        legs.append(leg)
    return tuple(sorted(set(legs)))


def leg_joint_names(leg: int) -> tuple[str, str]:
    """The hip and ankle joint names of leg ``leg`` (even legs are left, odd legs right)."""
    hip = f"lefthip_{leg}" if leg % 2 == 0 else f"righthip_{leg}"
    return hip, f"ankle_{leg}"


def _fmt(*values: float) -> str:
    return " ".join(f"{v:g}" for v in values)


def centipede_xml(num_legs: int, disabled_legs: Iterable[int] = ()) -> str:
    """Write the MJCF of a Centipede with ``num_legs`` legs.

    Args:
        num_legs: number of legs, an integer >= 4. Legs ``2k`` and ``2k + 1`` hang on torso
            ``k``; an odd count gives the last torso a single (left) leg.
        disabled_legs: legs whose hip and ankle motors are removed. The legs stay in the model
            as passive joints. NerveNet's ``CpCentipede-N`` disables legs 0 and 1.

    Returns:
        The MJCF document as a string, ready for ``mujoco.MjModel.from_xml_string``.

    Example:
        >>> import mujoco
        >>> model = mujoco.MjModel.from_xml_string(centipede_xml(6))
        >>> model.nq, model.nv, model.nu
        (23, 22, 16)
    """
    num_legs = check_num_legs(num_legs)
    disabled = set(check_disabled_legs(num_legs, disabled_legs))
    num_torsos = math.ceil(num_legs / 2)

    root = ET.Element("mujoco", model=f"centipede_{num_legs}")
    ET.SubElement(root, "compiler", angle="degree", inertiafromgeom="true")
    ET.SubElement(root, "option", integrator="RK4", timestep="0.01")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "joint", armature="1", damping="1", limited="true")
    ET.SubElement(
        default, "geom", conaffinity="0", condim="3", density="25",
        friction="1.5 0.1 0.1", margin="0.01", rgba="0.8 0.6 0.4 1",
    )
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset, "texture", name="grid", type="2d", builtin="checker", width="512", height="512",
        rgb1="0.1 0.2 0.3", rgb2="0.2 0.3 0.4",
    )
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="40 40")

    world = ET.SubElement(root, "worldbody")
    ET.SubElement(
        world, "light", directional="true", pos="0 0 3", dir="0 0 -1", diffuse="0.8 0.8 0.8",
    )
    ET.SubElement(
        world, "geom", name="floor", type="plane", pos="0 0 0", size="40 40 40",
        conaffinity="1", condim="3", material="grid", rgba="0.8 0.9 0.8 1",
    )

    actuators: list[tuple[str, int]] = []
    parent = world
    for k in range(num_torsos):
        pos = (0, 0, 0.75) if k == 0 else (TORSO_SPACING, 0, 0)
        torso = ET.SubElement(parent, "body", name=f"torso_{k}", pos=_fmt(*pos))
        ET.SubElement(
            torso, "geom", name=f"torso_{k}_geom", type="sphere", size=_fmt(TORSO_RADIUS),
            pos="0 0 0", density="100",
        )
        if k == 0:
            ET.SubElement(
                torso, "joint", name="root", type="free", armature="0", damping="0",
                limited="false", margin="0.01", pos="0 0 0",
            )
        else:
            hinge = {"type": "hinge", "pos": _fmt(-TORSO_RADIUS, 0, 0)}
            ET.SubElement(torso, "joint", name=f"body_{k}", axis="0 0 1", range="-20 20", **hinge)
            ET.SubElement(
                torso, "joint", name=f"bodyupdown_{k}", axis="0 1 0", range="-10 30", **hinge
            )
        for leg in (2 * k, 2 * k + 1):
            if leg >= num_legs:
                continue
            side = -1 if leg % 2 == 0 else 1
            hip, ankle = leg_joint_names(leg)
            thigh = ET.SubElement(torso, "body", name=f"legbody_{leg}", pos=_fmt(0, LEG_OFFSET * side, 0))
            ET.SubElement(thigh, "joint", name=hip, type="hinge", pos="0 0 0", axis="0 0 1", range="-40 40")
            ET.SubElement(
                thigh, "geom", name=f"legbody_{leg}_geom", type="capsule", size=_fmt(LIMB_RADIUS),
                fromto=_fmt(0, 0, 0, 0, THIGH_LENGTH * side, 0),
            )
            foot = ET.SubElement(thigh, "body", name=f"frontFoot_{leg}", pos=_fmt(0, THIGH_LENGTH * side, 0))
            ET.SubElement(
                foot, "joint", name=ankle, type="hinge", pos="0 0 0", axis=_fmt(-side, 0, 0),
                range="30 100",
            )
            ET.SubElement(
                foot, "geom", name=f"frontFoot_{leg}_geom", type="capsule", size=_fmt(LIMB_RADIUS),
                fromto=_fmt(0, 0, 0, 0, SHIN_LENGTH * side, 0),
            )
            if leg not in disabled:
                actuators += [(hip, LEG_GEAR), (ankle, LEG_GEAR)]
        # A torso's body motors follow the motors of its legs.
        if k >= 1:
            actuators += [(f"body_{k}", BODY_GEAR), (f"bodyupdown_{k}", BODY_GEAR)]
        parent = torso

    actuator_el = ET.SubElement(root, "actuator")
    for joint, gear in actuators:
        ET.SubElement(
            actuator_el, "motor", name=joint, joint=joint, gear=str(gear),
            ctrllimited="true", ctrlrange="-1 1",
        )
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
