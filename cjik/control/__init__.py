"""End-effector tasks: the pose law (eq. 21-22), desired trajectories, secondary objectives."""

from cjik.control.pose import PoseLaw, quaternion_error

__all__ = ["PoseLaw", "quaternion_error"]
