r"""The simulated conveyor scene as a robot on the ROS 2 wire (Cyclone DDS, no ROS install).

:class:`SimRobot` stands where the real robot's ros2_control stack would:

- out ``/joint_states`` (sensor_msgs/JointState, sensor-data QoS) at ``state_rate`` (100 Hz):
  the robot's joint names, positions, velocities and efforts, stamped with the wall clock
  (ROS time). ``effort`` has one value per name: each arm joint's measured torque [N·m], as
  ros2_kortex reports the Gen3's (the actuator's torque sensor, gravity included), read by
  :class:`cjik.sim.torques.TorqueSensors` after the physics step that ends at the state
  (with ``torque_noise`` σ [N·m], seeded by ``torque_seed``); NaN for every joint without
  a sensor (the flipper joints, or ``flipper_height``, and any other platform joint). The
  flipper is published as ROSI's real robot reports it: four revolute joints
  (``flipper_joints``, default :data:`FLIPPER_JOINTS` = ``flipper_front_left``,
  ``flipper_front_right``, ``flipper_rear_left``, ``flipper_rear_right``, in place of the
  slide joint; the bridge's default too, :data:`cjik.ros.bridge.FLIPPER_JOINTS`), each at
  α = arccos(h / l_f) with α̇ = −ḣ / (l_f sin α) — the model's height h and ḣ through
  :func:`cjik.ros.bridge.flipper_command` (h clipped to [0, l_f], sin α kept
  ≥ ``FLIPPER_MIN_SIN`` and α̇ clipped to the flipper speed limit: the guard near α = 0).
  With ``flipper_joints=()`` the slide joint ``flipper_height`` is published as it is;
- in ``/joint_trajectory_controller/joint_trajectory`` (trajectory_msgs/JointTrajectory): the
  first point's velocities θ̇ (by joint name; every published joint must be named: with
  flipper joints, the four flippers and not ``flipper_height``) go to the drives
  exactly as :meth:`cjik.sim.loop.ClosedLoop._advance` does it in physics mode: every physics
  step q_ref += θ̇ δt, ctrl_pos = q_ref, ctrl_vel = θ̇ (a position servo on the integrated
  command with velocity feed-forward), θ̇ clipped to the robot's velocity limits. The
  point's positions (q + θ̇T from the bridge) are checked to be finite when given but not
  tracked. The four flipper commands become the height's: their mean angle is mapped back
  to h (:func:`cjik.ros.bridge.flipper_height`; a mean outside [0°, 90°] is rejected) and
  their mean speed ᾱ̇ to ḣ = −l_f sin α ᾱ̇ at the flippers' measured angle α (eq. 5; the
  drives move the four in sync). A command with an unknown or missing joint or a non-finite
  value is rejected (counted, the last command stays).
- or, with ``command_type="position"`` / ``"velocity"`` (the bridge's ``command_type``), in
  ``/forward_position_controller/commands`` / ``/forward_velocity_controller/commands``
  (std_msgs/Float64MultiArray, as ros2_control's forward command controllers take them):
  one value per joint on the wire, in :attr:`SimRobot.wire_names` order (the bridge's
  ``ros_joint_names``; the layout is not read, as those controllers do not read it).
  *Velocities* θ̇ go to the servos as a trajectory's do (q_ref += θ̇ δt, velocity
  feed-forward θ̇, θ̇ clipped to the velocity limits), q_ref starting from the measured
  position when the first command arrives. *Positions* are setpoints the drives
  interpolate to: from where q_ref is, q_ref ramps to the latest setpoint in the smoothed
  interval between setpoints (the ramp's speed, at most the velocity limits, fed forward to
  the velocity servos), then stays there until the next one.
  Flipper angles: their mean angle is the height's setpoint, their mean speed the height's
  speed (as above). A command of the wrong length, with a value that is not finite, a
  flipper angle outside [0°, 90°] or (positions) a joint outside its range is rejected
  (counted, the last command stays);
- the robot-side watchdog: no command for ``hold_after`` (0.1 s) → θ̇ = 0 (positions: the ramp
  stops where q_ref is), the servos hold q_ref (the position reached).

An opening that is not where the bridge believes it is: ``opening_error`` (u, v) [m] moves
the scene's plate by that much along its own axes (on a copy of the scene's model) from where
the scene places it, on the link axis at q0 — the bridge, which engages its constraint at
the first joint state with the opening where the link is, then holds the link that far off
the real centre, and an operator's push can bring the arm onto the rim.

Physics runs at the MJCF's timestep (1 ms) in simulated time paced to the wall clock: the
loop steps MuJoCo until the simulated time has caught up with the wall clock, then sleeps.
Commands are taken every physics step.

At the end :meth:`SimRobot.run` returns its metrics (:meth:`SimRobot.metrics`): the largest
axis distance over the run (the constraint engaged at the start posture with the opening at
the scene's ``opening_centre``), the physics steps in robot–structure contact (the scene's
ContactMonitor, as ClosedLoop counts them), the wall-clock times (``time.time()``, seconds
since the epoch, comparable across processes on this host) of the last arm motion
(max |q̇| > ``motion_threshold``), of the last command received and of the last change of the
servo reference, the final q and the q where the watchdog last held, and (with flipper
joints) the smallest and largest flipper angle published.
"""

from __future__ import annotations

import copy
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt
from cyclonedds.core import Qos

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import FlipperRangeError, InvalidInputError, ModelError
from cjik.model.robot import FLIPPER_JOINT, Robot
from cjik.ros import messages as m
from cjik.ros.bridge import (
    COMMAND_TOPICS,
    COMMAND_TYPES,
    FLIPPER_JOINTS,
    flipper_command,
    flipper_height,
)
from cjik.ros.messages import DEFAULT_QOS, SENSOR_QOS, to_time
from cjik.ros.transport import Participant
from cjik.sim.scene import PLATE_BODY, Scene
from cjik.sim.torques import TorqueSensors
from cjik.validation import as_vector

__all__ = ["COMMAND_TOPIC", "FLIPPER_JOINTS", "STATE_TOPIC", "SimRobot"]

STATE_TOPIC = "/joint_states"
COMMAND_TOPIC = "/joint_trajectory_controller/joint_trajectory"
_TAKE_LIMIT = 256
_CATCH_UP = 50  # at most this many physics steps between two looks at the wall clock


def servos(robot: Robot, model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """The actuator ids of each joint's position servo (``<joint>_pos``) and velocity servo
    (``<joint>_vel``), in robot.joint_names order (as ClosedLoop uses them)."""
    pos, vel = [], []
    for joint in robot.joint_names:
        for suffix, out in (("_pos", pos), ("_vel", vel)):
            aid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, joint + suffix)
            if aid < 0:
                raise ModelError(f"the scene has no actuator '{joint}{suffix}'")
            out.append(aid)
    return np.array(pos), np.array(vel)


def _moved_plate(
    scene: Scene, opening_error: npt.ArrayLike | None
) -> tuple[mujoco.MjModel, np.ndarray]:
    """(the model, the real opening's centre) with the plate moved by ``opening_error``
    (u, v) [m] along its axes: a copy of the scene's model (the scene's stays as it is);
    the scene's own model and centre for none."""
    centre = np.array(scene.opening_centre, dtype=float)
    if opening_error is None:
        return scene.model, centre
    offset = np.asarray(scene.plate_axes)[:, :2] @ as_vector(opening_error, 2, "opening_error")
    if not np.any(offset):
        return scene.model, centre
    model = copy.deepcopy(scene.model)
    plate = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PLATE_BODY)
    if plate < 0:
        raise ModelError(f"the scene has no body {PLATE_BODY!r} to move (opening_error)")
    model.body_pos[plate] += offset  # (its parent, the structure, sits at the world origin)
    return model, centre + offset


class SimRobot:
    """The MuJoCo scene published as a robot on DDS (module docstring).

    Args:
        robot, scene, constraint, q0: as :func:`cjik.experiments.build.build_loop` gives them
            (``loop.robot``, ``loop.scene``, ``loop.constraint``, ``loop.q0``).
        participant: the DDS participant.
        state_rate: joint-state rate [Hz] (a whole number of physics steps per state).
        hold_after: the watchdog [s]: no command for this long → hold position.
        motion_threshold: |q̇| above this [rad/s or m/s] counts as motion.
        flipper_joints: the four flipper joint names published in place of
            ``flipper_height`` (module docstring), or () to publish ``flipper_height``.
        command_type: ``"trajectory"``, ``"position"`` or ``"velocity"``, as the bridge's.
        command_topic: the command topic; None: the default of ``command_type``
            (:data:`cjik.ros.bridge.COMMAND_TOPICS`).
        joint_names: robot joint name → name on the wire, for joints named differently
            (the bridge's ``joint_names``).
        state_qos, command_qos: the QoS of the two topics (ROS's sensor-data and default).
        torque_noise: the torque sensors' white noise σ [N·m] (≥ 0) on the published effort.
        torque_seed: the seed of that noise (restarted by every :meth:`run`).
        opening_error: the real opening's offset (u, v) [m] in the plate's axes from the
            scene's (module docstring); None or zeros: none.

    Attributes:
        sensors: the :class:`cjik.sim.torques.TorqueSensors` of the arm joints.
        effort: the effort last published, wire order [N·m] (NaN: no sensor).
        opening_centre: the real opening's centre (world [m]): the scene's, moved by
            ``opening_error``.
    """

    def __init__(
        self,
        robot: Robot,
        scene: Scene,
        constraint: InsertionConstraint,
        q0: npt.ArrayLike,
        participant: Participant,
        *,
        state_rate: float = 100.0,
        hold_after: float = 0.1,
        motion_threshold: float = 1e-4,
        state_topic: str = STATE_TOPIC,
        command_topic: str | None = None,
        flipper_joints: tuple[str, ...] | list[str] = FLIPPER_JOINTS,
        command_type: str = "trajectory",
        joint_names: Mapping[str, str] | None = None,
        state_qos: Qos = SENSOR_QOS,
        command_qos: Qos = DEFAULT_QOS,
        torque_noise: float = 0.0,
        torque_seed: int = 0,
        opening_error: npt.ArrayLike | None = None,
    ) -> None:
        if command_type not in COMMAND_TYPES:
            raise InvalidInputError(
                f"command_type must be one of {', '.join(COMMAND_TYPES)}, got {command_type!r}"
            )
        self.command_type = command_type
        self.robot, self.scene, self.constraint = robot, scene, constraint
        self.q0 = robot.check_q(q0, "q0")
        self.model, self.opening_centre = _moved_plate(scene, opening_error)
        self.timestep = float(self.model.opt.timestep)
        every = round(1.0 / (float(state_rate) * self.timestep))
        if every < 1:
            raise InvalidInputError(f"state_rate {state_rate:g} Hz exceeds the physics rate")
        self.state_every = every
        self.hold_after = float(hold_after)
        self.motion_threshold = float(motion_threshold)
        self._pos_act, self._vel_act = servos(robot, self.model)
        flippers = tuple(flipper_joints)
        if flippers:
            if robot.flipper is None or robot.flipper_index is None:
                raise InvalidInputError(
                    f"flipper joints given but {robot.name} has no {FLIPPER_JOINT} joint"
                )
            others = [n for n in robot.joint_names if n != FLIPPER_JOINT]
            if (
                len(flippers) != 4
                or len(set(flippers)) != 4
                or not all(isinstance(n, str) and n for n in flippers)
                or set(flippers) & set(others)
            ):
                raise InvalidInputError(
                    f"flipper joints must be 4 distinct names other than the arm's, got "
                    f"{list(flippers)}"
                )
        self.flipper_joints = flippers
        self._fi = robot.flipper_index if flippers else None
        renamed = dict(joint_names or {})
        for name in renamed:
            if name not in robot.joint_names:
                raise InvalidInputError(f"joint_names: {robot.name} has no joint {name!r}")
        self._index = {
            renamed.get(name, name): i for i, name in enumerate(robot.joint_names) if i != self._fi
        }
        names: list[str] = []
        for i, name in enumerate(robot.joint_names):
            names.extend(flippers if i == self._fi else [renamed.get(name, name)])
        if len(set(names)) != len(names):
            raise InvalidInputError(f"the joint names on the wire are not distinct: {names}")
        self.wire_names = names  #: the joint names on the wire, in robot order
        self._states = participant.publisher(state_topic, m.JointState, state_qos)
        if command_topic is None:
            command_topic = COMMAND_TOPICS[command_type]
        kind = m.JointTrajectory if command_type == "trajectory" else m.Float64MultiArray
        self._commands = participant.subscriber(command_topic, kind, command_qos)
        self._lower, self._upper = (np.asarray(x, dtype=float) for x in robot.position_limits)
        noise = float(torque_noise)
        if not (math.isfinite(noise) and noise >= 0):
            raise InvalidInputError(
                f"torque_noise must be a finite σ >= 0 N·m, got {torque_noise!r}"
            )
        self.sensors = TorqueSensors(self.model, noise=noise, seed=int(torque_seed))
        sensed = []
        for name in self.sensors.joints:
            if name not in robot.joint_names:
                raise ModelError(f"the scene's torque-sensed joint {name!r} is not {robot.name}'s")
            sensed.append(robot.joint_names.index(name))
        if any(i == self._fi for i in sensed):  # pragma: no cover - joint_<k> is never it
            raise ModelError("the flipper joint cannot carry a torque sensor")
        # wire positions of the sensed joints (the flipper, before them, spans 4 with flippers)
        wire_of = [i + (3 if self._fi is not None and i > self._fi else 0) for i in sensed]
        self._sensed_wire = np.array(wire_of, dtype=int)
        self.effort: list[float] = [math.nan] * len(names)
        self.data = mujoco.MjData(self.model)
        self._reset()

    def _reset(self) -> None:
        data, idx = self.data, self.scene.qpos_index
        mujoco.mj_resetData(self.model, data)
        data.qpos[idx] = self.q0
        data.ctrl[self._pos_act] = self.q0  # the servos at rest on q0: the first reading is g(q0)
        data.ctrl[self._vel_act] = 0.0
        mujoco.mj_forward(self.model, data)
        self.sensors.reset()
        self.q_ref = self.q0.copy()
        self.qdot_cmd = np.zeros(self.robot.nv)
        self.q_cmd: np.ndarray | None = None  # position commands: the latest setpoint
        self.command_interval = math.nan  # position commands: the smoothed interval [s]
        self.constraint.reset()
        self.constraint.engage(self.q0, opening=self.opening_centre)
        self.steps = 0
        self.contact_steps = 0
        self.max_axis_distance = self.constraint.axis_distance(self.q0)
        self.axis_distance = self.max_axis_distance  #: at the last physics step [m]
        self.states_published = 0
        self.commands_received = 0
        self.commands_rejected = 0
        self.rejections: list[str] = []
        self.holds = 0
        self.last_command_time = math.nan
        self.last_moving_command_time = math.nan
        self.q_hold: np.ndarray | None = None
        self.first_command_time = math.nan
        self.last_motion_time = math.nan
        self.last_reference_change_time = math.nan
        self.max_behind = 0.0
        self.flipper_alpha_min = math.inf
        self.flipper_alpha_max = -math.inf
        self.start_time = math.nan
        self.end_time = math.nan
        self._monitor = self.scene.monitor

    # -- commands ---------------------------------------------------------------------------
    def _command_of(self, msg: m.JointTrajectory) -> np.ndarray:
        if not msg.points:
            raise InvalidInputError("a trajectory with no point")
        point = msg.points[0]
        names = list(msg.joint_names)
        if len(point.velocities) != len(names):
            raise InvalidInputError(
                f"{len(names)} joint names but {len(point.velocities)} velocities"
            )
        if point.positions and len(point.positions) != len(names):
            raise InvalidInputError(
                f"{len(names)} joint names but {len(point.positions)} positions"
            )
        expected = set(self._index) | set(self.flipper_joints)
        unknown = [n for n in names if n not in expected]
        missing = [n for n in self.wire_names if n not in names]
        if unknown or missing or len(set(names)) != len(names):
            raise InvalidInputError(f"joint names: unknown {unknown}, missing {missing}")
        values = [*point.velocities, *point.positions]
        if not all(math.isfinite(v) for v in values):
            raise InvalidInputError("a command with a value that is not finite")
        qdot = np.zeros(self.robot.nv)
        for k, name in enumerate(names):
            if name in self._index:
                qdot[self._index[name]] = point.velocities[k]
        if self._fi is not None:
            flipper = self.robot.flipper
            assert flipper is not None
            where = [names.index(n) for n in self.flipper_joints]
            if point.positions:  # the target angles: their mean must be a height
                flipper_height(flipper, [point.positions[k] for k in where])
            qdot[self._fi] = self._flipper_rate([point.velocities[k] for k in where])
        limits = np.asarray(self.robot.velocity_limits, dtype=float)
        return np.clip(qdot, -limits, limits)

    def _flipper_rate(self, rates: list[float]) -> float:
        """ḣ of the four flippers' speeds: −l_f sin α ᾱ̇ at the measured α (eq. 5)."""
        flipper = self.robot.flipper
        assert flipper is not None and self._fi is not None
        lo, hi = flipper.height_range
        h = min(max(float(self.data.qpos[self.scene.qpos_index[self._fi]]), lo), hi)
        return -flipper.length * math.sin(flipper.alpha(h)) * sum(rates) / len(rates)

    def _array_of(self, msg: m.Float64MultiArray) -> list[float]:
        data = [float(x) for x in msg.data]
        if len(data) != len(self.wire_names):
            raise InvalidInputError(
                f"{len(data)} values for the {len(self.wire_names)} joints "
                f"({', '.join(self.wire_names)})"
            )
        if not all(math.isfinite(v) for v in data):
            raise InvalidInputError("a command with a value that is not finite")
        return data

    def _velocities_of(self, msg: m.Float64MultiArray) -> np.ndarray:
        """θ̇ (robot order, clipped to the speed limits) of a forward velocity command."""
        data = self._array_of(msg)
        qdot = np.zeros(self.robot.nv)
        for k, name in enumerate(self.wire_names):
            if name in self._index:
                qdot[self._index[name]] = data[k]
        if self._fi is not None:
            where = [self.wire_names.index(n) for n in self.flipper_joints]
            qdot[self._fi] = self._flipper_rate([data[k] for k in where])
        limits = np.asarray(self.robot.velocity_limits, dtype=float)
        return np.clip(qdot, -limits, limits)

    def _positions_of(self, msg: m.Float64MultiArray) -> np.ndarray:
        """q (robot order) of a forward position command; outside a joint's range: rejected."""
        data = self._array_of(msg)
        q = np.zeros(self.robot.nv)
        for k, name in enumerate(self.wire_names):
            if name in self._index:
                q[self._index[name]] = data[k]
        if self._fi is not None:
            assert self.robot.flipper is not None
            where = [self.wire_names.index(n) for n in self.flipper_joints]
            q[self._fi] = flipper_height(self.robot.flipper, [data[k] for k in where])
        outside = (q < self._lower) | (q > self._upper)
        if np.any(outside):
            bad = [self.robot.joint_names[i] for i in np.flatnonzero(outside)]
            raise InvalidInputError(f"a position outside the joint range: {', '.join(bad)}")
        return q

    def _take_commands(self, wall: float) -> None:
        for msg in self._commands.take(_TAKE_LIMIT):
            self.commands_received += 1
            try:
                if self.command_type == "trajectory":
                    value = self._command_of(msg)
                elif self.command_type == "velocity":
                    value = self._velocities_of(msg)
                else:
                    value = self._positions_of(msg)
            except (InvalidInputError, FlipperRangeError) as exc:
                self.commands_rejected += 1
                if len(self.rejections) < 10:
                    self.rejections.append(str(exc))
                continue
            previous = self.last_command_time
            if math.isnan(self.first_command_time):
                self.first_command_time = wall
                if self.command_type == "velocity":  # integrate from where the arm is
                    self.q_ref = self.data.qpos[self.scene.qpos_index].copy()
            self.last_command_time = wall
            if self.command_type == "position":
                value = self._ramp(value, wall - previous)
            self.qdot_cmd = value
            if self.command_type == "position":  # (a setpoint is rarely exactly q_ref)
                moving = float(np.max(np.abs(value))) > self.motion_threshold
            else:
                moving = bool(np.any(value))
            if moving:
                self.last_moving_command_time = wall

    def _ramp(self, q_cmd: np.ndarray, interval: float) -> np.ndarray:
        """A position setpoint → the speed of the reference's ramp to it (the drives
        interpolate: the reference moves from where it is to ``q_cmd`` in the smoothed
        interval between setpoints, at most at the speed limits)."""
        if math.isfinite(interval):
            interval = min(max(interval, self.timestep), self.hold_after)
            old = self.command_interval
            self.command_interval = interval if math.isnan(old) else 0.7 * old + 0.3 * interval
        span = self.command_interval if math.isfinite(self.command_interval) else self.hold_after
        self.q_cmd = q_cmd
        limits = np.asarray(self.robot.velocity_limits, dtype=float)
        return np.clip((q_cmd - self.q_ref) / span, -limits, limits)

    # -- output -----------------------------------------------------------------------------
    def read_effort(self) -> list[float]:
        """The effort of the current state, wire order [N·m]: the torque sensors' reading of
        the last physics step (with their noise) on the arm joints, NaN on the others."""
        effort = np.full(len(self.wire_names), math.nan)
        effort[self._sensed_wire] = self.sensors.read(self.data)
        return [float(x) for x in effort]

    def publish_state(self, wall: float) -> None:
        """Publish the current joint positions, velocities and efforts (module docstring),
        stamped ``wall`` [s]."""
        idx = self.scene.qpos_index
        positions = [float(x) for x in self.data.qpos[idx]]
        velocities = [float(x) for x in self.data.qvel[idx]]
        if self._fi is not None:
            assert self.robot.flipper is not None
            fi = self._fi
            alpha, rate = flipper_command(self.robot.flipper, positions[fi], velocities[fi])
            self.flipper_alpha_min = min(self.flipper_alpha_min, alpha)
            self.flipper_alpha_max = max(self.flipper_alpha_max, alpha)
            positions[fi : fi + 1] = [alpha] * 4
            velocities[fi : fi + 1] = [rate] * 4
        msg = m.JointState(
            header=m.Header(stamp=to_time(wall), frame_id=""),
            name=list(self.wire_names),
            position=positions,
            velocity=velocities,
            effort=self.read_effort(),
        )
        self.effort = list(msg.effort)
        self._states.write(msg)
        self.states_published += 1

    # -- one physics step -------------------------------------------------------------------
    def step(self, wall: float) -> None:
        """Take the commands, apply the watchdog, one physics step, bookkeeping."""
        self._take_commands(wall)
        held = not (wall - self.last_command_time <= self.hold_after)  # also: no command yet
        if held and np.any(self.qdot_cmd):
            self.qdot_cmd = np.zeros(self.robot.nv)
            self.holds += 1
            self.q_hold = self.data.qpos[self.scene.qpos_index].copy()
        data = self.data
        speed = self.qdot_cmd
        if np.any(self.qdot_cmd):
            step = self.qdot_cmd * self.timestep
            if self.q_cmd is not None:  # a position ramp ends at its setpoint
                left = self.q_cmd - self.q_ref
                done = np.abs(left) <= np.abs(step)
                step = np.where(done, left, step)
                speed = step / self.timestep  # the reference's speed over this step
                self.qdot_cmd = np.where(done, 0.0, self.qdot_cmd)
            self.q_ref += step
            self.last_reference_change_time = wall
        data.ctrl[self._pos_act] = self.q_ref
        data.ctrl[self._vel_act] = speed
        mujoco.mj_step(self.model, data)
        self.steps += 1
        if self._monitor.count(data) > 0:
            self.contact_steps += 1
        idx = self.scene.qpos_index
        if float(np.max(np.abs(data.qvel[idx]))) > self.motion_threshold:
            self.last_motion_time = wall
        distance = self.constraint.axis_distance(data.qpos[idx])
        self.axis_distance = distance
        if not distance <= self.max_axis_distance:
            self.max_axis_distance = distance if math.isfinite(distance) else math.inf
        if self.steps % self.state_every == 0:
            self.publish_state(wall)

    # -- the process loop -------------------------------------------------------------------
    def run(
        self,
        duration: float,
        stop: threading.Event | None = None,
        report: Callable[[SimRobot], None] | None = None,
        report_every: float = 1.0,
    ) -> dict[str, Any]:
        """Step the scene, paced to the wall clock, for ``duration`` [s] of simulated time (or
        until ``stop``); ``report(self)`` is called every ``report_every`` [s] of simulated
        time (a status line). Returns :meth:`metrics`."""
        stop = threading.Event() if stop is None else stop
        self._reset()
        dt = self.timestep
        total = int(math.floor(float(duration) / dt + 1e-9))
        start = time.monotonic()
        epoch = time.time() - start  # wall = epoch + monotonic (steady, in time.time()'s origin)
        self.start_time = epoch + start
        self.publish_state(self.start_time)
        every = max(1, round(float(report_every) / dt))
        next_report = every
        while self.steps < total and not stop.is_set():
            if report is not None and self.steps >= next_report:
                report(self)
                next_report += every
            now = time.monotonic()
            due = min(total, int((now - start) / dt) + 1)  # the steps the wall clock allows
            if due <= self.steps:
                stop.wait(start + self.steps * dt - now)
                continue
            self.max_behind = max(self.max_behind, (due - self.steps) * dt)
            for _ in range(min(due - self.steps, _CATCH_UP)):
                self.step(epoch + time.monotonic())
        self.end_time = epoch + time.monotonic()
        return self.metrics()

    def metrics(self) -> dict[str, Any]:
        """The run's numbers (module docstring); times are wall clock [s since the epoch]."""
        q = self.data.qpos[self.scene.qpos_index]
        return {
            "max_axis_distance": float(self.max_axis_distance),
            "contact_steps": int(self.contact_steps),
            "last_motion_time": float(self.last_motion_time),
            "last_command_time": float(self.last_command_time),
            "first_command_time": float(self.first_command_time),
            "last_moving_command_time": float(self.last_moving_command_time),
            "last_reference_change_time": float(self.last_reference_change_time),
            "start_time": float(self.start_time),
            "end_time": float(self.end_time),
            "physics_steps": int(self.steps),
            "timestep": self.timestep,
            "max_behind": float(self.max_behind),
            "states_published": int(self.states_published),
            "commands_received": int(self.commands_received),
            "commands_rejected": int(self.commands_rejected),
            "rejections": list(self.rejections),
            "watchdog_holds": int(self.holds),
            "hold_after": self.hold_after,
            "command_type": self.command_type,
            "joint_names": list(self.robot.joint_names),
            "wire_joint_names": list(self.wire_names),
            "flipper_joints": list(self.flipper_joints),
            "torque_joints": list(self.sensors.joints),
            "torque_noise": float(self.sensors.noise[0]) if len(self.sensors.noise) else 0.0,
            "flipper_alpha_range": (
                [float(self.flipper_alpha_min), float(self.flipper_alpha_max)]
                if self.flipper_joints and self.states_published
                else None
            ),
            "q0": [float(x) for x in self.q0],
            "q": [float(x) for x in q],
            "q_hold": None if self.q_hold is None else [float(x) for x in self.q_hold],
            "opening_centre": [float(x) for x in self.opening_centre],
        }
