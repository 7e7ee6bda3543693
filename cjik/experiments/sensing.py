"""Contact sensing in the simulated loop: the sensing and reaction objects of a task (its
``[sensors]`` and ``[sensing]`` tables). The calibration run is
:func:`cjik.experiments.build.calibrate_task` (it builds a loop).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from cjik.constraints.clearance import Clearance, link_radius
from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import CjikError, TaskFileError
from cjik.experiments.taskfile import Task, _one_line
from cjik.model.robot import Robot
from cjik.sensing.contact import ContactSensing
from cjik.sensing.detector import Thresholds
from cjik.sensing.reaction import ContactReaction
from cjik.sim.scene import Scene
from cjik.sim.torques import TorqueSensors


def sensing_parts(
    task: Task,
    robot: Robot,
    constraint: InsertionConstraint,
    scene: Scene,
    clearance: Clearance | None,
    thresholds: Thresholds | None,
    mode: str = "physics",
) -> tuple[ContactSensing, TorqueSensors, ContactReaction]:
    """The task's torque sensors (on the scene), contact sensing on the controller's model
    and its reaction (on the controller's clearance model, if any), for
    :class:`cjik.sim.loop.ClosedLoop`.

    Raises:
        TaskFileError: not the physics mode; sensors or thresholds that do not fit the
            robot and the scene.
    """
    if mode != "physics":
        raise TaskFileError(f'{task.path}: sensing: needs [sim] mode = "physics" (torques)')
    assert thresholds is not None  # (the builder calibrates for physics)
    try:
        sensors = task.sensors.sensors(scene.model)
        sensing = ContactSensing.from_options(
            robot, constraint, thresholds, float(scene.model.opt.timestep), task.sensing,
            radius=link_radius(robot, constraint.body),
            clearance=clearance,
        )  # fmt: skip
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: sensing: {_one_line(exc)}") from exc
    return sensing, sensors, ContactReaction(task.reaction, constraint, clearance)


def with_sensing(task: Task, enabled: bool = True, **changes: Any) -> Task:
    """``task`` with sensing switched on or off (and other [sensing] options changed)."""
    return dataclasses.replace(
        task, sensing=dataclasses.replace(task.sensing, enabled=enabled, **changes)
    )
