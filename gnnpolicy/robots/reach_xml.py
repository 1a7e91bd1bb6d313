"""MJCF of the reaching robots of Oliva et al.'s CNN-GN paper: a planar two-link arm and a 7-DoF arm
built from the KUKA LBR iiwa 14's kinematics and masses, each with a top-down camera and a target.

The scenes are plain: a grey floor, a light without shadows, the arm in light grey, the target a
white disc (bright against the floor in grayscale), and the off-screen buffer sized to the image
(rendering does no work the image does not need).
"""

from __future__ import annotations

import math

__all__ = ["planar_reach_xml", "arm_reach_xml", "PLANAR_LINKS", "IIWA_JOINTS", "IIWA_MAX_SPEED"]

#: The planar arm's link lengths (m): a reach of 1 m, the target threshold 0.2 m of it (docs/reach.md).
PLANAR_LINKS = (0.5, 0.5)

#: The iiwa 14's chain: (offset along z from the previous joint in m, joint axis, range in rad).
IIWA_JOINTS = (
    (0.1575, "0 0 1", 2.96706),
    (0.2025, "0 1 0", 2.0944),
    (0.2045, "0 0 1", 2.96706),
    (0.2155, "0 -1 0", 2.0944),
    (0.1845, "0 0 1", 2.96706),
    (0.2155, "0 1 0", 2.0944),
    (0.081, "0 0 1", 3.05433),
)
IIWA_FLANGE = 0.045  # beyond joint 7
IIWA_MASSES = (5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2)  # links 1..7 (the base, 5 kg, is fixed)
#: Maximum joint speeds of the iiwa 14 (rad/s), the datasheet's 85, 85, 100, 75, 130, 135, 135 deg/s.
IIWA_MAX_SPEED = tuple(math.radians(d) for d in (85, 85, 100, 75, 130, 135, 135))


def _check_size(image_size: int) -> int:
    if isinstance(image_size, bool) or not isinstance(image_size, int) or image_size < 1:
        raise ValueError(f"image_size must be a positive integer (pixels per side), got {image_size!r}")
    return image_size


def _scene(image_size: int, half_width: float, height: float, body: str, actuators: str, extra_visual: str = "") -> str:
    fovy = math.degrees(2 * math.atan(half_width / height))
    return f"""<mujoco model="reach">
  <compiler angle="radian"/>
  <option timestep="0.01" integrator="implicitfast"/>
  <visual>
    <global offwidth="{image_size}" offheight="{image_size}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.6 0.6 0.6" diffuse="0.3 0.3 0.3" specular="0 0 0"/>{extra_visual}
  </visual>
  <default>
    <geom contype="0" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="{half_width * 1.5} {half_width * 1.5} 0.1" rgba="0.25 0.25 0.25 1"/>
    <camera name="top" pos="0 0 {height}" xyaxes="1 0 0 0 1 0" fovy="{fovy:.4f}"/>
    <body name="target" mocap="true" pos="0.5 0 0">
      <geom name="target" type="cylinder" size="0.06 0.002" rgba="1 1 1 1"/>
    </body>
{body}
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def planar_reach_xml(image_size: int = 100, links: tuple[float, float] = PLANAR_LINKS) -> str:
    """The planar two-link arm: its base fixed at the origin, two hinges about z limited to
    +-pi (the angles a policy reads stay in one turn: unlimited, a policy that spun the arm saw
    angles it never trained on), joint-velocity servos (``velocity`` actuators, commands in rad/s
    within +-1), seen from above."""
    _check_size(image_size)
    l1, l2 = links
    body = f"""    <body name="base" pos="0 0 0.05">
      <geom type="cylinder" size="0.06 0.05" rgba="0.6 0.6 0.6 1"/>
      <body name="link1">
        <joint name="joint_1" type="hinge" axis="0 0 1" range="{-math.pi:.6f} {math.pi:.6f}" damping="0.1"/>
        <geom type="capsule" fromto="0 0 0 {l1} 0 0" size="0.04" mass="1"/>
        <body name="link2" pos="{l1} 0 0">
          <joint name="joint_2" type="hinge" axis="0 0 1" range="{-math.pi:.6f} {math.pi:.6f}" damping="0.1"/>
          <geom type="capsule" fromto="0 0 0 {l2} 0 0" size="0.03" mass="0.5"/>
          <site name="end_effector" pos="{l2} 0 0" size="0.02"/>
        </body>
      </body>
    </body>"""
    actuators = """    <velocity name="joint_1" joint="joint_1" kv="20" ctrlrange="-1 1"/>
    <velocity name="joint_2" joint="joint_2" kv="10" ctrlrange="-1 1"/>"""
    return _scene(image_size, (l1 + l2) * 1.1, 3.0, body, actuators)


def arm_reach_xml(image_size: int = 100) -> str:
    """The 7-DoF arm: the iiwa 14's chain (joints alternating about z and y, its offsets, masses
    and ranges) of capsules, gravity compensated, the first six joints in velocity servos within
    the datasheet's speeds, the seventh locked at 0 (link 7 and the flange fixed to link 6); seen from above."""
    _check_size(image_size)
    body = '    <body name="base" pos="0 0 0">\n      <geom type="cylinder" size="0.1 0.05" pos="0 0 0.05" mass="5"/>\n'
    indent = "      "
    for i, ((offset, axis, limit), mass) in enumerate(zip(IIWA_JOINTS, IIWA_MASSES), start=1):
        length = IIWA_JOINTS[i][0] if i < len(IIWA_JOINTS) else IIWA_FLANGE
        # joint 7 does not move the end effector's position: it is locked at 0 (no joint in the
        # model), so the graph has one node per commanded joint
        joint = (f'{indent}  <joint name="joint_{i}" type="hinge" axis="{axis}" range="{-limit} {limit}" '
                 f'limited="true" damping="0.5" armature="0.1"/>\n') if i < 7 else ""
        body += (f'{indent}<body name="link{i}" pos="0 0 {offset}" gravcomp="1">\n{joint}'
                 f'{indent}  <geom type="capsule" fromto="0 0 0 0 0 {length}" size="{0.06 if i < 6 else 0.045}" mass="{mass}"/>\n')
        indent += "  "
    body += f'{indent}<site name="end_effector" pos="0 0 {IIWA_FLANGE}" size="0.02"/>\n'
    for i in range(len(IIWA_JOINTS), 0, -1):
        indent = indent[:-2]
        body += f"{indent}</body>\n"
    body += "    </body>"
    actuators = "\n".join(
        f'    <velocity name="joint_{i}" joint="joint_{i}" kv="{kv}" ctrlrange="{-speed:.5f} {speed:.5f}"/>'
        for i, (speed, kv) in enumerate(zip(IIWA_MAX_SPEED[:6], (400, 400, 150, 150, 40, 40)), start=1)
    )
    return _scene(image_size, 1.1, 3.0, body, actuators)
