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
in  ``/cjik/reset`` (std_msgs/Bool)                     the operator's reset of a contact hold
                                                        (a True; **Contact** below)
out ``/joint_trajectory_controller/joint_trajectory``   trajectory_msgs/JointTrajectory, one point:
                                                        q + θ̇T, θ̇, time_from_start T
    (or ``/forward_position_controller/commands``,      std_msgs/Float64MultiArray of positions
    ``/forward_velocity_controller/commands``)          or velocities (``command_type``)
out ``/cjik/status`` (diagnostic_msgs/DiagnosticArray)  one DiagnosticStatus named "cjik"
out ``/cjik/contact_wrench``                            the estimated contact force, with
    (geometry_msgs/WrenchStamped)                       ``[sensing]`` (**Contact** below)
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
value, is ignored (all NaN) and the positions are still used. Without ``[sensing]`` nothing
reacts to the torques: the commands and the status level are those without them. When the
effort situation changes (absent, ignored, present) the next status carries one more value,
``effort`` (``absent: contact sensing off``, ``ignored: ...`` or ``present: N arm joints``),
once; :attr:`Bridge.effort_status` keeps it.

**Contact** (a ``[sensing]`` table, :class:`BridgeSensing`: ``enabled``, ``thresholds`` — a
``cjik calibrate-contact`` file, required —, ``state_rate``, ``gain``, ``reaction`` and its
options). The bridge's Teleop gets :class:`cjik.sensing.ContactSensing` (on the arm's
torque-sensed joints, the inserted link's radius, and the clearance model of an
``[opening]`` table, :class:`BridgeOpening`, if given) and
:class:`cjik.sensing.ContactReaction`. After the engagement, each valid joint state whose
effort has every sensed joint's torque and whose velocity has one value per name is one
:meth:`cjik.Teleop.feel` sample at its header stamp; the observer's dt is the joint states'
period, 1 / ``state_rate``. The thresholds and K_O are per rate (the observer's discrete
gain and its noise depend on dt): a thresholds file that records its ``dt`` (``cjik
calibrate-contact --rate HZ``) must match ``state_rate``, and its ``gain`` K_O. The stamps
are checked against dt (:meth:`cjik.Teleop.feel`: irregular intervals are counted, a long
gap restarts the sensing), and with sensing the joint-state reader keeps two cycles of
states (``2 state_rate / rate``, at least its QoS's depth), so that none is dropped between
two cycles. A detection starts the reaction (Teleop's state ``contact``: the link backs off
the rim along the estimated force and holds, or the opening is re-registered), and:

- ``/cjik/contact_wrench`` (geometry_msgs/WrenchStamped; frame_id ``base_frame``, else
  ``world``: the robot's base frame, the one of the operator's world-frame twists and of the
  bags' ``/tf``; header stamp the joint state's)
  carries the estimated lateral force [N] (torque zero) at each joint state while the
  detector sees the contact, and zeros once when it releases;
- ``/cjik/status`` is WARN while in contact (``contact`` state, or a detection with the
  reaction ``none``), and its values carry ``contact`` (``off`` while the states are not
  felt, ``none``, ``detected``, ``released``), with a contact ``contact_force_n``,
  ``contact_direction_deg`` (in the plate, from u towards v), ``contact_reaction`` and
  ``opening_moved_mm``; when whether the states are felt changes, one more value
  ``sensing`` once (``on: ...``, ``off: no velocity ...``, ``off: no torque for ...``).

The operator's reset after a contact: a True on ``/cjik/reset`` while Teleop holds in
``contact`` (or :meth:`Bridge.reset` from the API): Teleop follows again, the opening where
the reaction moved it (``resets`` counts them). A reset anywhere else is ignored with a
warning: a supervisor's stop is not reset from the wire. Absent effort: sensing off, said once, the bridge as without it.

"No command" is literal for ``"trajectory"`` and ``"position"`` (the controllers hold the
last target); with ``"velocity"`` (a forward velocity controller keeps the last speed) zero
speeds are published instead. On an exit of :meth:`Bridge.run` (its ``duration``, the
``stop`` event, SIGINT or SIGTERM) a halt — zero speeds at the current positions — is
published.

**The cycle.** The hot messages are decoded and encoded directly in CDR
(:mod:`cjik.ros.cdr`: the joint state's names once while they repeat, the command built once
and its numbers overwritten), the status goes out at ``status_rate`` (10 Hz) unless its level
or state changes, and :attr:`Bridge.cycle_times` keeps each part's time. The status carries
``latency_p50_ms``, ``latency_p99_ms`` and ``latency_max_ms``: from a twist's header stamp
to the write of the command computed from it, over the last second (the stamp in the clock
of ``now``: the wall clock in :meth:`Bridge.run`, so across processes on one machine).

:meth:`Bridge.spin_once` is deterministic for tests (the caller passes the time);
:meth:`Bridge.run` is the process loop (wall clock, ROS time; :attr:`Bridge.overruns`
counts cycles that started more than a period late).
"""

from __future__ import annotations

import gc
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

from cjik.constraints.clearance import Clearance, OpeningGeometry, default_bodies, link_radius
from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import (
    CjikError,
    FlipperRangeError,
    InvalidInputError,
    ModelError,
    UnknownNameError,
    did_you_mean,
)
from cjik.model.flippers import Flipper
from cjik.model.limits import check_profile
from cjik.model.robot import FLIPPER_JOINT, Robot
from cjik.ros import cdr
from cjik.ros import messages as m
from cjik.ros.messages import DEFAULT_QOS, SENSOR_QOS, from_time, topic_name, with_depth
from cjik.ros.transport import Participant, Security, _domain
from cjik.sensing.contact import ContactSensing, SensingOptions, load_thresholds
from cjik.sensing.detector import Thresholds
from cjik.sensing.joints import arm_joints
from cjik.sensing.observer import RULES
from cjik.sensing.reaction import ContactReaction, ReactionOptions
from cjik.solvers import Status
from cjik.teleop.controller import State, Teleop, TeleopStep
from cjik.teleop.reasons import why
from cjik.validation import all_finite

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "BridgeSensing",
    "COMMAND_LIMITS",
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
    "reset": "/cjik/reset",
    "status": "/cjik/status",
    "contact_wrench": "/cjik/contact_wrench",
}
#: the command topic of each ``command_type``: ros2_control's controllers' defaults
COMMAND_TOPICS: dict[str, str] = {
    "trajectory": "/joint_trajectory_controller/joint_trajectory",
    "position": "/forward_position_controller/commands",
    "velocity": "/forward_velocity_controller/commands",
}
#: the limit profile of each ``command_type``'s controller (:mod:`cjik.model.limits`): on a
#: Gen3 they all run under Kinova's ros2_kortex driver, whose joint_limits.yaml holds them
COMMAND_LIMITS: dict[str, str] = {ct: "ros2_kortex" for ct in COMMAND_TOPICS}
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
#: the frame of /cjik/contact_wrench without a ``base_frame``: the world frame of the bags'
#: /tf (:data:`cjik.ros.bag.WORLD_FRAME`)
WORLD_FRAME = "world"


class BridgeConfigError(InvalidInputError):
    """A bridge configuration (TOML file or keywords) with a bad or unknown entry."""


@dataclass(frozen=True)
class BridgeOpening:
    """The opening's geometry on the wire (an ``[opening]`` table in the bridge's TOML): the
    controller's true-clearance model (:class:`cjik.Clearance`), as a task file's
    ``[scene]`` and ``[clearance]`` tables give it in simulation.

    Attributes:
        hole_sides, opening_radius, plate_thickness: the regular polygon hole, its
            inradius [m] and the plate's thickness [m]
            (:class:`cjik.constraints.clearance.OpeningGeometry`); the plate is placed at
            the opening where the bridge engages, normal to the inserted link's axis.
        bodies: the bodies whose colliding capsules count; None: the inserted body, its
            parent and every body below it.

    With it, Teleop slows down near the rim (``clearance_slow`` / ``clearance_halt``),
    contact sensing places a force at the capsule that fits best among those the model
    puts near the rim, and the reaction backs off along the model's gap direction and
    re-registers from two touches; without it, along the estimated force, and
    ``reregister`` moves the opening by ``backoff``.
    """

    hole_sides: int = 12
    opening_radius: float = 0.075
    plate_thickness: float = 0.008
    bodies: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        try:
            self.geometry  # noqa: B018 (checks the three numbers)
        except InvalidInputError as exc:
            raise BridgeConfigError(f"opening: {exc}") from None
        bodies = self.bodies
        if bodies is not None:
            if isinstance(bodies, str) or not isinstance(bodies, (list, tuple)) or not bodies:
                raise BridgeConfigError(f"opening.bodies must be a list of names, got {bodies!r}")
            if not all(isinstance(b, str) and b for b in bodies) or len(set(bodies)) != len(bodies):
                raise BridgeConfigError(f"opening.bodies must be distinct names, got {bodies!r}")
            object.__setattr__(self, "bodies", tuple(bodies))

    @property
    def geometry(self) -> OpeningGeometry:
        return OpeningGeometry(
            sides=self.hole_sides, inradius=self.opening_radius, thickness=self.plate_thickness
        )

    @classmethod
    def from_dict(cls, table: Mapping[str, Any]) -> BridgeOpening:
        _known_keys(table, "opening", [f.name for f in fields(cls)])
        return cls(**table)

    def clearance(self, robot: Robot, constraint: InsertionConstraint) -> Clearance:
        """The model on the bridge's robot and constraint (BridgeConfigError: a body the
        robot lacks, or no capsules on them)."""
        try:
            bodies = self.bodies or default_bodies(robot, constraint.body)
            return Clearance(robot, self.geometry, constraint, bodies=bodies)
        except CjikError as exc:
            raise BridgeConfigError(f"opening: {exc}") from None


#: the [sensing] keys of the bridge's TOML that are :class:`ReactionOptions` fields
_REACTION_KEYS = tuple(f.name for f in fields(ReactionOptions) if f.name != "mode")


@dataclass(frozen=True)
class BridgeSensing:
    """The bridge's contact sensing (a ``[sensing]`` table in its TOML; module docstring,
    **Contact**).

    Attributes:
        enabled: sensing on: it runs on each valid joint state that carries effort and
            velocity for the arm's torque-sensed joints.
        thresholds: the detector's thresholds file (``cjik calibrate-contact``); required
            when enabled (relative paths: from the TOML file's folder). It is read here.
        state_rate: the joint states' rate [Hz]; the observer's dt = 1 / state_rate.
            Thresholds are per rate (the observer's discrete gain and its noise depend on
            dt): a file that records its ``dt`` must match it. None: the file's ``dt``.
        gain: the observer's K_O [1/s]; None: the file's ``gain``, else 50. A file that
            records its gain must match (its thresholds were found with it).
        rule: the observer's integration rule; offset_time: the detector's offset
            tracking [s] (a task file's default, 30 s; TOML 0 or None here: off).
        reaction: :class:`cjik.sensing.ReactionOptions` (TOML: ``reaction = "stop"`` and
            ``backoff``, ``max_backoff``, ``speed``, ``min_force``... at the table's top
            level, as in a task file's ``[sensing]``). Without an ``[opening]`` (no
            clearance model) a back-off goes along the estimated force and a
            re-registration moves by ``backoff``.

    After validation (enabled): ``loaded`` (the :class:`cjik.sensing.Thresholds`),
    ``dt`` [s] and ``observer_gain`` [1/s] are the values the bridge uses.
    """

    enabled: bool = False
    thresholds: str | None = None
    state_rate: float | None = None
    gain: float | None = None
    rule: str = "trapezoid"
    offset_time: float | None = SensingOptions().offset_time
    reaction: ReactionOptions = field(default_factory=ReactionOptions)
    loaded: Thresholds | None = field(default=None, init=False, repr=False, compare=False)
    dt: float = field(default=math.nan, init=False, repr=False, compare=False)
    observer_gain: float = field(default=math.nan, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise BridgeConfigError(f"sensing.enabled must be true or false, got {self.enabled!r}")
        if self.thresholds is not None and (
            not isinstance(self.thresholds, str) or not self.thresholds
        ):
            raise BridgeConfigError(f"sensing.thresholds must be a path, got {self.thresholds!r}")
        for name in ("state_rate", "gain", "offset_time"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise BridgeConfigError(f"sensing.{name} must be a number > 0, got {value!r}")
        if not isinstance(self.reaction, ReactionOptions):
            raise BridgeConfigError("sensing.reaction must be a cjik.sensing.ReactionOptions")
        if self.rule not in RULES:
            raise BridgeConfigError(
                f"sensing.rule must be one of {', '.join(RULES)}, got {self.rule!r}"
            )
        if not self.enabled:
            return
        if self.thresholds is None:
            raise BridgeConfigError(
                "sensing.thresholds: a thresholds file is required when sensing is enabled "
                "(cjik calibrate-contact TASK --rate HZ writes one)"
            )
        try:
            loaded, about = load_thresholds(self.thresholds)
        except InvalidInputError as exc:
            raise BridgeConfigError(f"sensing.thresholds: {exc}") from None
        dt = _recorded(about, "dt")
        if self.state_rate is None and dt is None:
            raise BridgeConfigError(
                f"sensing.state_rate: {self.thresholds} does not say the sample rate its "
                "thresholds are for: give the joint states' rate [Hz]"
            )
        if self.state_rate is not None:
            period = 1.0 / float(self.state_rate)
            if dt is not None and abs(period - dt) > 1e-6 * dt:
                raise BridgeConfigError(
                    f"sensing.state_rate: the thresholds in {self.thresholds} are for samples "
                    f"every {1e3 * dt:g} ms, the joint states come every {1e3 * period:g} ms: "
                    f"calibrate at the joint-state rate (cjik calibrate-contact TASK --rate "
                    f"{float(self.state_rate):g})"
                )
            dt = period
        gain = _recorded(about, "gain")
        if self.gain is not None and gain is not None and abs(self.gain - gain) > 1e-9 * gain:
            raise BridgeConfigError(
                f"sensing.gain: the thresholds in {self.thresholds} were found with K_O = "
                f"{gain:g}/s, not {self.gain:g}/s"
            )
        chosen = self.gain if self.gain is not None else (50.0 if gain is None else gain)
        assert dt is not None
        object.__setattr__(self, "loaded", loaded)
        object.__setattr__(self, "dt", float(dt))
        object.__setattr__(self, "observer_gain", float(chosen))

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], base: str | Path = ".") -> BridgeSensing:
        """From the TOML ``[sensing]`` table (unknown keys: BridgeConfigError); a relative
        ``thresholds`` path is relative to ``base``."""
        if not isinstance(table, Mapping):
            raise BridgeConfigError(f"sensing must be a table, got {table!r}")
        own = ("enabled", "thresholds", "state_rate", "gain", "rule", "offset_time", "reaction")
        _known_keys(table, "sensing", [*own, *_REACTION_KEYS])
        doc = {k: v for k, v in table.items() if k in own and k != "reaction"}
        if doc.get("offset_time") == 0:
            doc["offset_time"] = None  # (as in a task file: 0 is off)
        path = doc.get("thresholds")
        if isinstance(path, str) and path and not Path(path).expanduser().is_absolute():
            doc["thresholds"] = str((Path(base) / Path(path).expanduser()).resolve())
        options = {k: v for k, v in table.items() if k in _REACTION_KEYS}
        try:
            reaction = ReactionOptions(mode=table.get("reaction", "stop"), **options)
        except (InvalidInputError, TypeError) as exc:
            raise BridgeConfigError(f"sensing: {exc}") from None
        return cls(**doc, reaction=reaction)


def _recorded(about: Mapping[str, Any], key: str) -> float | None:
    """A positive number a thresholds file records (None: absent or not one)."""
    value = about.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) and value > 0 else None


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
        status_rate: /cjik/status at most this often [Hz] while nothing changes (a change
            of level or state, or a note, is published at once); capped at ``rate``.
        security: DDS Security for the participant (:class:`cjik.ros.Security`), or None.
            In TOML a ``[security]`` table: ``enclave = "DIR"`` (an SROS2 enclave) or the
            six files (``identity_certificate``, ``private_key``, ``identity_ca``,
            ``permissions_ca``, ``governance``, ``permissions``), and optionally
            ``plugins = "DIR"``; relative paths are relative to the TOML file.
        limits: the robot's limit profile (:func:`cjik.model.limits.limit_profiles`), or
            None: the profile of the controller ``command_type`` drives
            (:data:`COMMAND_LIMITS`: ``"ros2_kortex"``); :attr:`limit_profile` is the one used
            (``cjik bridge`` loads the robot with it).
        sensing: contact sensing (:class:`BridgeSensing`; TOML: a ``[sensing]`` table), or
            None: none.
        opening: the opening's geometry for the true-clearance model (:class:`BridgeOpening`;
            TOML: an ``[opening]`` table), or None: no clearance model.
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
    status_rate: float = 10.0
    security: Security | None = None
    limits: str | None = None
    sensing: BridgeSensing | None = None
    opening: BridgeOpening | None = None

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
        sr = self.status_rate
        if isinstance(sr, bool) or not isinstance(sr, (int, float)) or not (0 < sr < math.inf):
            raise BridgeConfigError(f"status_rate must be a number > 0 Hz, got {sr!r}")
        object.__setattr__(self, "status_rate", float(min(sr, self.rate)))
        if self.security is not None and not isinstance(self.security, Security):
            raise BridgeConfigError(f"security must be a Security, got {self.security!r}")
        if self.limits is not None:
            try:
                check_profile(self.limits)
            except UnknownNameError as exc:
                raise BridgeConfigError(f"limits: {exc}") from None
        if self.sensing is not None and not isinstance(self.sensing, BridgeSensing):
            raise BridgeConfigError(f"sensing must be a BridgeSensing, got {self.sensing!r}")
        if self.opening is not None and not isinstance(self.opening, BridgeOpening):
            raise BridgeConfigError(f"opening must be a BridgeOpening, got {self.opening!r}")

    @property
    def sensing_on(self) -> bool:
        """Contact sensing is configured and enabled."""
        return self.sensing is not None and self.sensing.enabled

    @property
    def limit_profile(self) -> str:
        """The limit profile the bridge drives the robot with: ``limits``, else the one of
        ``command_type``'s controller (:data:`COMMAND_LIMITS`)."""
        return COMMAND_LIMITS[self.command_type] if self.limits is None else self.limits

    @property
    def period(self) -> float:
        """The control period 1/rate [s]."""
        return 1.0 / self.rate

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> BridgeConfig:
        """Read a TOML file: top-level keys are this class's fields; ``[topics]``, ``[qos]``,
        ``[joint_names]``, ``[security]``, ``[sensing]`` and ``[opening]`` are tables. ``overrides`` (fields) replace the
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
        in ``security`` and ``sensing`` are relative to ``base``."""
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
        if isinstance(doc.get("sensing"), Mapping):
            doc["sensing"] = BridgeSensing.from_dict(doc["sensing"], base)
        if isinstance(doc.get("opening"), Mapping):
            doc["opening"] = BridgeOpening.from_dict(doc["opening"])
        return cls(**doc)


def _known_keys(table: Mapping[str, Any], name: str, known: list[str]) -> None:
    """BridgeConfigError for the first key of ``table`` (TOML table ``name``) not in
    ``known``, with the nearest known key and the valid ones."""
    for key in table:
        if key not in known:
            raise BridgeConfigError(
                f"unknown key {name}.{key}{did_you_mean(key, known)}; valid: {', '.join(known)}"
            )


def _table(value: object, name: str, keys: Iterable[str] | None, kind: type) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise BridgeConfigError(f"{name} must be a table, got {value!r}")
    if keys is not None:
        _known_keys(value, name, list(keys))
    out = {}
    for key, item in value.items():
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
        teleop: a :class:`cjik.Teleop` to use (its period should be 1/rate; its own contact
            sensing, if any, is the one fed), or None to build one with ``solver`` and
            ``teleop_options`` (TeleopOptions fields) and the config's ``sensing``.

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
        sensing_status: with contact sensing, ``""`` before a joint state, else whether
            the last one was felt (``on: ...``, ``off: ...``; module docstring,
            **Contact**); samples_felt: how many were; wrenches_published: how many
            ``/cjik/contact_wrench`` messages went out.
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
            model = None if config.opening is None else config.opening.clearance(robot, constraint)
            sensing, reaction = _sensing_parts(robot, constraint, config.sensing, model)
            teleop = Teleop(
                robot, constraint, solver, period=self.period, sensing=sensing,
                reaction=reaction, clearance=model, **teleop_options,
            )  # fmt: skip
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
        sensing = teleop.sensing
        if sensing is not None:  # every joint state of a cycle is felt: none may be dropped
            depth = max(5, math.ceil(2.0 / (sensing.dt * config.rate)))
            qos["joint_states"] = with_depth(qos["joint_states"], depth)
        dds = participant
        self._states = dds.subscriber(topics["joint_states"], m.JointState, qos["joint_states"])
        self._twists = dds.subscriber(topics["twist"], m.TwistStamped, qos["twist"])
        self._spacenav = dds.subscriber(topics["spacenav"], m.Twist, qos["spacenav"])
        self._enable = dds.subscriber(topics["enable"], m.Bool, qos["enable"])
        self._reset = dds.subscriber(topics["reset"], m.Bool, qos["reset"])
        command_type = (
            m.JointTrajectory if config.command_type == "trajectory" else m.Float64MultiArray
        )
        self._command = dds.publisher(topics["command"], command_type, qos["command"])
        self._status = dds.publisher(topics["status"], m.DiagnosticArray, qos["status"])
        self._wrench = (
            None
            if sensing is None
            else dds.publisher(topics["contact_wrench"], m.WrenchStamped, qos["contact_wrench"])
        )
        self._wrench_frame = config.base_frame or WORLD_FRAME

        self._command_buffer = cdr.CommandBuffer(
            config.command_type, self.ros_joint_names, self.period
        )
        self._name_cache = cdr.NameCache()
        self._map = _NameMap((), (), (), (), ())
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
        self._status_step: TeleopStep | None = None
        self._status_key: tuple[int, str] | None = None
        self._status_time = -math.inf
        self._status_every = 1.0 / config.status_rate
        self.statuses_published = 0
        self.commands_published = 0
        self.overruns = 0
        self.latency: dict[str, float] = {}
        self._latencies: list[float] = []
        self._latency_since = -math.inf
        self._new_twist = math.nan
        self._cycle_start = time.perf_counter()
        #: the last spin_once's parts [s]: joint states, operator, Teleop.update, command, status
        self.cycle_times: tuple[float, ...] = (0.0,) * 5
        try:
            arm = arm_joints(robot)
        except ModelError:  # a robot without joint_<k>: no torque is read
            arm = ()
        self.torque_joints: tuple[int, ...] = tuple(robot.joint_names.index(n) for n in arm)
        self._no_torques = np.full(robot.nv, math.nan)
        self._no_torques.flags.writeable = False
        self.torques = self._no_torques
        self.torque_stamp = math.nan
        self.effort_status = ""
        self.efforts_ignored = 0
        self.resets = 0  # contact holds reset from the wire (/cjik/reset)
        self._effort_note: str | None = None  # said in the next status, once
        self._sensed = () if sensing is None else tuple(int(i) for i in sensing.observer.index)
        self.sensing_status = ""
        self._sensing_note: str | None = None  # said in the next status, once
        self.samples_felt = 0
        self.wrenches_published = 0
        self._wrench_on = False  # the last wrench published was a contact's (not zeros)

    # -- one cycle -------------------------------------------------------------------------
    def spin_once(self, now: float) -> TeleopStep | None:
        """Take every pending message, run one Teleop update when the joint states are fresh
        and valid, publish the command and the status (at its own rate). Returns the step
        (None: no update). :attr:`cycle_times` keeps the time of each part [s]."""
        clock = time.perf_counter
        self._cycle_start = t0 = clock()
        now = float(now)
        fault = self._read_states(now)
        t1 = clock()
        warning = self._read_operator(now)
        t2 = t3 = t4 = clock()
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
            t3 = clock()
            self.last_step = step
            self._publish_command(measured.q, step.q_target, step.qdot)
            self._note_latency(now)
            t4 = clock()
            level, message = _level(step)
            if warning and level == m.DiagnosticStatus.OK:
                level, message = m.DiagnosticStatus.WARN, warning
            self._publish_status(level, message, now, step)
        self.cycle_times = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, clock() - t4)
        return step

    @property
    def commanded(self) -> bool:
        """At least one command computed by Teleop was published (not only halts)."""
        return self.last_step is not None

    @property
    def measured_q(self) -> np.ndarray | None:
        """The latest valid measured joint positions (robot order), None before one."""
        return None if self._measured is None else self._measured.q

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
        Returns the number of cycles; :attr:`overruns` counts the cycles that started more
        than one period late (the schedule then restarts from there: no catching up)."""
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
        self.overruns = 0
        # what exists now is kept out of the collector's passes (a full one would otherwise
        # walk every object of the process inside one cycle); what the cycle allocates is
        # freed by reference counting or young collections
        gc.freeze()
        try:
            start = time.monotonic()
            deadline = math.inf if duration is None else start + float(duration)
            wake = start
            next_report = start + report_every
            while not stop.is_set() and time.monotonic() < deadline:
                if time.monotonic() - wake > period:  # started more than a period late
                    self.overruns += 1
                    wake = time.monotonic()  # (no catching up)
                self.spin_once(time.time())
                cycles += 1
                if report is not None and time.monotonic() >= next_report:
                    report(self, cycles, time.monotonic() - start)
                    next_report = max(next_report + report_every, time.monotonic())
                wake += period
                pause = wake - time.monotonic()
                if pause > 0:
                    stop.wait(min(pause, max(0.0, deadline - time.monotonic())))
        finally:
            gc.unfreeze()
            self.halt()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return cycles

    # -- input -----------------------------------------------------------------------------
    def _read_states(self, now: float) -> str | None:
        """Take the joint states; the latest valid one becomes the measurement. A fault
        (missing joint, not finite, older stamp) holds until a valid, newer state comes.
        Returns the fault's message (None: none)."""
        for data in _take_all(self._states):
            msg = _joint_state(data, self._name_cache)
            if msg is None:
                self._state_fault = "joint state: not a sensor_msgs/JointState in CDR"
                continue
            stamp = msg.stamp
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
            if self.teleop.sensing is not None and self._engaged:
                self._feel(msg, q, stamp)
        return self._state_fault

    def _feel(self, msg: cdr.JointStateData, q: np.ndarray, stamp: float) -> None:
        """A valid joint state with the sensed joints' torques and every velocity → one
        :meth:`cjik.Teleop.feel` sample at its stamp; while the detector sees a contact, the
        estimate on ``/cjik/contact_wrench`` (stamped as the state), and zeros once when it
        is released. A state without them is not felt: without effort the effort note
        says it, otherwise :attr:`sensing_status` says why (once in the status)."""
        sensing = self.teleop.sensing
        assert sensing is not None
        if not self.effort_status.startswith("present"):  # (the effort note says it)
            self.sensing_status = ""
            return
        tau = self.torques[list(self._sensed)]
        qdot = self._qdot_of(msg, q)
        if qdot is None:
            situation = "off: no velocity for every joint in the joint states"
        elif not all(math.isfinite(x) for x in tau.tolist()):
            missing = [sensing.joints[k] for k in np.flatnonzero(~np.isfinite(tau))]
            situation = f"off: no torque for {', '.join(missing)}"
        else:
            rate = 1.0 / sensing.dt
            situation = f"on: {len(sensing.joints)} joints, states at {rate:g} Hz"
        if situation != self.sensing_status:
            self.sensing_status = self._sensing_note = situation
        if qdot is None or not situation.startswith("on"):
            return
        self.teleop.feel(q, qdot, tau, stamp)
        self.samples_felt += 1
        if sensing.contact:
            self._publish_wrench(stamp, sensing.estimate(q).force)
            self._wrench_on = True
        elif self._wrench_on:
            self._publish_wrench(stamp, np.zeros(3))
            self._wrench_on = False

    def _qdot_of(self, msg: cdr.JointStateData, q: np.ndarray) -> np.ndarray | None:
        """The measured speeds in robot order (the flipper's ḣ = −l_f sin α ᾱ̇ from its four
        angle speeds, α at the measured height, eq. 5); None when the joint state's
        velocity is not one finite value per name."""
        velocity, mapping = msg.velocity, self._map
        if len(velocity) != len(msg.name):
            return None
        values = [velocity[k] for k in mapping.position_at]
        if mapping.flipper_at:
            flipper, fi = self._flipper, self.robot.flipper_index
            assert flipper is not None and fi is not None
            rates = [velocity[k] for k in mapping.flipper_at]
            alpha = flipper.alpha(min(max(float(q[fi]), 0.0), flipper.length))
            values[fi] = -flipper.length * math.sin(alpha) * sum(rates) / len(rates)
        qdot = np.array(values, dtype=float)
        return qdot if all_finite(qdot) else None

    def _publish_wrench(self, stamp: float, force: np.ndarray) -> None:
        assert self._wrench is not None
        self._wrench.write_cdr(cdr.encode_wrench_stamped(stamp, self._wrench_frame, force))
        self.wrenches_published += 1

    def _read_effort(self, msg: cdr.JointStateData, stamp: float) -> None:
        """The effort of a valid joint state → :attr:`torques` (module docstring)."""
        effort = msg.effort
        torques = self._no_torques  # (read-only: shared until a torque is read)
        if len(effort) == 0:
            situation = _ABSENT
        elif len(effort) != len(msg.name):
            situation = (
                f"ignored: {len(effort)} values for {len(msg.name)} joint names (effort must be "
                "empty or one per name)"
            )
        else:
            found, at = self._map.torque_joints, self._map.torque_at
            values = [effort[k] for k in at]
            if any(math.isinf(v) for v in values):
                bad = [self._names[i] for i, v in zip(found, values, strict=True) if math.isinf(v)]
                situation = f"ignored: effort infinite for {', '.join(bad)}"
            else:
                torques = self._no_torques.copy()
                torques[list(found)] = values
                situation = f"present: {sum(1 for v in values if v == v)} arm joints"
        if situation is not self.effort_status and situation.startswith("ignored"):
            self.efforts_ignored += 1
        self.torques, self.torque_stamp = torques, stamp
        if situation != self.effort_status:
            self.effort_status = situation
            self._effort_note = situation

    def _q_of(self, msg: cdr.JointStateData) -> np.ndarray:
        if len(msg.position) < len(msg.name):
            raise InvalidInputError(
                f"joint state has {len(msg.name)} names but {len(msg.position)} positions"
            )
        mapping = self._map
        if mapping.names is not msg.name:
            mapping = self._map = self._mapping(msg.name)
        position = msg.position
        values = [position[k] for k in mapping.position_at]
        if mapping.flipper_at:
            assert self._flipper is not None and self.robot.flipper_index is not None
            values[self.robot.flipper_index] = flipper_height(
                self._flipper, [position[k] for k in mapping.flipper_at]
            )
        q = np.array(values, dtype=float)
        if not math.isfinite(sum(values)) and not np.all(np.isfinite(q)):  # (a sum may overflow)
            bad = [self._names[i] for i in np.flatnonzero(~np.isfinite(q))]
            raise InvalidInputError(f"joint state not finite for {', '.join(bad)}")
        return q

    def _mapping(self, names: tuple[str, ...]) -> _NameMap:
        """Where each robot joint (and each flipper angle, each torque) is in a joint state
        with these names (computed once per distinct list of names)."""
        index = {name: i for i, name in enumerate(names)}
        wanted = [n for i, n in enumerate(self._names) if not self._is_flipper(i)]
        wanted += list(self.config.flipper_joints)
        missing = [n for n in wanted if n not in index]
        if missing:
            raise InvalidInputError(
                f"joint state lacks joint(s) {', '.join(missing)}{self._flipper_hint(missing)}"
            )
        position_at = [0 if self._is_flipper(i) else index[n] for i, n in enumerate(self._names)]
        flipper_at = tuple(index[n] for n in self.config.flipper_joints) if self._flipper else ()
        found = tuple(i for i in self.torque_joints if self._names[i] in index)
        return _NameMap(
            names,
            tuple(position_at),
            flipper_at,
            found,
            tuple(index[self._names[i]] for i in found),
        )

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
        enabled = self._enabled
        for data in _take_all(self._enable):
            try:
                enabled = cdr.decode_bool(data)
            except cdr.CdrError:
                enabled = bool(m.Bool.deserialize(data).data)
        latest: tuple[float, np.ndarray, str] | None = None
        for data in _take_all(self._twists):
            msg = _twist(data, stamped=True)
            frame = None if msg is None else self._frame_of(msg.frame_id)
            if msg is None or frame is None:
                what = "not a TwistStamped" if msg is None else f"unknown frame_id {msg.frame_id!r}"
                warning = f"twist dropped: {what}"
                continue
            stamp = now if msg.stamp == 0.0 else msg.stamp
            if latest is None or stamp >= latest[0]:
                latest = (stamp, msg.twist, frame)
        for data in _take_all(self._spacenav):
            msg = _twist(data, stamped=False)
            if msg is None:
                warning = "twist dropped: not a Twist"
            elif latest is None or now >= latest[0]:
                latest = (now, msg.twist, "world")
        warning = self._read_reset() or warning
        self._new_twist = math.nan
        if not self._engaged:  # Teleop not reset yet: keep the enable state only
            self._enabled = enabled
            return warning
        if latest is not None and not all(math.isfinite(x) for x in latest[1]):
            warning, latest = "twist dropped: not finite", None
        if latest is not None:
            stamp, values, frame = latest
            if stamp >= self._operator_stamp:
                twist = np.array(values, dtype=float)
                self.teleop.command(twist, stamp, frame, deadman=enabled)
                self._operator_stamp, self._frame = stamp, frame
                self.operator_command = (twist, stamp, frame, enabled)
                self._new_twist = stamp
            else:
                warning = warning or "twist dropped: older than the last one"
        elif self._enabled and not enabled and math.isfinite(self._operator_stamp):
            # released with no new twist: tell Teleop now (it halts)
            self.teleop.command(np.zeros(6), self._operator_stamp, self._frame, deadman=False)
        self._enabled = enabled
        return warning

    def _read_reset(self) -> str:
        """Take the reset stream: a True while Teleop holds after a contact is the
        operator's reset (:meth:`cjik.Teleop.reset` at the measured q: following again,
        the opening where the reaction moved it). Anywhere else it is ignored with a
        warning: a supervisor's stop is not reset from the wire (restart the bridge)."""
        asked = False
        for data in _take_all(self._reset):
            try:
                asked = cdr.decode_bool(data) or asked
            except cdr.CdrError:
                asked = bool(m.Bool.deserialize(data).data) or asked
        if not asked:
            return ""
        if self._engaged and self._measured is not None and self.teleop.state is State.CONTACT:
            self.teleop.reset(self._measured.q)
            self.resets += 1
            return ""
        return f"reset ignored: not holding after a contact (state {self.teleop.state.value})"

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
        positions: list[float] = []
        velocities: list[float] = []
        targets = [math.nan] * self.robot.nv if q_target is None else q_target.tolist()
        speeds = qdot.tolist()
        for i in range(self.robot.nv):
            if self._is_flipper(i):
                assert self._flipper is not None
                h_target = targets[i]
                h_now = float(q[i]) if q is not None else h_target
                if math.isfinite(h_target):
                    alpha, rate = flipper_command(self._flipper, h_target, speeds[i], at=h_now)
                else:
                    alpha, rate = math.nan, 0.0
                positions += [alpha] * 4
                velocities += [rate] * 4
            else:
                positions.append(targets[i])
                velocities.append(speeds[i])
        self._command.write_cdr(self._command_buffer.fill(positions, velocities))
        self.commands_published += 1

    def _publish_status(
        self, level: int, message: str, now: float, step: TeleopStep | None
    ) -> None:
        """Keep the status; publish it when its level or state changed, when there is a note
        to say (effort), or ``1 / status_rate`` after the last one (the rest of the time the
        cycle only keeps the numbers: formatting them is most of a status's cost)."""
        self.level, self.message, self._status_step = level, message, step
        state = _state_of(level, step)
        if (
            (level, state) == self._status_key
            and now - self._status_time < self._status_every
            and self._effort_note is None
            and self._sensing_note is None
            and now >= self._status_time
        ):
            return
        self._status_key, self._status_time = (level, state), now
        values = list(self._values(level, step).items())
        if self._effort_note is not None:
            values.append(("effort", self._effort_note))
            self._effort_note = None
        if self._sensing_note is not None:
            values.append(("sensing", self._sensing_note))
            self._sensing_note = None
        self._status.write_cdr(
            cdr.encode_diagnostic_array(now, level, "cjik", message, self.robot.name, values)
        )
        self.statuses_published += 1

    @property
    def status_values(self) -> dict[str, str]:
        """The values of the status as of the last cycle (what the next /cjik/status says)."""
        return self._values(self.level, self._status_step)

    def _values(self, level: int, step: TeleopStep | None) -> dict[str, str]:
        values = {"state": _state_of(level, step)}
        if step is not None:
            sigma = step.solution.sigma_min if step.solution is not None else math.nan
            values.update({
                "solver status": "" if step.status is None else step.status.value,
                "axis_distance_mm": f"{1e3 * step.axis_distance:.6f}",
                "sigma_min": f"{sigma:.6g}",
                "scale": f"{step.scale:.6g}",
                "reason": why(step.limits, step.message),
            })  # fmt: skip
        if self.teleop.sensing is not None:
            values.update(_contact_values(self.sensing_status, step))
        if self.latency:
            values.update({f"latency_{k}_ms": f"{1e3 * v:.3f}" for k, v in self.latency.items()})
        return values

    def _note_latency(self, now: float) -> None:
        """Twist stamp → this command written [s], for a command from a new twist; every
        second of ``now`` the window's median, p99 and max become :attr:`latency`."""
        if self._new_twist == self._new_twist:  # (not NaN: a new twist this cycle)
            self._latencies.append(
                now + (time.perf_counter() - self._cycle_start) - self._new_twist
            )
        if now - self._latency_since >= 1.0 or now < self._latency_since:
            if self._latencies:
                a = np.sort(np.asarray(self._latencies))
                self.latency = {
                    "p50": float(a[len(a) // 2]),
                    "p99": float(a[min(len(a) - 1, int(0.99 * len(a)))]),
                    "max": float(a[-1]),
                }
            self._latencies, self._latency_since = [], now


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
    if values.get("contact") in ("detected", "released"):
        try:
            force = float(values["contact_force_n"])
            direction = float(values["contact_direction_deg"])
            parts.append(f"contact {values['contact']}: {force:.2f} N at {direction:.0f}°")
        except (KeyError, ValueError):
            parts.append(f"contact {values['contact']}")
    text = ", ".join(parts)
    return f"{text}: {message}" if message and message != state else text


def _contact_values(sensing_status: str, step: TeleopStep | None) -> dict[str, str]:
    """The status values of contact sensing: ``contact`` ("off" while the joint states are
    not felt, "none", "detected", or "released" while a reaction goes on after the
    detector released) and, with a contact, ``contact_force_n`` (the estimated lateral
    force [N]), ``contact_direction_deg`` (its direction in the plate [deg]),
    ``contact_reaction`` (the reaction's state) and ``opening_moved_mm``."""
    contact = None if step is None else step.contact
    if contact is None:
        return {"contact": "none" if sensing_status.startswith("on") else "off"}
    return {
        "contact": "detected" if contact.detected else "released",
        "contact_force_n": f"{contact.magnitude:.6g}",
        "contact_direction_deg": f"{math.degrees(contact.direction):.6g}",
        "contact_reaction": contact.reaction,
        "opening_moved_mm": f"{1e3 * contact.opening_moved:.6f}",
    }


def _level(step: TeleopStep) -> tuple[int, str]:
    """The diagnostic level and message of a Teleop step (a contact: WARN)."""
    bad = (Status.CONSTRAINT_VIOLATED, Status.INFEASIBLE, Status.FAILED)
    if step.state is State.STOPPED or step.status in bad:
        return m.DiagnosticStatus.ERROR, step.message or "stopped"
    contact = step.contact
    if step.state is State.CONTACT or (contact is not None and contact.detected):
        return m.DiagnosticStatus.WARN, step.message or (
            contact.describe() if contact is not None else "contact"
        )
    warn = step.state is State.HALTING or step.status in (Status.SINGULAR, Status.LIMITS_EXCEEDED)
    if warn or (step.state is State.FOLLOWING and step.scale < 1.0):
        return m.DiagnosticStatus.WARN, step.message or step.state.value
    return m.DiagnosticStatus.OK, step.message or step.state.value


_ABSENT = "absent: contact sensing off"


def _sensing_parts(
    robot: Robot,
    constraint: InsertionConstraint,
    options: BridgeSensing | None,
    clearance: Clearance | None = None,
) -> tuple[ContactSensing | None, ContactReaction | None]:
    """The bridge's contact sensing and reaction (``[sensing]``, enabled), on the robot's
    arm joints, the inserted link's radius (its largest colliding capsule) and the
    clearance model of ``[opening]`` if any; (None, None) without it."""
    if options is None or not options.enabled:
        return None, None
    assert options.loaded is not None
    radius = link_radius(robot, constraint.body)
    try:
        sensing = ContactSensing(
            robot, constraint, options.loaded, options.dt, gain=options.observer_gain,
            rule=options.rule, offset_time=options.offset_time, radius=radius,
            clearance=clearance,
        )  # fmt: skip
    except CjikError as exc:
        raise BridgeConfigError(f"sensing: {exc}") from None
    return sensing, ContactReaction(options.reaction, constraint, clearance)


def _state_of(level: int, step: TeleopStep | None) -> str:
    if step is None:
        return "fault" if level == m.DiagnosticStatus.ERROR else "stale"
    return step.state.value


@dataclass(frozen=True)
class _NameMap:
    """Where the robot's joints are in a joint state's names (:meth:`Bridge._mapping`)."""

    names: tuple[str, ...]
    position_at: tuple[int, ...]  # per robot joint, its index in the names (flipper: unused)
    flipper_at: tuple[int, ...]  # the four flipper angles' indices, () without them
    torque_joints: tuple[int, ...]  # the torque-sensed robot joints present
    torque_at: tuple[int, ...]  # and their indices in the names


def _joint_state(data: bytes, cache: cdr.NameCache) -> cdr.JointStateData | None:
    """A JointState's CDR bytes decoded (cyclonedds' decoder for what :mod:`cjik.ros.cdr`
    does not take: another encoding); None if it is not a JointState."""
    try:
        return cdr.decode_joint_state(data, cache)
    except cdr.CdrError:
        pass
    try:
        msg = m.JointState.deserialize(data)
    except Exception:  # noqa: BLE001 - whatever cyclonedds raises on bytes it cannot read
        return None
    return cdr.JointStateData(
        from_time(msg.header.stamp), msg.header.frame_id, tuple(msg.name),
        tuple(msg.position), tuple(msg.velocity), tuple(msg.effort),
    )  # fmt: skip


def _twist(data: bytes, stamped: bool) -> cdr.TwistData | None:
    """A TwistStamped's (or a Twist's) CDR bytes decoded, as :func:`_joint_state`."""
    try:
        return cdr.decode_twist_stamped(data) if stamped else cdr.decode_twist(data)
    except cdr.CdrError:
        pass
    try:
        if stamped:
            msg = m.TwistStamped.deserialize(data)
            header, twist = msg.header, msg.twist
            stamp, frame = from_time(header.stamp), header.frame_id
        else:
            twist, stamp, frame = m.Twist.deserialize(data), 0.0, ""
    except Exception:  # noqa: BLE001 - as in _joint_state
        return None
    a, b = twist.linear, twist.angular
    return cdr.TwistData(stamp, frame, (a.x, a.y, a.z, b.x, b.y, b.z))


def _take_all(subscriber: Any) -> list[bytes]:
    """Every pending message of a subscriber, oldest first, as CDR bytes (bounded rounds)."""
    out: list[bytes] = []
    for _ in range(_TAKE_ROUNDS):
        got = subscriber.take_cdr()
        out.extend(got)
        if len(got) < 256:
            break
    return out
