"""A task's run: the objects a validated :class:`cjik.experiments.taskfile.Task` describes.

:func:`build_loop` (behind :meth:`Task.build`) loads the robot, places the constraint and
the scene, makes the solver (with the ``[solver.secondary]`` objectives), the pose law, the
faults and the supervisor, and wires them into a ready :class:`cjik.sim.loop.ClosedLoop`.
The reader (:mod:`cjik.experiments.taskfile`) checks what a file can say alone; what needs
the robot (a body, a keyframe, a joint, a solver option) is checked here, with the same
one-line ``<file>: <key>: <problem>`` :class:`cjik.TaskFileError`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cjik.analysis.jacobians import constrained_jacobian
from cjik.constraints.clearance import Clearance, default_bodies
from cjik.constraints.insertion import InsertionConstraint, parse_axes
from cjik.constraints.opening import OpeningConstraint
from cjik.control.objectives import JointLimitAvoidance, Manipulability, Objective, PreferredPosture
from cjik.control.pose import PoseLaw
from cjik.exceptions import CjikError, InvalidInputError, TaskFileError
from cjik.experiments.sensing import sensing_parts
from cjik.experiments.taskfile import Task, _one_line, duration_problem
from cjik.experiments.taskhead import start_posture
from cjik.model.robot import Robot, load_robot
from cjik.safety.supervisor import Supervisor, SupervisorOptions
from cjik.sensing.contact import load_thresholds, settle_samples
from cjik.sensing.detector import Thresholds, calibrate
from cjik.sensing.observer import MomentumObserver
from cjik.sim.faults import Faults, describe_sim
from cjik.sim.loop import ClosedLoop
from cjik.sim.options import SimOptions
from cjik.sim.scene import Scene, build_scene
from cjik.sim.torques import TorqueLog
from cjik.solvers import make_solver
from cjik.validation import as_positive


def build_loop(
    task: Task,
    solver: str | None = None,
    *,
    duration: float | None = None,
    mode: str | None = None,
    sim: SimOptions | None = None,
    faults: Faults | None = None,
    supervisor: SupervisorOptions | bool | None = None,
    solver_options: dict[str, Any] | None = None,
    sensing: bool | None = None,
    thresholds: Thresholds | None = None,
) -> ClosedLoop:
    """The closed loop of ``task``; the arguments override the file's settings.

    Args:
        solver: solver name; duration [s]; mode: "physics" or "kinematic".
        sim: :class:`SimOptions` instead of the file's (``mode`` still applies).
        faults: :class:`Faults` instead of the file's.
        supervisor: options, True (the file's, or the defaults), False (none) or
            None (as the file says).
        solver_options: extra keyword options of the solver (over the file's).
        sensing: contact sensing on or off (None: as ``[sensing] enabled`` says).
        thresholds: the detector's thresholds (None: the file's, or a calibration run:
            :func:`task_thresholds`).

    With model error the scene keeps the true robot and the controller (constraint,
    solver, loop) gets the perturbed one (:meth:`Faults.controller_robot`).

    The controller's true-clearance model (:class:`cjik.constraints.clearance.Clearance`)
    is built from the ``[scene]`` table's hole and plate (the scene's own figures), the
    controller's robot and constraint and the ``[clearance]`` bodies; the loop logs it and
    the supervisor's ``min_clearance`` rule watches it. Where it cannot be built (a robot
    whose geoms near the inserted link are not capsules) the run goes on without it,
    unless ``[clearance]`` or ``min_clearance`` asks for it.

    Raises:
        TaskFileError: an entry the loader could not check alone is rejected by the
            robot, the constraint, the scene, the solver or the loop (unknown body,
            bad option, a stalled joint that does not exist...).
        InvalidInputError: ``duration`` is not > 0 and finite (the task file's rule).
    """
    if duration is not None and (problem := duration_problem(duration)) is not None:
        raise InvalidInputError(f"duration: {problem}")
    name = task.solver if solver is None else solver
    faults = task.faults if faults is None else faults
    try:
        robot = load_robot(task.robot, limits=task.limit_profile)
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: robot.name: {_one_line(exc)}") from exc
    q0 = start_posture(task, robot)
    try:
        controller = faults.controller_robot(robot)
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: faults: {_one_line(exc)}") from exc
    try:
        axes = parse_axes(task.axes)
        # the material point F_r places the opening at t = 0; "opening" then slides
        constraint = InsertionConstraint(robot, task.body, task.point, axes)
        scene = build_scene(robot, q0, constraint, task.conveyor)
        if task.kind == "opening":
            constraint = OpeningConstraint(
                controller,
                task.body,
                centre=scene.opening_centre,
                axes=axes,  # type: ignore[arg-type]  # OpeningConstraint checks set(axes)
            )
        elif controller is not robot:
            constraint = InsertionConstraint(controller, task.body, task.point, axes)
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: insertion: {_one_line(exc)}") from exc
    options = {**task.options_for(name), **(solver_options or {})}
    if task.secondary and "secondary" not in options:
        options["secondary"] = _objectives(task, controller, constraint, q0)
    try:
        solver_obj = make_solver(name, controller, constraint, **options)
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: solver: {_one_line(exc)}") from exc
    sim = task.sim if sim is None else sim
    options_sim = sim if mode is None else dataclasses.replace(sim, mode=mode)
    chosen = _supervisor_options(task, supervisor)
    clearance = _clearance_model(task, robot, controller, constraint, scene, q0, chosen)
    watched = clearance if chosen is not None and chosen.min_clearance is not None else None
    try:
        disturbances = faults.disturbances(controller, scene.plate_axes)
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: faults: {_one_line(exc)}") from exc
    sensed = task.sensing.enabled if sensing is None else bool(sensing)
    parts: tuple[Any, ...] = (None, None, None)
    if sensed:
        if thresholds is None and options_sim.mode == "physics":  # (else sensing_parts says)
            thresholds = task_thresholds(task, name)
        parts = sensing_parts(
            task, controller, constraint, scene, clearance, thresholds, options_sim.mode
        )
    described = ", ".join(
        x for x in (describe_sim(sim.noise, sim.delay, sim.lag), faults.describe()) if x
    )
    try:
        return ClosedLoop(
            controller,
            scene,
            solver_obj,
            task.trajectory,
            PoseLaw(task.kp, task.ko),
            rate=task.rate if faults.rate is None else faults.rate,
            planned_rate=task.rate,
            duration=task.duration if duration is None else duration,
            options=options_sim,
            disturbances=disturbances,
            q0=q0,
            task=task.name,
            supervisor=None if chosen is None else Supervisor(chosen, clearance=watched),
            faults=described,
            clearance=clearance,
            sensing=parts[0],
            sensors=parts[1],
            reaction=parts[2],
        )
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: {_one_line(exc)}") from exc


def _clearance_model(
    task: Task,
    robot: Robot,
    controller: Robot,
    constraint: InsertionConstraint,
    scene: Scene,
    q0: np.ndarray,
    supervisor: SupervisorOptions | None,
) -> Clearance | None:
    """The controller's clearance model, after checking on the true robot and the scene's
    plate that the arm starts clear of the rim (TaskFileError otherwise)."""
    needed = task.clearance_bodies is not None or (
        supervisor is not None and supervisor.min_clearance is not None
    )
    geometry = task.conveyor.opening
    try:
        bodies = task.clearance_bodies or default_bodies(robot, task.body)
        plate = (scene.opening_centre, scene.plate_axes)
        true = Clearance(robot, geometry, bodies=bodies, plate=plate)
        model = Clearance(controller, geometry, constraint, bodies=bodies)
    except CjikError as exc:
        if not needed:
            return None  # no model: the log's model_clearance stays NaN
        raise TaskFileError(f"{task.path}: clearance: {_one_line(exc)}") from exc
    start = true.closest(q0)
    if start.distance < 0.0:
        raise TaskFileError(
            f"{task.path}: scene.opening_radius: the arm starts in the plate: {geometry.inradius:g} m "
            f"leaves {start.describe()} at the start posture (the link's radius is "
            f"{dict((c.name, c.radius) for c in true.capsules)[start.geom]:g} m)"
        )
    return model


def _objectives(
    task: Task, robot: Robot, constraint: InsertionConstraint, q0: np.ndarray
) -> list[Objective]:
    """The [solver.secondary] objectives (cjik.control.objectives) for this robot and constraint."""
    made: list[Objective] = []
    for name, gain in task.secondary:
        if name == "joint_limits":
            made.append(JointLimitAvoidance(gain))
        elif name == "posture":
            made.append(PreferredPosture(q0, gain))
        else:  # manipulability of J_r
            made.append(Manipulability(lambda q: constrained_jacobian(robot, constraint, q), gain))
    return made


def _supervisor_options(
    task: Task, supervisor: SupervisorOptions | bool | None
) -> SupervisorOptions | None:
    """The supervisor's options for :func:`build_loop`'s ``supervisor`` argument."""
    if supervisor is None:
        return task.supervisor
    if supervisor is True:
        return task.supervisor or SupervisorOptions()
    return supervisor or None


def calibrate_task(
    task: Task,
    solver: str | None = None,
    *,
    duration: float | None = None,
    rate: float | None = None,
) -> tuple[Thresholds, dict[str, Any]]:
    """The contact thresholds of ``task`` from its contact-free run;
    (thresholds, what they were calibrated on: task, solver, duration, noise, seed, gain,
    margin, release, rms of the residual per joint, and dt: the observer's sample period).

    Thresholds are per sample rate: the observer's discrete gain and the residual's noise
    depend on dt. ``rate`` [Hz] (default: the physics rate, 1 kHz) calibrates for torque
    samples at that rate, as a robot publishing joint states at it gives them: every
    (physics rate / rate)-th physics step's reading (a whole number of steps), the torque
    of that step — what ``cjik sim-robot`` publishes at ``--state-rate``.

    The task runs as it is planned — its trajectory, its sensor noise, no faults, no
    supervisor, no contact — with the torque sensors on another noise seed than the runs
    it guards (seed + 1); the observer's residual over the run (its first 5 / K_O left out:
    the start transient) gives each joint's offset, peak and thresholds
    (:func:`cjik.sensing.calibrate`). The controller's model is the nominal one: a robot is
    calibrated before its faults arise.

    Raises:
        InvalidInputError: the run is not in physics mode, or it touched the structure
            (a calibration run must be free of contact).
    """
    if task.sim.mode != "physics":
        raise InvalidInputError("contact calibration needs the physics mode (torques)")
    options = task.sensing
    sensors_options = task.sensors
    loop = build_loop(task, solver, duration=duration, faults=Faults(), supervisor=False,
                      sensing=False)  # fmt: skip
    log = TorqueLog(sensors_options.sensors(loop.scene.model, seed=sensors_options.seed + 1),
                    robot_dofs=loop.robot.nv, external=False)  # fmt: skip
    loop.disturbances.append(log)
    run = loop.run()
    if int(np.sum(run.contact_steps)) > 0:
        raise InvalidInputError(
            f"{task.name}: the calibration run touches the structure at "
            f"t = {float(run.t[int(np.argmax(run.contact_steps > 0))]):.3f} s: it must be "
            "contact-free"
        )
    rec = log.record()
    every = _every(loop.timestep, rate)
    dt = every * loop.timestep
    q, qdot, tau = rec.q[::every], rec.qdot[::every], rec.tau[::every]
    observer = MomentumObserver(loop.robot, options.gain, dt, rule=options.rule)
    observer.reset(q[0], qdot[0])
    r = np.array([observer.update(q[k], qdot[k], tau[k]) for k in range(1, len(q))])
    skip = settle_samples(options.gain, dt)
    thresholds = calibrate(r, options.margin, release=options.release, skip=skip,
                           floor=options.floor)  # fmt: skip
    centred = r[skip:] - thresholds.offset
    about = dict(
        task=task.name, solver=loop.solver.name, duration=float(run.t[-1]),
        joints=list(observer.joints), torque_noise=_listed(sensors_options.torque_noise),
        seed=sensors_options.seed + 1, gain=options.gain, margin=options.margin,
        release=options.release, rms=np.sqrt(np.mean(centred**2, axis=0)).tolist(), dt=dt,
    )  # fmt: skip
    return thresholds, about


def _every(timestep: float, rate: float | None) -> int:
    """How many physics steps of ``timestep`` [s] a sample at ``rate`` [Hz] spans (None:
    1); InvalidInputError when it is not a whole number >= 1."""
    if rate is None:
        return 1
    rate = as_positive(rate, "calibration rate")
    every = round(1.0 / (rate * timestep))
    if every < 1 or abs(every * timestep * rate - 1.0) > 1e-6:
        raise InvalidInputError(
            f"a calibration rate of {rate:g} Hz is not a whole number of physics steps of "
            f"{timestep:g} s"
        )
    return every


def _listed(value: float | tuple[float, ...]) -> float | list[float]:
    return list(value) if isinstance(value, tuple) else float(value)


def task_thresholds(task: Task, solver: str | None = None) -> Thresholds:
    """The thresholds ``[sensing] thresholds`` names, or those of :func:`calibrate_task`."""
    if task.sensing.thresholds is None:
        return calibrate_task(task, solver)[0]
    try:
        return load_thresholds(task.sensing.thresholds)[0]
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: sensing.thresholds: {exc}") from exc
