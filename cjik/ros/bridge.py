r"""The ROS 2 bridge: :class:`cjik.Teleop` on ROS 2 topics, over DDS (no ROS install needed).

Topics (ROS names; each is the DDS topic ``rt/<name>``, :func:`cjik.ros.topic_name`):

======================================================  ==========================================
in  ``/joint_states`` (sensor_msgs/JointState)          measured positions, names in any order
                                                        (extra joints ignored), sensor-data QoS
in  ``/cjik/twist`` (geometry_msgs/TwistStamped)        the operator: ``header.frame_id`` picks
                                                        the frame, ``header.stamp`` its time
in  ``/spacenav/twist`` (geometry_msgs/Twist)           a SpaceMouse (spacenav_node), world
                                                        frame, stamped on receipt
in  ``/cjik/enable`` (std_msgs/Bool)                    the deadman (released until a True)
out ``/joint_trajectory_controller/joint_trajectory``   trajectory_msgs/JointTrajectory, one point:
                                                        q + θ̇T, θ̇, time_from_start T
    (or ``/forward_position_controller/commands``,      std_msgs/Float64MultiArray of positions
    ``/forward_velocity_controller/commands``)          or velocities (``command_type``)
out ``/cjik/status`` (diagnostic_msgs/DiagnosticArray)  one DiagnosticStatus named "cjik"
======================================================  ==========================================

Frames of ``/cjik/twist``: ``"world"``, ``""``, the world frame's name in the model
(``universe``) or ``BridgeConfig.base_frame`` → world; ``"tool"`` or the end-effector frame
(``robot.ee_site``) → tool; ``"insertion"`` → insertion. An unknown frame: the command is
dropped (status WARN). A zero header stamp (publishers that leave it unset) is taken as the
time of receipt.

**Flippers.** The model's slide joint ``flipper_height`` is h = l_f cos α. ROSI reports
its four flippers as revolute joints, so by default the bridge reads and commands them:
``flipper_joints`` = :data:`FLIPPER_JOINTS` (``flipper_front_left``, ``flipper_front_right``,
``flipper_rear_left``, ``flipper_rear_right``, the names :class:`cjik.sim.ros_robot.SimRobot`
publishes by default: both ends agree without options). The four measured angles are
averaged into h, and the command gives each flipper α = arccos(h/l_f) and
α̇ = −ḣ / (l_f sin α) (sin α kept ≥ ``FLIPPER_MIN_SIN`` and α̇ clipped to the flipper's
speed limit: the guard near α = 0). With ``flipper_joints = ()`` (TOML ``[]``) the robot
reports ``flipper_height`` [m] directly (under its mapped name,
:attr:`BridgeConfig.joint_names`).

**Watchdogs.** Each :meth:`Bridge.spin_once` (time ``now``) takes every pending message and

- joint states received more than ``stale_periods`` (3) periods ago, or none yet →
  status STALE and no command (Teleop is not updated: when the states come back its
  operator command has gone stale and it halts);
- a joint state missing a joint, holding NaN/inf, outside the flipper range, or stamped
  older than the previous one → status ERROR and no motion command;
- a stale operator stream or a released deadman → :class:`cjik.Teleop`'s own halt.

**Effort.** The ``effort`` of each valid joint state is read by name (any order) into
:attr:`Bridge.torques` [N·m], one per robot joint in velocity order: the arm's torque-sensed
joints (``joint_<k>``, :func:`cjik.sensing.joints.arm_joints`; the Gen3 reports its actuator
torques, gravity included), NaN for every other joint and where the robot gave NaN (a joint
without a sensor). ROS allows ``effort`` to be empty or one value per name: an empty one
means no torques (all NaN, contact sensing off); one of another length, or with an infinite
value, is ignored (all NaN) and the positions are still used. Nothing reacts to the torques
yet: the commands and the status level are those without them. When the effort situation
changes (absent, ignored, present) the next status carries one more value, ``effort``
(``absent: contact sensing off``, ``ignored: ...`` or ``present: N arm joints``), once;
:attr:`Bridge.effort_status` keeps it.

"No command" is literal for ``"trajectory"`` and ``"position"`` (the controllers hold the
last target); with ``"velocity"`` (a forward velocity controller keeps the last speed) zero
speeds are published instead. On an exit of :meth:`Bridge.run` (its ``duration``, the
``stop`` event, SIGINT or SIGTERM) a halt — zero speeds at the current positions — is
published.

:meth:`Bridge.spin_once` is deterministic for tests (the caller passes the time);
:meth:`Bridge.run` is the process loop (wall clock, ROS time).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import (
    CjikError,
    FlipperRangeError,
    InvalidInputError,
    ModelError,
    did_you_mean,
)
from cjik.model.flippers import Flipper
from cjik.model.robot import FLIPPER_JOINT, Robot
from cjik.ros import messages as m
from cjik.ros.messages import DEFAULT_QOS, SENSOR_QOS, from_time, to_duration, to_time, topic_name
from cjik.ros.transport import Participant, Security, _domain
from cjik.sensing.joints import arm_joints
from cjik.solvers import Status
from cjik.teleop.controller import State, Teleop, TeleopStep
from cjik.teleop.reasons import why

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "COMMAND_TOPICS",
    "COMMAND_TYPES",
    "DEFAULT_TOPICS",
    "FLIPPER_JOINTS",
    "LEVELS",
    "Bridge",
    "BridgeConfig",
    "BridgeConfigError",
    "describe_status",
    "flipper_command",
    "flipper_height",
]

COMMAND_TYPES = ("trajectory", "position", "velocity")

#: the ROS topic of each role (the command topic depends on ``command_type``)
DEFAULT_TOPICS: dict[str, str] = {
    "joint_states": "/joint_states",
    "twist": "/cjik/twist",
    "spacenav": "/spacenav/twist",
    "enable": "/cjik/enable",
    "status": "/cjik/status",
}
#: the command topic of each ``command_type``: ros2_control's controllers' defaults
COMMAND_TOPICS: dict[str, str] = {
    "trajectory": "/joint_trajectory_controller/joint_trajectory",
    "position": "/forward_position_controller/commands",
    "velocity": "/forward_velocity_controller/commands",
}
_ROLES = (*DEFAULT_TOPICS, "command")
_DEFAULT_QOS_NAMES = {"joint_states": "sensor"}  # every other role: "default"
_QOS = {"default": DEFAULT_QOS, "sensor": SENSOR_QOS}

FLIPPER_JOINTS = (
    "flipper_front_left",
    "flipper_front_right",
    "flipper_rear_left",
    "flipper_rear_right",
)
"""ROSI's four flipper joints on the wire (revolute, angle α [rad]): the default of both
ends, :class:`BridgeConfig` and :class:`cjik.sim.ros_robot.SimRobot`."""
#: the name of each DiagnosticStatus level
LEVELS = {
    m.DiagnosticStatus.OK: "OK",
    m.DiagnosticStatus.WARN: "WARN",
    m.DiagnosticStatus.ERROR: "ERROR",
    m.DiagnosticStatus.STALE: "STALE",
}
FLIPPER_MIN_SIN = 1e-3  #: the guard of α̇ = −ḣ / (l_f sin α) near α = 0
_TAKE_ROUNDS = 64  # at most this many take() calls per topic and spin (bounded loops)


class BridgeConfigError(InvalidInputError):
    """A bridge configuration (TOML file or keywords) with a bad or unknown entry."""


@dataclass(frozen=True)
class BridgeConfig:
    """The bridge's configuration (module docstring); :meth:`from_toml` reads it from a file.

    Attributes:
        topics: ROS topic per role (``joint_states``, ``twist``, ``spacenav``, ``enable``,
            ``command``, ``status``); missing roles take :data:`DEFAULT_TOPICS` (the command
            topic: the ros2_control default of ``command_type``).
        qos: ``"default"`` or ``"sensor"`` per role (``joint_states``: sensor, others default).
        joint_names: robot joint name → ROS joint name, for joints named differently.
        flipper_joints: the four revolute flipper joints' names (default
            :data:`FLIPPER_JOINTS`, as ROSI and ``cjik sim-robot`` report them), or () when
            the robot reports ``flipper_height`` [m] itself.
        command_type: ``"trajectory"`` | ``"position"`` | ``"velocity"``.
        rate: control rate [Hz] (the Teleop period is 1/rate).
        domain: the DDS domain (ROS_DOMAIN_ID), None: the environment's (or 0).
        base_frame: one more ``frame_id`` that means the world frame ("" for none).
        stale_periods: joint states older than this many periods are stale.
        security: DDS Security for the participant (:class:`cjik.ros.Security`), or None.
            In TOML a ``[security]`` table: ``enclave = "DIR"`` (an SROS2 enclave) or the
            six files (``identity_certificate``, ``private_key``, ``identity_ca``,
            ``permissions_ca``, ``governance``, ``permissions``), and optionally
            ``plugins = "DIR"``; relative paths are relative to the TOML file.
    """

    topics: Mapping[str, str] = field(default_factory=dict)
    qos: Mapping[str, str] = field(default_factory=dict)
    joint_names: Mapping[str, str] = field(default_factory=dict)
    flipper_joints: tuple[str, ...] = FLIPPER_JOINTS
    command_type: str = "trajectory"
    rate: float = 40.0
    domain: int | None = None
    base_frame: str = ""
    stale_periods: float = 3.0
    security: Security | None = None

    def __post_init__(self) -> None:
        if self.command_type not in COMMAND_TYPES:
            raise BridgeConfigError(
                f"command_type must be one of {', '.join(COMMAND_TYPES)}, got "
                f"{self.command_type!r}{did_you_mean(self.command_type, COMMAND_TYPES)}"
            )
        topics = dict(DEFAULT_TOPICS, command=COMMAND_TOPICS[self.command_type])
        topics.update(_table(self.topics, "topics", _ROLES, str))
        for role, name in topics.items():
            try:
                topic_name(name)
            except InvalidInputError as exc:
                raise BridgeConfigError(f"topics.{role}: {exc}") from None
        object.__setattr__(self, "topics", topics)
        qos = {role: _DEFAULT_QOS_NAMES.get(role, "default") for role in _ROLES}
        for role, name in _table(self.qos, "qos", _ROLES, str).items():
            if name not in _QOS:
                raise BridgeConfigError(f"qos.{role} must be 'default' or 'sensor', got {name!r}")
            qos[role] = name
        object.__setattr__(self, "qos", qos)
        names = _table(self.joint_names, "joint_names", None, str)
        object.__setattr__(self, "joint_names", names)
        flippers = self.flipper_joints
        if isinstance(flippers, str) or not isinstance(flippers, (list, tuple)):
            raise BridgeConfigError(f"flipper_joints must be a list of 4 names, got {flippers!r}")
        flippers = tuple(flippers)
        if flippers and (len(flippers) != 4 or len(set(flippers)) != 4):
            raise BridgeConfigError(
                f"flipper_joints must be 4 distinct names (or none), got {list(flippers)}"
            )
        if not all(isinstance(x, str) and x for x in flippers):
            raise BridgeConfigError(f"flipper_joints must be names, got {list(flippers)}")
        object.__setattr__(self, "flipper_joints", flippers)
        rate = self.rate
        if (
            isinstance(rate, bool)
            or not isinstance(rate, (int, float))
            or not (math.isfinite(rate) and 0 < rate <= 10_000)
        ):
            raise BridgeConfigError(f"rate must be a number in (0, 10000] Hz, got {rate!r}")
        object.__setattr__(self, "rate", float(rate))
        if self.domain is not None:
            try:
                _domain(self.domain)
            except InvalidInputError as exc:
                raise BridgeConfigError(f"domain: {exc}") from None
        if not isinstance(self.base_frame, str):
            raise BridgeConfigError(f"base_frame must be a string, got {self.base_frame!r}")
        sp = self.stale_periods
        if isinstance(sp, bool) or not isinstance(sp, (int, float)) or not sp >= 1:
            raise BridgeConfigError(f"stale_periods must be a number >= 1, got {sp!r}")
        if self.security is not None and not isinstance(self.security, Security):
            raise BridgeConfigError(f"security must be a Security, got {self.security!r}")

    @property
    def period(self) -> float:
        """The control period 1/rate [s]."""
        return 1.0 / self.rate

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> BridgeConfig:
        """Read a TOML file: top-level keys are this class's fields; ``[topics]``, ``[qos]``,
        ``[joint_names]`` and ``[security]`` are tables. ``overrides`` (fields) replace the
        file's entries before the defaults are filled in (a ``command_type`` override moves
        the command topic to its default unless the file names one). Raises a one-line
        :class:`BridgeConfigError`."""
        path = Path(path)
        try:
            with path.open("rb") as f:
                doc = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise BridgeConfigError(f"{path}: not a valid TOML file: {exc}") from None
        except UnicodeDecodeError as exc:
            raise BridgeConfigError(f"{path}: not UTF-8 text ({exc.reason})") from None
        except OSError as exc:
            raise BridgeConfigError(f"{path}: cannot read: {exc.strerror}") from None
        doc.update(overrides)
        try:
            return cls.from_dict(doc, base=path.parent)
        except BridgeConfigError as exc:
            raise BridgeConfigError(f"{path}: {exc}") from None

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], base: str | Path = ".") -> BridgeConfig:
        """A config from a TOML-like table (unknown keys: BridgeConfigError); relative paths
        in ``security`` are relative to ``base``."""
        known = [f.name for f in fields(cls)]
        for key in doc:
            if key not in known:
                raise BridgeConfigError(
                    f"unknown key {key!r}{did_you_mean(key, known)}; valid: {', '.join(known)}"
                )
        doc = dict(doc)
        if "flipper_joints" in doc and isinstance(doc["flipper_joints"], list):
            doc["flipper_joints"] = tuple(doc["flipper_joints"])
        if "domain" in doc and (
            isinstance(doc["domain"], bool) or not isinstance(doc["domain"], int)
        ):
            raise BridgeConfigError(f"domain must be an integer 0..232, got {doc['domain']!r}")
        if isinstance(doc.get("security"), Mapping):
            try:
                doc["security"] = Security.from_dict(doc["security"], base)
            except InvalidInputError as exc:
                raise BridgeConfigError(str(exc)) from None
        return cls(**doc)


def _table(value: object, name: str, keys: Iterable[str] | None, kind: type) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise BridgeConfigError(f"{name} must be a table, got {value!r}")
    out = {}
    for key, item in value.items():
        if keys is not None and key not in keys:
            keys = list(keys)
            raise BridgeConfigError(
                f"unknown key {name}.{key}{did_you_mean(key, keys)}; valid: {', '.join(keys)}"
            )
        if not isinstance(item, kind) or (kind is str and not item):
            raise BridgeConfigError(f"{name}.{key} must be a non-empty string, got {item!r}")
        out[str(key)] = item
    return out


# -- the flipper mapping ------------------------------------------------------------------------
def flipper_height(flipper: Flipper, angles: Iterable[float]) -> float:
    """h = l_f cos(mean α) [m] of the four flipper angles [rad] (FlipperRangeError outside
    the angle range)."""
    alphas = [float(a) for a in angles]
    if not alphas or not all(math.isfinite(a) for a in alphas):
        raise FlipperRangeError(f"flipper angles must be finite, got {alphas}")
    return flipper.height(sum(alphas) / len(alphas))


def flipper_command(
    flipper: Flipper, height: float, height_rate: float, at: float | None = None
) -> tuple[float, float]:
    """(α, α̇) for a height target h and a height speed ḣ: α = arccos(h/l_f) (h clipped to
    the range), α̇ = −ḣ / (l_f sin α_at) at the height ``at`` (default h), with sin α kept
    ≥ :data:`FLIPPER_MIN_SIN` and α̇ clipped to the flipper's speed limit."""
    lo, hi = flipper.height_range
    alpha = flipper.alpha(min(max(float(height), lo), hi))
    a_at = alpha if at is None else flipper.alpha(min(max(float(at), lo), hi))
    s = max(math.sin(a_at), FLIPPER_MIN_SIN)
    rate = -float(height_rate) / (flipper.length * s)
    limit = flipper.speed_limit
    return alpha, min(max(rate, -limit), limit)


# -- the bridge ----------------------------------------------------------------------------------
@dataclass
class _Measured:
    q: np.ndarray
    stamp: float
    received: float


class Bridge:
    """:class:`cjik.Teleop` on ROS 2 topics (module docstring).

    Args:
        robot, constraint: as for :class:`cjik.Teleop` (the constraint is engaged at the first
            valid joint state).
        participant: the DDS :class:`cjik.ros.Participant` to publish and subscribe with.
        config: :class:`BridgeConfig`.
        teleop: a :class:`cjik.Teleop` to use (its period should be 1/rate), or None to build
            one with ``solver`` and ``teleop_options`` (TeleopOptions fields).

    Attributes:
        teleop: the controller.
        ros_joint_names: the command's joint names, in order.
        last_step: the last :class:`cjik.teleop.TeleopStep` (None before the first).
        operator_command: the last (twist, stamp, frame, deadman) given to Teleop.
        commands_published: how many commands were published.
        commanded: whether Teleop ran at least once (valid, fresh joint states came and
            a command computed from them was published).
        level, message: the last status published.
        status_values: its values (``state``, and from a Teleop step ``solver status``,
            ``axis_distance_mm``, ``sigma_min``, ``scale``; once after a change, ``effort``),
            as /cjik/status carries them.
        torques: the measured joint torques of the latest valid joint state [N·m] (nv,),
            velocity order; NaN where absent (module docstring, **Effort**).
        torque_stamp: that joint state's stamp [s] (NaN before one).
        torque_joints: the indices of the joints whose effort is read (the arm's).
        effort_status: ``""`` before a joint state, else the effort situation (module
            docstring); ``efforts_ignored`` counts the efforts ignored.
    """

    def __init__(
        self,
        robot: Robot,
        constraint: InsertionConstraint,
        participant: Participant,
        config: BridgeConfig | None = None,
        teleop: Teleop | None = None,
        solver: str = "qp",
        **teleop_options: Any,
    ) -> None:
        self.robot = robot
        self.constraint = constraint
        self.config = config = BridgeConfig() if config is None else config
        self.period = config.period
        if teleop is None:
            teleop = Teleop(robot, constraint, solver, period=self.period, **teleop_options)
        elif teleop_options:
            raise InvalidInputError("give either teleop= or Teleop options, not both")
        self.teleop = teleop
        self._flipper: Flipper | None = None
        if config.flipper_joints:
            if robot.flipper is None or robot.flipper_index is None:
                raise BridgeConfigError(
                    f"flipper_joints are configured but {robot.name} has no {FLIPPER_JOINT} joint"
                )
            self._flipper = robot.flipper
        for name in config.joint_names:
            if name not in robot.joint_names:
                raise BridgeConfigError(
                    f"joint_names.{name}: {robot.name} has no such joint"
                    f"{did_you_mean(name, robot.joint_names)}"
                )
        self._names = [config.joint_names.get(j, j) for j in robot.joint_names]
        out: list[str] = []
        for i, name in enumerate(self._names):
            if self._flipper is not None and i == robot.flipper_index:
                out.extend(config.flipper_joints)
            else:
                out.append(name)
        if len(set(out)) != len(out):
            raise BridgeConfigError(f"the ROS joint names are not distinct: {out}")
        self.ros_joint_names: tuple[str, ...] = tuple(out)
        self._world_frames = {"world", "", robot.model.frames[0].name}
        if config.base_frame:
            self._world_frames.add(config.base_frame)
        self._tool_frames = {"tool", robot.ee_site}

        topics, qos = config.topics, {r: _QOS[n] for r, n in config.qos.items()}
        dds = participant
        self._states = dds.subscriber(topics["joint_states"], m.JointState, qos["joint_states"])
        self._twists = dds.subscriber(topics["twist"], m.TwistStamped, qos["twist"])
        self._spacenav = dds.subscriber(topics["spacenav"], m.Twist, qos["spacenav"])
        self._enable = dds.subscriber(topics["enable"], m.Bool, qos["enable"])
        command_type = (
            m.JointTrajectory if config.command_type == "trajectory" else m.Float64MultiArray
        )
        self._command = dds.publisher(topics["command"], command_type, qos["command"])
        self._status = dds.publisher(topics["status"], m.DiagnosticArray, qos["status"])

        self._measured: _Measured | None = None
        self._state_stamp = -math.inf
        self._state_fault: str | None = None
        self._engaged = False
        self._enabled = False
        self._frame = "world"
        self._operator_stamp = -math.inf
        self.last_step: TeleopStep | None = None
        self.operator_command: tuple[np.ndarray, float, str, bool] | None = None
        self.level = m.DiagnosticStatus.STALE
        self.message = "no joint states yet"
        self.status_values: dict[str, str] = {"state": "stale"}
        self.commands_published = 0
        try:
            arm = arm_joints(robot)
        except ModelError:  # a robot without joint_<k>: no torque is read
            arm = ()
        self.torque_joints: tuple[int, ...] = tuple(robot.joint_names.index(n) for n in arm)
        self.torques = np.full(robot.nv, math.nan)
        self.torque_stamp = math.nan
        self.effort_status = ""
        self.efforts_ignored = 0
        self._effort_note: str | None = None  # said in the next status, once

    # -- one cycle -------------------------------------------------------------------------
    def spin_once(self, now: float) -> TeleopStep | None:
        """Take every pending message, run one Teleop update when the joint states are fresh
        and valid, publish the command and the status. Returns the step (None: no update)."""
        now = float(now)
        fault = self._read_states(now)
        warning = self._read_operator(now)
        step = None
        measured = self._measured
        if fault is not None:
            self._fault(m.DiagnosticStatus.ERROR, fault, now)
        elif measured is None:
            self._fault(m.DiagnosticStatus.STALE, "no joint states yet", now)
        elif now - measured.received > self.config.stale_periods * self.period:
            age = now - measured.received
            self._fault(m.DiagnosticStatus.STALE, f"joint states stale ({age:.3f} s old)", now)
        else:
            if not self._engaged:
                self.teleop.reset(measured.q)
                self._engaged = True
            step = self.teleop.update(measured.q, now)
            self.last_step = step
            self._publish_command(measured.q, step.q_target, step.qdot)
            level, message = _level(step)
            if warning and level == m.DiagnosticStatus.OK:
                level, message = m.DiagnosticStatus.WARN, warning
            self._publish_status(level, message, now, step)
        return step

    @property
    def commanded(self) -> bool:
        """At least one command computed by Teleop was published (not only halts)."""
        return self.last_step is not None

    def reset(self) -> None:
        """Re-engage the constraint (and re-anchor) at the next valid joint state."""
        self._engaged = False

    def halt(self) -> None:
        """Publish a halt: zero speeds at the last measured positions (velocity mode: zero
        speeds even with no measurement)."""
        q = None if self._measured is None else self._measured.q
        if q is None and self.config.command_type != "velocity":
            return
        zeros = np.zeros(self.robot.nv)
        self._publish_command(q, q, zeros)

    # -- the process loop ------------------------------------------------------------------
    def run(
        self,
        rate: float | None = None,
        duration: float | None = None,
        stop: threading.Event | None = None,
        report: Callable[[Bridge, int, float], None] | None = None,
        report_every: float = 1.0,
    ) -> int:
        """Spin at ``rate`` [Hz] (default the config's) on the wall clock until ``duration``
        [s] passed, ``stop`` is set, or SIGINT/SIGTERM (handled when called from the main
        thread); then publish a halt. ``report(bridge, cycles, elapsed)`` is called every
        ``report_every`` [s] of wall clock (a status line; its time is not the cycles').
        Returns the number of cycles."""
        rate = self.config.rate if rate is None else float(rate)
        if not (math.isfinite(rate) and rate > 0):
            raise InvalidInputError(f"rate must be > 0 Hz, got {rate!r}")
        stop = threading.Event() if stop is None else stop
        period = 1.0 / rate
        previous: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda *_: stop.set())
        cycles = 0
        try:
            start = time.monotonic()
            deadline = math.inf if duration is None else start + float(duration)
            wake = start
            next_report = start + report_every
            while not stop.is_set() and time.monotonic() < deadline:
                self.spin_once(time.time())
                cycles += 1
                if report is not None and time.monotonic() >= next_report:
                    report(self, cycles, time.monotonic() - start)
                    next_report = max(next_report + report_every, time.monotonic())
                wake += period
                pause = wake - time.monotonic()
                if pause < -period:  # fell behind: do not try to catch up
                    wake = time.monotonic()
                elif pause > 0:
                    stop.wait(min(pause, max(0.0, deadline - time.monotonic())))
        finally:
            self.halt()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return cycles

    # -- input -----------------------------------------------------------------------------
    def _read_states(self, now: float) -> str | None:
        """Take the joint states; the latest valid one becomes the measurement. A fault
        (missing joint, not finite, older stamp) holds until a valid, newer state comes.
        Returns the fault's message (None: none)."""
        for msg in _take_all(self._states):
            stamp = from_time(msg.header.stamp)
            if stamp < self._state_stamp:
                self._state_fault = (
                    f"joint states out of order (stamp {stamp:.6f} s < {self._state_stamp:.6f} s)"
                )
                continue
            self._state_stamp = stamp
            try:
                q = self._q_of(msg)
            except CjikError as exc:
                self._state_fault = str(exc)
                continue
            self._measured = _Measured(q, stamp, now)
            self._state_fault = None
            self._read_effort(msg, stamp)
        return self._state_fault

    def _read_effort(self, msg: m.JointState, stamp: float) -> None:
        """The effort of a valid joint state → :attr:`torques` (module docstring)."""
        torques = np.full(self.robot.nv, math.nan)
        effort = msg.effort
        if len(effort) == 0:
            situation = "absent: contact sensing off"
        elif len(effort) != len(msg.name):
            situation = (
                f"ignored: {len(effort)} values for {len(msg.name)} joint names (effort must be "
                "empty or one per name)"
            )
        else:
            index = {name: k for k, name in enumerate(msg.name)}
            found = [i for i in self.torque_joints if self._names[i] in index]
            values = np.array([effort[index[self._names[i]]] for i in found], dtype=float)
            if np.any(np.isinf(values)):
                bad = [self._names[i] for i, v in zip(found, values, strict=True) if np.isinf(v)]
                situation = f"ignored: effort infinite for {', '.join(bad)}"
            else:
                torques[list(found)] = values
                situation = f"present: {int(np.sum(np.isfinite(values)))} arm joints"
        if situation.startswith("ignored"):
            self.efforts_ignored += 1
        self.torques, self.torque_stamp = torques, stamp
        if situation != self.effort_status:
            self.effort_status = situation
            self._effort_note = situation

    def _q_of(self, msg: m.JointState) -> np.ndarray:
        if len(msg.position) < len(msg.name):
            raise InvalidInputError(
                f"joint state has {len(msg.name)} names but {len(msg.position)} positions"
            )
        index = {name: i for i, name in enumerate(msg.name)}
        wanted = [n for i, n in enumerate(self._names) if not self._is_flipper(i)]
        wanted += list(self.config.flipper_joints)
        missing = [n for n in wanted if n not in index]
        if missing:
            raise InvalidInputError(
                f"joint state lacks joint(s) {', '.join(missing)}{self._flipper_hint(missing)}"
            )
        q = np.empty(self.robot.nv)
        for i, name in enumerate(self._names):
            if self._is_flipper(i):
                assert self._flipper is not None
                angles = [msg.position[index[n]] for n in self.config.flipper_joints]
                q[i] = flipper_height(self._flipper, angles)
            else:
                q[i] = msg.position[index[name]]
        if not np.all(np.isfinite(q)):
            bad = [self._names[i] for i in np.flatnonzero(~np.isfinite(q))]
            raise InvalidInputError(f"joint state not finite for {', '.join(bad)}")
        return q

    def _flipper_hint(self, missing: list[str]) -> str:
        """When the missing joints are the flipper's, how the two ends must agree (the
        flipper as four angles or as its slide joint)."""
        fi = self.robot.flipper_index
        if fi is None:
            return ""
        if self.config.flipper_joints and set(missing) & set(self.config.flipper_joints):
            return (
                " (the bridge takes the flipper as four angles, flipper_joints: the robot must "
                "publish them; for a robot publishing flipper_height use --flipper-height)"
            )
        if not self.config.flipper_joints and self._names[fi] in missing:
            return (
                f" (the bridge takes the flipper as its slide joint {self._names[fi]} "
                "(--flipper-height): the robot must publish it, or give the bridge the "
                "robot's four flipper_joints)"
            )
        return ""

    def _is_flipper(self, i: int) -> bool:
        return self._flipper is not None and i == self.robot.flipper_index

    def _read_operator(self, now: float) -> str:
        """Take the enable and twist streams; give Teleop the latest twist (one command per
        cycle). Returns a warning ("" for none)."""
        warning = ""
        enables = _take_all(self._enable)
        enabled = bool(enables[-1].data) if enables else self._enabled
        latest: tuple[float, np.ndarray, str] | None = None
        for msg in _take_all(self._twists):
            frame = self._frame_of(msg.header.frame_id)
            if frame is None:
                warning = f"twist dropped: unknown frame_id {msg.header.frame_id!r}"
                continue
            stamp = from_time(msg.header.stamp)
            stamp = now if stamp == 0.0 else stamp
            if latest is None or stamp >= latest[0]:
                latest = (stamp, _vector(msg.twist), frame)
        for msg in _take_all(self._spacenav):
            if latest is None or now >= latest[0]:
                latest = (now, _vector(msg), "world")
        if not self._engaged:  # Teleop not reset yet: keep the enable state only
            self._enabled = enabled
            return warning
        if latest is not None and not np.all(np.isfinite(latest[1])):
            warning, latest = "twist dropped: not finite", None
        if latest is not None:
            stamp, twist, frame = latest
            if stamp >= self._operator_stamp:
                self.teleop.command(twist, stamp, frame, deadman=enabled)
                self._operator_stamp, self._frame = stamp, frame
                self.operator_command = (twist, stamp, frame, enabled)
            else:
                warning = warning or "twist dropped: older than the last one"
        elif self._enabled and not enabled and math.isfinite(self._operator_stamp):
            # released with no new twist: tell Teleop now (it halts)
            self.teleop.command(np.zeros(6), self._operator_stamp, self._frame, deadman=False)
        self._enabled = enabled
        return warning

    def _frame_of(self, frame_id: str) -> str | None:
        if frame_id in self._world_frames:
            return "world"
        if frame_id in self._tool_frames:
            return "tool"
        if frame_id == "insertion":
            return "insertion"
        return None

    # -- output ----------------------------------------------------------------------------
    def _fault(self, level: int, message: str, now: float) -> None:
        if self.config.command_type == "velocity":
            self._publish_command(None, None, np.zeros(self.robot.nv))
        self._publish_status(level, message, now, None)

    def _publish_command(
        self, q: np.ndarray | None, q_target: np.ndarray | None, qdot: np.ndarray
    ) -> None:
        kind = self.config.command_type
        positions: list[float] = []
        velocities: list[float] = []
        for i in range(self.robot.nv):
            if self._is_flipper(i):
                assert self._flipper is not None
                h_target = q_target[i] if q_target is not None else math.nan
                h_now = q[i] if q is not None else h_target
                if math.isfinite(h_target):
                    alpha, rate = flipper_command(self._flipper, h_target, qdot[i], at=h_now)
                else:
                    alpha, rate = math.nan, 0.0
                positions += [alpha] * 4
                velocities += [rate] * 4
            else:
                positions.append(math.nan if q_target is None else float(q_target[i]))
                velocities.append(float(qdot[i]))
        if kind == "trajectory":
            point = m.JointTrajectoryPoint(
                positions=positions,
                velocities=velocities,
                time_from_start=to_duration(self.period),
            )
            msg: Any = m.JointTrajectory(
                joint_names=list(self.ros_joint_names), points=[point]
            )  # header stamp 0: start now
        else:
            data = positions if kind == "position" else velocities
            dim = m.MultiArrayDimension("joints", len(data), len(data))
            msg = m.Float64MultiArray(layout=m.MultiArrayLayout(dim=[dim]), data=data)
        self._command.write(msg)
        self.commands_published += 1

    def _publish_status(
        self, level: int, message: str, now: float, step: TeleopStep | None
    ) -> None:
        self.level, self.message = level, message
        if step is None:
            values = [
                m.KeyValue("state", "fault" if level == m.DiagnosticStatus.ERROR else "stale")
            ]
        else:
            sigma = step.solution.sigma_min if step.solution is not None else math.nan
            values = [
                m.KeyValue("state", step.state.value),
                m.KeyValue("solver status", "" if step.status is None else step.status.value),
                m.KeyValue("axis_distance_mm", f"{1e3 * step.axis_distance:.6f}"),
                m.KeyValue("sigma_min", f"{sigma:.6g}"),
                m.KeyValue("scale", f"{step.scale:.6g}"),
                m.KeyValue("reason", why(step.limits, step.message)),
            ]
        if self._effort_note is not None:
            values.append(m.KeyValue("effort", self._effort_note))
            self._effort_note = None
        self.status_values = {v.key: v.value for v in values}
        status = m.DiagnosticStatus(
            level=level, name="cjik", message=message, hardware_id=self.robot.name, values=values
        )
        try:
            stamp = to_time(now)
        except InvalidInputError:
            stamp = m.Time()
        self._status.write(m.DiagnosticArray(header=m.Header(stamp=stamp), status=[status]))


def describe_status(level: int, message: str, values: Mapping[str, str]) -> str:
    """One line of a /cjik/status (level, message, its values): ``OK following, solver ok,
    axis distance 0.0061 mm`` or ``STALE: no joint states yet`` (no state without a Teleop
    step; the message, the reason, after a colon when it says more than the state)."""
    state = values.get("state", "?")
    name = LEVELS.get(level, str(level))
    parts = [name if state in ("stale", "fault") else f"{name} {state}"]  # (no step: no state)
    if values.get("solver status"):
        parts.append(f"solver {values['solver status']}")
    if "axis_distance_mm" in values:
        try:
            parts.append(f"axis distance {float(values['axis_distance_mm']):.4f} mm")
        except ValueError:
            parts.append(f"axis distance {values['axis_distance_mm']}")
    text = ", ".join(parts)
    return f"{text}: {message}" if message and message != state else text


def _level(step: TeleopStep) -> tuple[int, str]:
    """The diagnostic level and message of a Teleop step."""
    bad = (Status.CONSTRAINT_VIOLATED, Status.INFEASIBLE, Status.FAILED)
    if step.state is State.STOPPED or step.status in bad:
        return m.DiagnosticStatus.ERROR, step.message or "stopped"
    warn = step.state is State.HALTING or step.status in (Status.SINGULAR, Status.LIMITS_EXCEEDED)
    if warn or (step.state is State.FOLLOWING and step.scale < 1.0):
        return m.DiagnosticStatus.WARN, step.message or step.state.value
    return m.DiagnosticStatus.OK, step.message or step.state.value


def _vector(twist: m.Twist) -> np.ndarray:
    a, b = twist.linear, twist.angular
    return np.array([a.x, a.y, a.z, b.x, b.y, b.z], dtype=float)


def _take_all(subscriber: Any) -> list:
    """Every pending message of a subscriber, oldest first (bounded rounds)."""
    out: list = []
    for _ in range(_TAKE_ROUNDS):
        got = subscriber.take()
        out.extend(got)
        if len(got) < 256:
            break
    return out
