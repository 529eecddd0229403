"""Robot models behind one interface: the builtin two-link arm and URDF arms through Pinocchio."""

from blfrun.plant.robot import Robot, RobotSection
from blfrun.plant.twolink import TwoLink

__all__ = ["Robot", "RobotSection", "TwoLink"]
