"""MuJoCo models of gnnpolicy's robots and what a graph needs to know of any robot.

* :mod:`gnnpolicy.robots.centipede_xml`: NerveNet's Centipede-N as MJCF, any number of legs.
* :mod:`gnnpolicy.robots.reach_xml`: the reaching arms of CNN-GN (planar two-link, 7-DoF).
* :mod:`gnnpolicy.robots.facts`: observation layouts and node types (gnnpolicy's robots and
  Gymnasium's MuJoCo robots).

Nothing here imports torch.
"""

from gnnpolicy.robots.centipede_xml import centipede_xml
from gnnpolicy.robots.facts import GYMNASIUM_LAYOUTS, GYMNASIUM_NODE_TYPES, RobotFacts, Segment, robot_facts, robot_name

__all__ = ["centipede_xml", "GYMNASIUM_LAYOUTS", "GYMNASIUM_NODE_TYPES", "RobotFacts", "Segment", "robot_facts", "robot_name"]
