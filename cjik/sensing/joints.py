"""Which joints carry a torque sensor: the arm's revolute joints (joint_1 … joint_7 on the Gen3).

The Gen3 measures the torque at each of its seven actuators; the platform's joints (the
flipper height, the 10-DOF model's chassis roll and pitch) have none. A sensing object
takes the measured joints by name or velocity index; by default, :func:`arm_joints`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from cjik.exceptions import InvalidInputError, ModelError, UnknownNameError
from cjik.model.robot import Robot
from cjik.validation import as_vector

#: the Gen3's joint names: joint_1 … joint_7 (Kinova's kortex_description)
ARM_JOINT = re.compile(r"joint_[1-9][0-9]*")


def arm_joints(robot: Robot) -> tuple[str, ...]:
    """The robot's revolute joints named ``joint_<k>`` (velocity order): the Gen3's seven.

    Raises:
        ModelError: the robot has no such joint.
    """
    names = tuple(
        name
        for name, joint in zip(robot.model.names[1:], robot.model.joints[1:], strict=True)
        if ARM_JOINT.fullmatch(name) and _revolute(joint.shortname())
    )
    if not names:
        raise ModelError(
            f"{robot.name}: no revolute joint named joint_<k> (the arm's torque-sensed joints); "
            "give the measured joints by name"
        )
    return names


def _revolute(shortname: str) -> bool:
    # JointModelRX/RY/RZ, JointModelRevoluteUnaligned (1-DOF joints only: Robot checks nq == nv)
    return shortname.startswith(("JointModelR", "JointModelRevolute"))


def measured_joints(
    robot: Robot, joints: Sequence[str | int] | None
) -> tuple[tuple[str, ...], np.ndarray]:
    """(names, velocity indices) of the measured joints; ``None``: :func:`arm_joints`.

    Joints are given by name or by velocity index, each once, in any order (the order is
    kept: it is the order of the torques and residuals).

    Raises:
        UnknownNameError: a name that is not a joint.
        InvalidInputError: an index out of range, a repeated joint, an empty list.
    """
    if joints is None:
        joints = arm_joints(robot)
    if isinstance(joints, (str, bytes)) or not isinstance(joints, Sequence):
        raise InvalidInputError(f"joints must be a sequence of names or indices, got {joints!r}")
    names: list[str] = []
    for joint in joints:
        if isinstance(joint, str):
            if joint not in robot.joint_names:
                raise UnknownNameError("joint", joint, robot.joint_names)
            names.append(joint)
        elif isinstance(joint, (int, np.integer)) and not isinstance(joint, bool):
            if not 0 <= int(joint) < robot.nv:
                raise InvalidInputError(f"joint index {joint} is not in [0, {robot.nv})")
            names.append(robot.joint_names[int(joint)])
        else:
            raise InvalidInputError(f"a joint is a name or a velocity index, got {joint!r}")
    if not names:
        raise InvalidInputError("at least one measured joint is needed")
    if len(set(names)) != len(names):
        raise InvalidInputError(f"joints are repeated: {names}")
    return tuple(names), np.array([robot.joint_index(n) for n in names], dtype=int)


def per_joint(
    value: float | npt.ArrayLike,
    size: int,
    name: str,
    *,
    bound: Literal["positive", "nonnegative", "any"] = "any",
) -> np.ndarray:
    """A scalar or one value per joint as a finite (size,) float array, or InvalidInputError.

    ``bound``: every value must be > 0 ("positive"), >= 0 ("nonnegative") or just finite.
    """
    raw = np.asarray(value)
    if raw.ndim > 1:
        raise InvalidInputError(f"{name} needs 1 or {size} values, got shape {raw.shape}")
    flat = np.atleast_1d(raw)
    array = as_vector(flat, flat.size, name)
    if array.size == 1:
        array = np.full(size, float(array[0]))
    if array.shape != (size,):
        raise InvalidInputError(
            f"{name} needs 1 or {size} values (one per joint), got {array.size}"
        )
    if bound == "positive" and not np.all(array > 0):
        raise InvalidInputError(f"{name} must be > 0, got {array.tolist()}")
    if bound == "nonnegative" and not np.all(array >= 0):
        raise InvalidInputError(f"{name} must be >= 0, got {array.tolist()}")
    return array
