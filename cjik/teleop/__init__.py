"""Teleoperation: one streaming controller (:class:`Teleop`) that every front end uses — the
MuJoCo viewer, devices and recorded files, the ROS 2 bridge — with servo-grade safety."""

from cjik.teleop.controller import Contact, State, Teleop, TeleopOptions, TeleopStep
from cjik.teleop.reasons import Limit

__all__ = ["Contact", "Limit", "State", "Teleop", "TeleopOptions", "TeleopStep"]
