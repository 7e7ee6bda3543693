"""The robot model: the MJCF file loaded by Pinocchio, its speed limits, flipper figures and
keyframes (read as XML), and the flipper mapping h = l_f cos α (eq. 4-5)."""

from cjik.model.flippers import Flipper
from cjik.model.robot import Robot, load_robot

__all__ = ["Flipper", "Robot", "load_robot"]
