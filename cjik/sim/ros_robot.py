r"""The simulated conveyor scene as a robot on the ROS 2 wire (Cyclone DDS, no ROS install).

:class:`SimRobot` stands where the real robot's ros2_control stack would:

- out ``/joint_states`` (sensor_msgs/JointState, sensor-data QoS) at ``state_rate`` (100 Hz):
  the robot's joint names (the flipper as its slide joint ``flipper_height``), positions,
  velocities, stamped with the wall clock (ROS time);
- in ``/joint_trajectory_controller/joint_trajectory`` (trajectory_msgs/JointTrajectory): the
  first point's velocities θ̇ (by joint name; every robot joint must be named) go to the drives
  exactly as :meth:`cjik.sim.loop.ClosedLoop._advance` does it in physics mode: every physics
  step q_ref += θ̇ δt, ctrl_pos = q_ref, ctrl_vel = θ̇ (a position servo on the integrated
  command with velocity feed-forward), θ̇ clipped to the robot's velocity limits. The
  point's positions (q + θ̇T from the bridge) are checked to be finite when given but not
  tracked. A command with an unknown or missing joint or a non-finite value is rejected
  (counted, the last command stays).
- the robot-side watchdog: no command for ``hold_after`` (0.1 s) → θ̇ = 0, the servos hold
  q_ref (the position reached).

Physics runs at the MJCF's timestep (1 ms) in simulated time paced to the wall clock: the
loop steps MuJoCo until the simulated time has caught up with the wall clock, then sleeps.
Commands are taken every physics step.

At the end :meth:`SimRobot.run` returns its metrics (:meth:`SimRobot.metrics`): the largest
axis distance over the run (the constraint engaged at the start posture with the opening at
the scene's ``opening_centre``), the physics steps in robot–structure contact (the scene's
ContactMonitor, as ClosedLoop counts them), the wall-clock times (``time.time()``, seconds
since the epoch, comparable across processes on this host) of the last arm motion
(max |q̇| > ``motion_threshold``), of the last command received and of the last change of the
servo reference, the final q and the q where the watchdog last held.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError, ModelError
from cjik.model.robot import Robot
from cjik.ros import messages as m
from cjik.ros.messages import DEFAULT_QOS, SENSOR_QOS, to_time
from cjik.ros.transport import Participant
from cjik.sim.scene import Scene

__all__ = ["COMMAND_TOPIC", "STATE_TOPIC", "SimRobot"]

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


class SimRobot:
    """The MuJoCo scene published as a robot on DDS (module docstring).

    Args:
        robot, scene, constraint, q0: as :func:`cjik.experiments.build.build_loop` gives them
            (``loop.robot``, ``loop.scene``, ``loop.constraint``, ``loop.q0``).
        participant: the DDS participant.
        state_rate: joint-state rate [Hz] (a whole number of physics steps per state).
        hold_after: the watchdog [s]: no command for this long → hold position.
        motion_threshold: |q̇| above this [rad/s or m/s] counts as motion.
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
        command_topic: str = COMMAND_TOPIC,
    ) -> None:
        self.robot, self.scene, self.constraint = robot, scene, constraint
        self.q0 = robot.check_q(q0, "q0")
        self.model = scene.model
        self.timestep = float(self.model.opt.timestep)
        every = round(1.0 / (float(state_rate) * self.timestep))
        if every < 1:
            raise InvalidInputError(f"state_rate {state_rate:g} Hz exceeds the physics rate")
        self.state_every = every
        self.hold_after = float(hold_after)
        self.motion_threshold = float(motion_threshold)
        self._pos_act, self._vel_act = servos(robot, self.model)
        self._index = {name: i for i, name in enumerate(robot.joint_names)}
        self._states = participant.publisher(state_topic, m.JointState, SENSOR_QOS)
        self._commands = participant.subscriber(command_topic, m.JointTrajectory, DEFAULT_QOS)
        self.data = mujoco.MjData(self.model)
        self._reset()

    def _reset(self) -> None:
        data, idx = self.data, self.scene.qpos_index
        mujoco.mj_resetData(self.model, data)
        data.qpos[idx] = self.q0
        mujoco.mj_forward(self.model, data)
        self.q_ref = self.q0.copy()
        self.qdot_cmd = np.zeros(self.robot.nv)
        self.constraint.reset()
        self.constraint.engage(self.q0, opening=np.array(self.scene.opening_centre))
        self.steps = 0
        self.contact_steps = 0
        self.max_axis_distance = self.constraint.axis_distance(self.q0)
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
        self.start_time = math.nan
        self.end_time = math.nan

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
        unknown = [n for n in names if n not in self._index]
        missing = [n for n in self._index if n not in names]
        if unknown or missing:
            raise InvalidInputError(f"joint names: unknown {unknown}, missing {missing}")
        qdot = np.zeros(self.robot.nv)
        for k, name in enumerate(names):
            qdot[self._index[name]] = point.velocities[k]
        values = [*point.velocities, *point.positions]
        if not all(math.isfinite(v) for v in values):
            raise InvalidInputError("a command with a value that is not finite")
        limits = np.asarray(self.robot.velocity_limits, dtype=float)
        return np.clip(qdot, -limits, limits)

    def _take_commands(self, wall: float) -> None:
        for msg in self._commands.take(_TAKE_LIMIT):
            self.commands_received += 1
            try:
                qdot = self._command_of(msg)
            except InvalidInputError as exc:
                self.commands_rejected += 1
                if len(self.rejections) < 10:
                    self.rejections.append(str(exc))
                continue
            self.qdot_cmd = qdot
            self.last_command_time = wall
            if np.any(qdot):
                self.last_moving_command_time = wall
            if math.isnan(self.first_command_time):
                self.first_command_time = wall

    # -- output -----------------------------------------------------------------------------
    def publish_state(self, wall: float) -> None:
        """Publish the current joint positions and velocities, stamped ``wall`` [s]."""
        idx = self.scene.qpos_index
        msg = m.JointState(
            header=m.Header(stamp=to_time(wall), frame_id=""),
            name=list(self.robot.joint_names),
            position=[float(x) for x in self.data.qpos[idx]],
            velocity=[float(x) for x in self.data.qvel[idx]],
            effort=[],
        )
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
        if np.any(self.qdot_cmd):
            self.q_ref += self.qdot_cmd * self.timestep
            self.last_reference_change_time = wall
        data.ctrl[self._pos_act] = self.q_ref
        data.ctrl[self._vel_act] = self.qdot_cmd
        mujoco.mj_step(self.model, data)
        self.steps += 1
        if self._monitor.count(data) > 0:
            self.contact_steps += 1
        idx = self.scene.qpos_index
        if float(np.max(np.abs(data.qvel[idx]))) > self.motion_threshold:
            self.last_motion_time = wall
        distance = self.constraint.axis_distance(data.qpos[idx])
        if not distance <= self.max_axis_distance:
            self.max_axis_distance = distance if math.isfinite(distance) else math.inf
        if self.steps % self.state_every == 0:
            self.publish_state(wall)

    # -- the process loop -------------------------------------------------------------------
    def run(self, duration: float, stop: threading.Event | None = None) -> dict[str, Any]:
        """Step the scene, paced to the wall clock, for ``duration`` [s] of simulated time (or
        until ``stop``); returns :meth:`metrics`."""
        stop = threading.Event() if stop is None else stop
        self._reset()
        self._monitor = self.scene.monitor
        dt = self.timestep
        total = int(math.floor(float(duration) / dt + 1e-9))
        start = time.monotonic()
        epoch = time.time() - start  # wall = epoch + monotonic (steady, in time.time()'s origin)
        self.start_time = epoch + start
        self.publish_state(self.start_time)
        while self.steps < total and not stop.is_set():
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
            "joint_names": list(self.robot.joint_names),
            "q0": [float(x) for x in self.q0],
            "q": [float(x) for x in q],
            "q_hold": None if self.q_hold is None else [float(x) for x in self.q_hold],
            "opening_centre": [float(x) for x in self.scene.opening_centre],
        }
