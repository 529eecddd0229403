"""Robot models behind one interface: the builtin two-link arm and URDF arms through Pinocchio."""

from blfrun.robots.base import Robot, RobotSection
from blfrun.robots.twolink import TwoLink

__all__ = ["Robot", "RobotSection", "TwoLink"]
