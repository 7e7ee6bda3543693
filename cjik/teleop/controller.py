r"""The streaming teleoperation controller: operator twists in, safe joint speeds out.

Every front end — the MuJoCo viewer, a device or recorded file, the ROS 2 bridge — feeds one
:class:`Teleop`: :meth:`Teleop.command` (an operator twist with its time stamp and the
deadman), :meth:`Teleop.target` (a pose goal) and, once per control cycle,
:meth:`Teleop.update` (the measured joint positions and the time) → a :class:`TeleopStep`
with the joint speeds θ̇ and the position reference q + θ̇T for drives that take positions.

**Reference.** The operator's twist, after deadband, motion scaling, axis locks and
acceleration-limited smoothing, is integrated into a reference pose X_ref (from the
measured pose when the controller is anchored: at :meth:`Teleop.reset`, when the deadman is
pressed again, after a halt), and the pose law (eq. 21-22) tracks it with the twist fed
forward:

.. math::  \bar u = [v; \omega] + K\,(X_{ref} \ominus X), \qquad
           \|X_{ref} \ominus X\| \le \text{max\_lead}

The lead of the reference over the measured pose is capped (anti-windup): when the bounds
slow the arm, the reference waits for it instead of running ahead, so there is no
catch-up motion later.

**Safety**, each an option of :class:`TeleopOptions` (MoveIt Servo's and the dVRK's
behaviours; defaults side by side with MoveIt Servo's in the README):

- *stale command*: no command for ``command_timeout`` (0.1 s) → ``halting``: the operator
  twist ramps linearly to zero over ``halt_time`` (0.15 s; θ̇ inside the bounds all along, the
  constraint held), then θ̇ = 0 (state ``idle``) — with acceleration limits (the robot's
  ``"ros2_kortex"`` profile) once zero is inside the step's bounds: until then ū = 0 is held
  and the solver brakes as fast as a_max allows (0.87 s from 0.8727 rad/s at 1.0 rad/s²);
  every cycle passes the command last sent to the solver as ``previous``;
- *deadman released* → the same halt; pressed again → the reference re-anchors at the
  measured pose (no jump);
- *singularity*: σ_min(J_r) predicted at q + θ̇T below ``singular_slow`` (8e-3) slows
  motion towards the singularity linearly, to a halt at ``singular_halt`` (3e-3); motion
  away from it is not slowed; after a halt the slow-down stays on until σ_min exceeds
  ``singular_halt × singular_hysteresis``;
- *range ends*: a joint moving towards a range end within ``range_slow`` (8 % of its
  range) is slowed linearly, to a stop ``range_halt`` (1 %) from the end;
- *insertion depth*: the opening's position along the inserted link's segment is kept
  ``depth_margin`` (2 cm) inside the segment, for both constraint kinds (the dVRK's
  insertion floor);
- *motion scaling* (``linear_scale``, ``angular_scale``) and *axis locks* (``locks``: six
  booleans in the command's frame), *deadband* (``deadband``: per component, relative to
  the largest command ``max_linear`` / ``max_angular``) and *smoothing*
  (``max_linear_accel`` / ``max_angular_accel``);
- the :class:`cjik.Supervisor` (``supervisor=True``): its stop latches the state
  ``stopped`` until :meth:`Teleop.reset`.

All the slow-downs scale the operator's twist uniformly (a common factor ``scale``, reported
in each step), and the solver keeps the insertion constraint at every speed. Each cause
that slowed or stopped a step — and which joint or bound, how close — is named in
:attr:`TeleopStep.limits` (:class:`cjik.teleop.reasons.Limit`).

**Contact** (``sensing=`` a :class:`cjik.sensing.ContactSensing`, ``reaction=`` a
:class:`cjik.sensing.ContactReaction`). :meth:`Teleop.feel` takes each joint-torque sample
at the sensor's rate (1 kHz in the simulation; each joint state on the wire) and runs the
momentum observer and the detector. A detection that begins while a reaction is configured
(the constraint engaged, the supervisor not stopped) starts the reaction with the estimated
force, and the controller enters ``contact``: it stops following the operator (the
reference stops where the arm is, the operator's twists are kept but not used, the
command is zero until the next :meth:`update`); each :meth:`update` then advances the
reaction (the believed opening moves: the link backs off the rim, or the opening is
re-registered) and solves with a zero twist towards the held reference, and sends zero
speeds while the reaction holds (once the link has reached the moved opening, within
0.1 mm: it follows the moving opening about a millimetre behind; a re-registration returns
to following once it has). During a reaction the
supervisor's axis-distance rule measures the link axis against the reaction's path
(:meth:`cjik.sensing.ContactReaction.path_distance`: its last leg and the present one). :meth:`reset` (the operator's) resumes: back to ``idle``,
the opening where the reaction moved it. A re-registration that is over returns to
following by itself. Every step reports the contact (:attr:`TeleopStep.contact`) and, in
``contact``, names it in its limits. Without sensing nothing of this runs.

**Timing.** :meth:`Teleop.update` may be called at irregular intervals: the controller
measures the time between calls and integrates the reference with it; the solver plans for
the nominal ``period`` (its discrete-time form predicts q + θ̇ T), and the position-level
feedback removes what an interval of another length leaves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import Enum

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.constraints.clearance import Clearance
from cjik.constraints.insertion import InsertionConstraint
from cjik.constraints.opening import OpeningConstraint, default_segment
from cjik.control.pose import PoseLaw
from cjik.exceptions import ConstraintDefinitionError, InvalidInputError
from cjik.limits import HeightReading, can_stop, step_bounds
from cjik.model.robot import Robot
from cjik.safety.supervisor import Supervisor, SupervisorOptions
from cjik.sensing.contact import ContactSensing
from cjik.sensing.force import LateralForce
from cjik.sensing.reaction import (
    MOVING,
    SETTLE_DISTANCE,
    SETTLE_TIME,
    ContactReaction,
    bound_height,
)
from cjik.solvers import Solution, Solver, Status, make_solver
from cjik.teleop import cycle
from cjik.teleop.cycle import CompiledCycle
from cjik.teleop.reasons import Limit
from cjik.validation import all_finite, as_finite, as_positive, as_vector

FRAMES = ("world", "tool", "insertion")
#: a torque sample more than this many sensor periods after the last restarts the sensing
RESTART_GAP = 10


class State(str, Enum):
    """What the controller is doing."""

    IDLE = "idle"  #: no operator motion: θ̇ = 0
    FOLLOWING = "following"  #: following the operator
    HALTING = "halting"  #: ramping the operator's motion to zero (stale stream, deadman off)
    STOPPED = "stopped"  #: the supervisor stopped the arm: nothing moves until reset()
    CONTACT = "contact"  #: a contact was felt: the reaction backs off, then holds until reset()


@dataclass(frozen=True)
class TeleopOptions:
    """Safety and feel of the teleoperation (module docstring). Units: m, rad, s.

    Attributes:
        command_timeout: a command older than this [s] is stale (MoveIt Servo: 0.1 s).
        halt_time: the ramp of a halt [s]; θ̇ is zero when it ends.
        kp, ko: gains [1/s] of the pose law that tracks the reference (eq. 21-22).
        max_lead: largest lead of the reference over the measured pose [m, rad].
        max_linear, max_angular: the largest operator command [m/s, rad/s]; larger
            commands are clipped to it (and the deadband is relative to it).
        linear_scale, angular_scale: motion scaling of the operator's twist.
        locks: six booleans [vx, vy, vz, wx, wy, wz] in the command's frame: locked
            components are zeroed.
        deadband: fraction of max_linear / max_angular below which a component is zero.
        max_linear_accel, max_angular_accel: smoothing of the operator's twist [m/s², rad/s²].
        singular_slow, singular_halt, singular_hysteresis: the σ_min(J_r) slow-down.
        range_slow, range_halt: the range-end slow-down, fractions of each joint's range.
        depth_margin: how far the opening stays inside the inserted link's segment [m].
        clearance_slow, clearance_halt: the true-clearance slow-down [m] (with a
            ``clearance`` model given to :class:`Teleop`).
        supervisor: the supervisor's options, True for its defaults, None/False for none.
    """

    command_timeout: float = 0.1
    halt_time: float = 0.15
    kp: float = 5.0
    ko: float = 5.0
    max_lead: tuple[float, float] = (0.005, 0.05)
    max_linear: float = 0.1
    max_angular: float = 0.5
    linear_scale: float = 1.0
    angular_scale: float = 1.0
    locks: tuple[bool, ...] = (False,) * 6
    deadband: float = 0.02
    max_linear_accel: float = 0.05
    max_angular_accel: float = 0.25
    singular_slow: float = 8e-3
    singular_halt: float = 3e-3
    singular_hysteresis: float = 1.25
    range_slow: float = 0.08
    range_halt: float = 0.01
    depth_margin: float = 0.02
    clearance_slow: float = 0.003
    clearance_halt: float = 0.001
    supervisor: SupervisorOptions | bool | None = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("locks", "supervisor"):
                continue
            if f.name == "max_lead":
                lead = as_vector(value, 2, "max_lead")
                if np.any(lead <= 0):
                    raise InvalidInputError(f"max_lead must be > 0, got {value!r}")
                object.__setattr__(self, "max_lead", (float(lead[0]), float(lead[1])))
                continue
            as_positive(value, f.name, allow_zero=f.name in ("deadband", "range_halt"))
        locks = tuple(bool(x) for x in self.locks)
        if len(locks) != 6:
            raise InvalidInputError(
                f"locks needs 6 booleans [vx vy vz wx wy wz], got {self.locks!r}"
            )
        object.__setattr__(self, "locks", locks)
        if self.singular_halt >= self.singular_slow:
            raise InvalidInputError("singular_halt must be below singular_slow")
        if self.range_halt >= self.range_slow:
            raise InvalidInputError("range_halt must be below range_slow")
        if self.clearance_halt >= self.clearance_slow:
            raise InvalidInputError("clearance_halt must be below clearance_slow")
        if not self.deadband < 1.0:
            raise InvalidInputError(f"deadband must be < 1, got {self.deadband!r}")


@dataclass(frozen=True)
class Contact:
    """A contact the joint torques feel, as :attr:`TeleopStep.contact` reports it.

    Attributes:
        force: the estimated lateral force of the rim on the arm, in the plate's plane
            (3,) [N, world axes] (:meth:`cjik.sensing.ContactSensing.estimate`): the latest
            estimate while the detector sees the contact; once it has released, the
            largest estimate of that contact (what the operator needs to know of it).
        magnitude: the force's size [N]; direction: its angle in the plate from u towards v [rad].
        detected: the detector sees the contact at this cycle.
        reaction: the reaction's state (:data:`cjik.sensing.reaction.STATES`; "" without
            a reaction).
        opening_moved: how far the reaction has moved the believed opening [m].
    """

    force: np.ndarray
    magnitude: float
    direction: float
    detected: bool
    reaction: str
    opening_moved: float

    def describe(self) -> str:
        """One line: "3.21 N at 45° in the plate (backing_off, the opening moved 1.20 mm)"."""
        what = "felt" if self.detected else "released"
        reaction = f"{self.reaction}, " if self.reaction else ""
        return (
            f"contact {what}: {self.magnitude:.2f} N at {math.degrees(self.direction):.0f}° in "
            f"the plate ({reaction}the opening moved {1e3 * self.opening_moved:.2f} mm)"
        )


@dataclass
class TeleopStep:
    """The controller's output for one cycle.

    Attributes:
        qdot: joint speeds θ̇ to hold until the next cycle (nv,).
        q_target: the position reference q + θ̇ T (nv,), T the nominal period.
        state: :class:`State` after this cycle.
        status: the solver's status (None when no solve ran: idle, stopped).
        scale: the common factor the slow-downs applied to the operator's twist (1: none).
        message: why the state or scale is what it is ("" when following freely).
        twist: the end-effector twist ū given to the solver (world axes) (6,).
        solution: the solver's Solution (None when no solve ran).
        axis_distance: the opening's distance from the link axis at q [m].
        limits: every cause that slowed or stopped the operator's motion this cycle
            (:class:`cjik.teleop.reasons.Limit`: which joint or bound, how close); a report
            of numbers the controller computed, () when following freely.
        contact: the contact the joint torques feel (:class:`Contact`), None when none is
            detected and no reaction is in progress (always None without sensing).
    """

    qdot: np.ndarray
    q_target: np.ndarray
    state: State
    status: Status | None
    scale: float
    message: str
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))
    solution: Solution | None = None
    axis_distance: float = float("nan")
    limits: tuple[Limit, ...] = ()
    contact: Contact | None = None


class Teleop:
    """The streaming teleoperation controller (module docstring).

    Args:
        robot: the robot.
        constraint: the insertion constraint (engaged at :meth:`reset`).
        solver: a registered solver name (``"qp"`` default) or a :class:`cjik.Solver`.
        period: the nominal control period T [s].
        command_timeout: shortcut for ``TeleopOptions.command_timeout``.
        options: :class:`TeleopOptions`, or its fields as keywords.
        solver_options: options of the solver when it is given by name.
        clearance: the true clearance (:class:`cjik.Clearance`, the arm's surface to the
            opening's rim on the controller's model): motion that brings the clearance
            predicted at q + θ̇T below ``clearance_slow`` is slowed, to a halt at
            ``clearance_halt``, and the supervisor's ``min_clearance`` rule uses it. None
            (default): only the axis distance is watched. (It costs tens of µs a cycle.)
        compiled: the compiled cycle (:mod:`cjik.teleop.cycle`) for the reference, the pose
            law and the slow-downs' numbers: None (default) where it covers the controller,
            False for the readable path only, True to require it (InvalidInputError where
            it does not cover the controller).
        sensing: contact sensing on this controller's robot and constraint
            (:class:`cjik.sensing.ContactSensing`), fed by :meth:`feel`; None (default):
            no sensing, the controller as without it.
        reaction: what a detection does (:class:`cjik.sensing.ContactReaction`, on this
            controller's constraint; needs ``sensing``); None: detect and report only.

    Attributes:
        sensing_irregular, sensing_restarts: how many torque samples came at an interval
            outside [0.5, 1.5] × the sensor's period, and how many after a gap that
            restarted the sensing (:meth:`feel`).
    """

    def __init__(
        self,
        robot: Robot,
        constraint: InsertionConstraint,
        solver: str | Solver = "qp",
        period: float = 1 / 40,
        command_timeout: float | None = None,
        options: TeleopOptions | None = None,
        solver_options: dict | None = None,
        clearance: Clearance | None = None,
        compiled: bool | None = None,
        sensing: ContactSensing | None = None,
        reaction: ContactReaction | None = None,
        **option_fields: object,
    ) -> None:
        if options is None:
            known = {f.name for f in fields(TeleopOptions)}
            unknown = sorted(set(option_fields) - known)
            if unknown:
                raise InvalidInputError(
                    f"unknown Teleop option(s) {', '.join(unknown)}; valid: {', '.join(sorted(known))}"
                )
            if command_timeout is not None:
                option_fields["command_timeout"] = command_timeout
            options = TeleopOptions(**option_fields)  # type: ignore[arg-type]
        elif option_fields or command_timeout is not None:
            raise InvalidInputError("give either options= or option keywords, not both")
        self.options = options
        self.robot = robot
        self.constraint = constraint
        if isinstance(solver, str):
            solver = make_solver(solver, robot, constraint, **(solver_options or {}))
        elif solver_options:
            raise InvalidInputError("solver_options apply to a solver given by name")
        if solver.constraint is not constraint:
            raise InvalidInputError("the solver was built for another constraint")
        self.solver = solver
        self.period = as_positive(period, "period")
        self.law = PoseLaw(options.kp, options.ko)
        sup = options.supervisor
        self.supervisor = (
            None
            if sup is None or sup is False
            else Supervisor(SupervisorOptions() if sup is True else sup)
        )
        if clearance is not None and not isinstance(clearance, Clearance):
            raise InvalidInputError(f"clearance must be a cjik.Clearance, got {clearance!r}")
        self.clearance = clearance
        if self.supervisor is not None and clearance is not None:
            self.supervisor.attach_clearance(clearance)
        self.sensing, self.reaction = _sensing_parts(constraint, sensing, reaction)
        self._force: LateralForce | None = None  # the latest estimate (Contact.force)
        self._peak: LateralForce | None = None  # the largest of the contact felt last
        self._was_felt = False  # the detector saw a contact at the last report
        self._felt: float | None = None  # the last torque sample's time [s]
        self.sensing_irregular = self.sensing_restarts = 0
        self._settling = 0.0  # [s] the reaction has held (_settled)
        self._held = False  # the reaction holds and the link has settled
        self._segment = _segment(robot, constraint)  # (start, end) in the body frame, or None
        self._segment_length = (
            math.nan
            if self._segment is None
            else float(np.linalg.norm(self._segment[1] - self._segment[0]))
        )
        lower, upper = robot.position_limits
        self._span = np.where(np.isfinite(upper - lower), upper - lower, np.inf)
        self._cycle: CompiledCycle | None = None
        if compiled is None or compiled:
            if cycle.eligible(robot, constraint, solver):
                self._cycle = CompiledCycle(robot, constraint, self.law, options, self._segment)
            elif compiled:
                why = cycle.status()
                raise InvalidInputError(
                    "the compiled teleop cycle does not cover this controller"
                    + ("" if why == "available" else f" ({why})")
                )
        o = options
        self._deadband_list = [o.deadband * o.max_linear] * 3 + [o.deadband * o.max_angular] * 3
        self._scales_list = [o.linear_scale] * 3 + [o.angular_scale] * 3
        self._q: np.ndarray | None = None
        self.state = State.IDLE

    @property
    def compiled(self) -> bool:
        """Whether the compiled cycle runs this controller's cycle (:mod:`cjik.teleop.cycle`)."""
        return self._cycle is not None

    @property
    def reference(self) -> pin.SE3:
        """The reference pose the pose law tracks (world frame)."""
        self._check_reset()
        return self._get_reference()

    def _get_reference(self) -> pin.SE3:
        if self._cycle is not None:
            return pin.SE3(self._cycle.kernel.reference())
        return pin.SE3(self._reference)

    def _set_reference(self, pose: pin.SE3) -> None:
        if self._cycle is not None:
            self._cycle.kernel.set_reference(np.ascontiguousarray(pose.homogeneous))
        else:
            self._reference = pin.SE3(pose)

    @property
    def operator_twist(self) -> np.ndarray:
        """The operator's twist after deadband, scaling, locks and smoothing (world axes)."""
        self._check_reset()
        return self._smooth.copy()

    # -- operator input ---------------------------------------------------------------------
    @property
    def deadman(self) -> bool:
        """The operator's enable as last commanded (False until a command holds it)."""
        return self._deadman

    def reset(self, q: npt.ArrayLike, opening: npt.ArrayLike | None = None) -> None:
        """Engage the constraint at q (the opening at ``opening``, default where the link
        is), anchor the reference there, forget every command; state ``idle``.

        With a contact reaction: after a reaction moved the opening, ``reset(q)`` (the
        operator's reset, no ``opening``) keeps the engagement — the opening where the
        reaction moved it, the plate — and the reaction resumes (following); the sensing
        runs on. ``reset(q, opening)`` is a new registration: the reaction and the sensing
        start afresh (nothing moved, no detections)."""
        q = self.robot.check_q(q)
        reaction = self.reaction
        moved = (
            reaction is not None
            and opening is None
            and self.constraint.engaged
            and bool(np.any(reaction.moved))
        )
        if not moved:
            self.constraint.reset()
            self.constraint.engage(q, opening=opening)
        if reaction is not None:
            if opening is None:
                reaction.resume()
            else:
                reaction.reset()
            if not moved:  # a new registration: the height is read as measured from here
                reaction.registered()
            q = reaction.reading(q)
            bound_height(reaction, self.solver, self.supervisor)
        if self.sensing is not None and opening is not None:
            self.sensing.reset()
            self._felt, self._force, self._peak, self._was_felt = None, None, None, False
        reset = getattr(self.solver, "reset", None)
        if callable(reset):
            reset()
        if self.supervisor is not None:
            self.supervisor.reset(self.robot, self.period, self.constraint)
        self._q = q
        self._anchor = self.robot.ee_pose(q)
        self._set_reference(self._anchor)
        if self._cycle is not None:
            self._cycle.sync_opening(self.constraint)
        self._twist_in = np.zeros(6)  # the operator's latest twist (world axes, processed)
        self._frame = "world"
        self._raw = np.zeros(6)
        self._processed = np.zeros(6)  # _raw through deadband, locks, scaling and clipping
        self._clip: Limit | None = None  # the clipping of _raw, reported while it holds
        self._stamp = -math.inf  # the last command's stamp
        self._received: float | None = None  # its stamp, for staleness
        self._deadman = False
        self._goal: pin.SE3 | None = None
        self._smooth = np.zeros(6)
        self._v_last = np.zeros(6)  # the twist the reference follows
        self._halt_from: np.ndarray | None = None
        self._halt_elapsed = 0.0
        self._now: float | None = None
        self._singular_hold = False
        self._k = 0
        self._qdot = np.zeros(self.robot.nv)  # the last command sent: the previous speeds
        self._limits: list[Limit] = []  # this cycle's, for TeleopStep.limits
        self.state = State.IDLE

    def command(
        self,
        twist: npt.ArrayLike,
        stamp: float,
        frame: str = "world",
        deadman: bool = True,
    ) -> bool:
        """An operator twist [v; ω] (6,) [m/s, rad/s], at time ``stamp`` [s] (the clock of
        :meth:`update`'s ``now``), in ``frame``: ``"world"`` (world-aligned), ``"tool"`` (the
        end effector's axes) or ``"insertion"`` (F_r's axes). ``deadman``: the operator's
        enable. Returns False (and changes nothing) for a command older than the last one.

        Raises:
            InvalidInputError: NaN, infinite or wrong-shaped input, an unknown frame (the
                previous command stays in place).
        """
        self._check_reset()
        twist = _vector(twist, 6, "twist")  # (the bridge's float64 six: no copy)
        if type(stamp) is not float or not math.isfinite(stamp):
            stamp = as_finite(stamp, "stamp")
        if frame not in FRAMES:
            raise InvalidInputError(f"unknown frame {frame!r}; valid: {', '.join(FRAMES)}")
        if not isinstance(deadman, (bool, np.bool_)):
            raise InvalidInputError(f"deadman must be True or False, got {deadman!r}")
        if stamp < self._stamp:
            return False
        self._stamp = self._received = stamp
        self._raw, self._frame = twist.copy(), frame
        self._process(twist)
        self._goal = None
        self._press(bool(deadman))
        return True

    def target(self, pose: pin.SE3, stamp: float, deadman: bool = True) -> bool:
        """A pose goal (world frame) at time ``stamp``: the reference moves to it at the
        operator's largest speeds (``max_linear``, ``max_angular``), the pose law follows.
        Returns False for a goal older than the last command."""
        self._check_reset()
        if not isinstance(pose, pin.SE3):
            raise InvalidInputError(f"pose must be a pinocchio.SE3, got {type(pose).__name__}")
        if not (np.all(np.isfinite(pose.translation)) and np.all(np.isfinite(pose.rotation))):
            raise InvalidInputError("pose is not finite")
        stamp = as_finite(stamp, "stamp")
        if stamp < self._stamp:
            return False
        self._stamp = self._received = stamp
        self._goal = pin.SE3(pose)
        self._raw = np.zeros(6)
        self._process(self._raw)
        self._press(bool(deadman))
        return True

    def _press(self, deadman: bool) -> None:
        if deadman and not self._deadman and self.state not in (State.STOPPED, State.CONTACT):
            self._anchor_here()  # re-pressed: start from where the arm is, no jump
        self._deadman = deadman

    # -- contact: the joint torques ---------------------------------------------------------
    def feel(self, q: npt.ArrayLike, qdot: npt.ArrayLike, tau: npt.ArrayLike, t: float) -> bool:
        """One joint-torque sample at the sensor's rate: the measured q, q̇ (nv,) and the
        measured joints' torques τ [N·m] (``sensing.joints``' order) held over the interval
        that ends at time t [s]. Returns True when this sample began a contact reaction:
        the caller stops the drives at once (the held command zero, a position reference on
        the measured position); the next :meth:`update` goes on with it.

        Rules: the sample goes to :meth:`cjik.sensing.ContactSensing.update` (the observer
        and the detector), whose discrete form assumes the sensor's period ``sensing.dt``
        between samples. A sample whose interval from the last one is outside [0.5, 1.5] ×
        dt (a lost, late or repeated sample) is taken as it is and counted
        (:attr:`sensing_irregular`): the error it brings is the momentum's change over the
        missing part, small at rest and at steady speeds. After a gap of more than
        :data:`RESTART_GAP` × dt (the stream paused) the sensing starts again at this
        sample (:meth:`cjik.sensing.ContactSensing.reset`: the observer restarts, the
        detector releases; :attr:`sensing_restarts`). A detection that begins with a
        reaction configured, the constraint engaged and the supervisor not stopped: the
        force is estimated, :meth:`cjik.sensing.ContactReaction.trigger` (with the
        clearance model's gap-opening direction, ``sensing.away``), and if the reaction
        starts the state becomes ``contact``, the reference stops where the arm is (the
        measured pose of this sample: the lead it had is dropped, so the pose law does not
        push on) and the previous command is taken as zero (the drives stopped).

        Raises:
            InvalidInputError: no sensing, not reset, non-finite or wrongly shaped q, q̇,
                τ or t, or a sample older than the last one.
        """
        self._check_reset()
        sensing = self.sensing
        if sensing is None:
            raise InvalidInputError("this Teleop has no contact sensing (give sensing=)")
        nv = self.robot.nv
        q = _vector(q, nv, "q")
        qdot = _vector(qdot, nv, "qdot")
        tau = _vector(tau, len(sensing.joints), "tau (the measured joints' torques)")
        if self.reaction is not None:
            q = self.reaction.reading(q)
        if type(t) is not float or not math.isfinite(t):
            t = as_finite(t, "t")
        last = self._felt
        if last is not None and t < last:
            raise InvalidInputError(
                f"torque sample at t = {t!r} s is older than the last one ({last!r} s)"
            )
        self._felt = t
        if last is not None:
            interval = t - last
            if interval > RESTART_GAP * sensing.dt:  # the stream paused: start again
                sensing.reset()
                self.sensing_restarts += 1
            elif not 0.5 * sensing.dt <= interval <= 1.5 * sensing.dt:
                self.sensing_irregular += 1
        sensing.update(q, qdot, tau, t)
        reaction = self.reaction
        if (
            not sensing.rising
            or reaction is None
            or not self.constraint.engaged
            or self.state is State.STOPPED
        ):
            return False
        force = sensing.estimate(q)
        if not reaction.trigger(force, q, sensing.away):
            return False
        self._force = force
        self._settling, self._held = 0.0, False
        self.state = State.CONTACT
        self._q = q
        self._anchor_here()
        self._qdot = np.zeros(nv)
        return True

    # -- one control cycle --------------------------------------------------------------------
    def update(self, q_measured: npt.ArrayLike, now: float) -> TeleopStep:
        """Joint speeds for the measured q at time ``now`` [s] (module docstring). With a
        contact reaction, q is read and θ̇ sent through its height correction
        (:meth:`cjik.sensing.ContactReaction.reading`, :meth:`~cjik.sensing.ContactReaction.command`)."""
        step = self._update(q_measured, now)
        if self.sensing is not None and step.contact is None:
            assert self._q is not None
            step.contact = self._contact_now(step.state, self._q)
        if self.reaction is not None:
            step.qdot = self.reaction.command(step.qdot, self.period)
        return step

    def _update(self, q_measured: npt.ArrayLike, now: float) -> TeleopStep:
        self._check_reset()
        if type(now) is not float or not math.isfinite(now):
            now = as_finite(now, "now")
        q = np.asarray(q_measured, dtype=float)
        if q.shape != (self.robot.nv,):
            raise InvalidInputError(f"q_measured must have shape ({self.robot.nv},), got {q.shape}")
        if self.reaction is not None:
            q = self.reaction.reading(q)
        if self._cycle is not None:
            self._cycle.sync_opening(self.constraint)
        dt = self.period if self._now is None else min(max(now - self._now, 0.0), 4 * self.period)
        self._now = now
        self._q = q
        self._k += 1
        self._limits = []
        if self.state is State.STOPPED:
            return self._stopped(q)
        if not all_finite(q):
            return self._supervise(q, None, np.zeros(6), 1.0, "measured q is not finite")
        if self.state is State.CONTACT:
            step = self._react(q, dt)
            if step is not None:
                return step

        stale = self._received is None or now - self._received > self.options.command_timeout
        active = self._deadman and not stale
        twist_in = self._operator_twist(q, dt) if active else np.zeros(6)
        if not active:
            self._limits.extend(self._inactive(now, stale))
        why = ""
        if not active and (self.state is State.FOLLOWING or self.state is State.HALTING):
            why = "command stale" if stale else ("deadman released" if not self._deadman else "")
            twist_in = self._halt(dt)
            reading = self._height_reading
            if twist_in is None and not can_stop(self.robot, q, self.period, self._qdot, reading):
                self._anchor_here()  # the acceleration bounds: ū = 0, decelerate as they allow
                twist_in = np.zeros(6)
            if twist_in is None:  # the ramp is over: hold, and start from here next time
                self.state = State.IDLE
                self._anchor_here()
                return self._hold(q, f"halted ({why})" if why else "")
            self.state = State.HALTING
        elif active:
            self.state = State.FOLLOWING
            self._halt_from = None
        else:
            self._anchor_here()
            return self._hold(q, "no command" if stale else "")
        return self._follow(q, twist_in, dt, why)

    def _react(self, q: np.ndarray, dt: float) -> TeleopStep | None:
        """A cycle in ``contact``: the reaction advances by dt (the opening moves), then a
        zero twist towards the held reference is solved (the link follows the opening;
        the supervisor watches the axis against the opening's path) — zero speeds while
        the reaction holds, once the link has settled on the opening (:meth:`_settled`).
        None when the reaction is over and the link settled (a re-registration: following
        again), the state then ``idle`` with the reference at the measured pose: the cycle
        goes on as the operator commands."""
        reaction, sensing = self.reaction, self.sensing
        assert reaction is not None and sensing is not None
        reaction.step(dt, sensing.contact, sensing)
        anew = reaction.reread(q)
        if anew is not None:  # the height read anew: the held pose moves with the tool's model
            q, moved = anew
            self._q = q
            bound_height(reaction, self.solver, self.supervisor)
            held = self._get_reference()
            self._set_reference(pin.SE3(held.rotation, held.translation + moved))
        moving = reaction.state in MOVING
        # once holding and settled it stays so: a reflex that yielded to the rim left the
        # link where the rim pushed it, not to be pulled back onto the opening
        self._held = self._held and not moving
        settled = not moving and (self._held or self._settled(q, dt))
        self._held = settled and reaction.state == "holding"
        if reaction.following and settled:
            self.state = State.IDLE
            self._anchor_here()
            return None
        if self._cycle is not None:
            self._cycle.sync_opening(self.constraint)  # (the reaction moved it)
        contact = self._contact_now(State.CONTACT, q)
        assert contact is not None
        text = contact.describe()
        self._limits.append(Limit("contact", margin=contact.magnitude, scale=0.0, text=text))
        if settled:  # (holding): still, or yielding to a contact still felt
            step = self._yield(q, text)
        else:
            u, distance, _, _ = self._lead(q, np.zeros(6), dt)
            solution = self.solver.solve(q, u, self.period, previous=self._qdot)
            watched = self._path_distance(q)
            step = self._supervise(q, solution, u, 0.0, text, distance, watched=watched)
        step.contact = contact
        return step

    def _settled(self, q: np.ndarray, dt: float) -> bool:
        """Once the reaction's opening has stopped moving (holding, or a re-registration
        done): the link has reached it (its axis distance within :data:`SETTLE_DISTANCE`),
        or at once while the contact is still felt or when the opening did not move, and
        after :data:`SETTLE_TIME` at most. The link follows the moving opening with a lag of
        about a millimetre; the rest of that planned move, away from the rim, is finished
        first (the zero twist solved as while it moved), then the arm holds with zero
        speeds, or follows the operator again after a re-registration — with the opening
        on the link axis, so that the supervisor's axis-distance rule is kept."""
        reaction, sensing = self.reaction, self.sensing
        assert reaction is not None and sensing is not None
        self._settling += dt
        if sensing.contact or reaction.shift == 0.0 or self._settling > SETTLE_TIME:
            return True
        return _axis_distance(self.constraint, q) <= SETTLE_DISTANCE

    def _path_distance(self, q: np.ndarray) -> float:
        """The link axis's distance from the reaction's path
        (:meth:`cjik.sensing.ContactReaction.path_distance`) [m]: the supervisor's
        axis-distance rule watches it during a reaction."""
        reaction = self.reaction
        assert reaction is not None
        return reaction.path_distance(q) if all_finite(q) else math.nan

    def _contact_now(self, state: State, q: np.ndarray) -> Contact | None:
        """The contact report of this cycle (:class:`Contact`): None when the detector sees
        none and no reaction is in progress; the force re-estimated at q while it sees one."""
        sensing, reaction = self.sensing, self.reaction
        assert sensing is not None
        if not sensing.contact and state is not State.CONTACT:
            return None
        if sensing.contact and self.constraint.engaged and all_finite(q):
            latest = sensing.estimate(q)
            peak = self._peak
            if not self._was_felt or peak is None or latest.magnitude > peak.magnitude:
                self._peak = latest  # (a new contact starts its own peak)
            self._force = latest
        self._was_felt = bool(sensing.contact)
        force = self._force if sensing.contact else (self._peak or self._force)
        if force is None:
            return None
        return Contact(
            force=np.array(force.force, dtype=float),
            magnitude=float(force.magnitude),
            direction=float(force.direction),
            detected=bool(sensing.contact),
            reaction="" if reaction is None else reaction.state,
            opening_moved=0.0 if reaction is None else float(np.linalg.norm(reaction.moved)),
        )

    def _follow(self, q: np.ndarray, twist_in: np.ndarray, dt: float, why: str) -> TeleopStep:
        """The reference moved by the last cycle's twist over dt, the pose law, the
        slow-downs."""
        u, distance, depth, sigma = self._lead(q, twist_in, dt)
        solution = self.solver.solve(q, u, self.period, previous=self._qdot)
        if solution.status in (Status.FAILED, Status.INFEASIBLE):
            self._v_last = np.zeros(6)
            return self._supervise(q, solution, u, 0.0, solution.message, distance)
        scale, reasons = self._slowdowns(q, solution, depth, sigma)
        if scale < 1.0:  # the twist and the reference's lead, both scaled
            u = self._rescale(q, twist_in, scale)
            solution = self.solver.solve(q, u, self.period, previous=self._qdot)
        self._v_last = scale * twist_in  # what the reference follows until the next cycle
        message = "; ".join([r for r in (why, *reasons) if r]) if why or reasons else ""
        return self._supervise(q, solution, u, scale, message, distance)

    def _lead(
        self, q: np.ndarray, twist_in: np.ndarray, dt: float
    ) -> tuple[np.ndarray, float, float, float]:
        """The reference moved by the last cycle's twist over dt and capped to lead the
        measured pose by max_lead; ū = twist + K (X_ref ⊖ X) (eq. 21-22, the twist fed
        forward). Returns (ū, the axis distance, the depth and σ_min(J_r) at q; NaN: the
        solution's)."""
        c = self._cycle
        if c is not None:
            c.lead(q, self._v_last, dt, twist_in, c.out)
            u = c.out[:6].copy()
            _, _, _, _, _, _, distance, depth, sigma = c.out.tolist()
            return u, distance, depth, sigma
        pose = self.robot.ee_pose(q)
        ref = pin.SE3(self._reference)
        ref.translation = ref.translation + self._v_last[:3] * dt
        ref.rotation = pin.exp3(self._v_last[3:] * dt) @ ref.rotation
        self._reference = _capped(ref, pose, self.options.max_lead)
        self._pose = pose
        u = self.law(pose, self._reference, twist_in[:3], twist_in[3:])
        depth = math.nan if self._segment is None else _depth(self.constraint, q, self._segment)
        return u, _axis_distance(self.constraint, q), depth, math.nan

    def _rescale(self, q: np.ndarray, twist_in: np.ndarray, scale: float) -> np.ndarray:
        """The reference a fraction ``scale`` of the way from the pose, ū for scale · twist."""
        c = self._cycle
        if c is not None:
            c.rescale(scale, twist_in, c.out)
            return c.out[:6].copy()
        pose = self._pose
        self._reference = _between(pose, self._reference, scale)
        twist = scale * twist_in
        return self.law(pose, self._reference, twist[:3], twist[3:])

    def _process(self, raw: np.ndarray) -> None:
        """The raw command through deadband, locks, scaling and clipping (in its frame), once
        per command; the clipping is reported every cycle it holds. (On Python floats: six
        numbers, a NumPy call each would cost more than the arithmetic.)"""
        o = self.options
        x = [
            0.0 if lock or abs(v) < band else v * scale
            for v, band, lock, scale in zip(
                raw.tolist(), self._deadband_list, o.locks, self._scales_list, strict=True
            )
        ]
        linear, angular = math.hypot(x[0], x[1], x[2]), math.hypot(x[3], x[4], x[5])
        ratio = max(linear / o.max_linear, angular / o.max_angular)
        self._clip = None if ratio <= 1.0 else self._clip_limit(ratio)
        if linear > o.max_linear:
            x[0:3] = [v * (o.max_linear / linear) for v in x[0:3]]
        if angular > o.max_angular:
            x[3:6] = [v * (o.max_angular / angular) for v in x[3:6]]
        self._processed = np.array(x)

    def _operator_twist(self, q: np.ndarray, dt: float) -> np.ndarray:
        """The operator's twist in world axes — towards the goal, or the processed command
        (:meth:`_process`) — then acceleration-limited."""
        o = self.options
        if self._goal is not None:
            world = self._towards_goal(dt)
        else:
            if self._clip is not None:
                self._limits.append(self._clip)
            world = self._to_world(q, self._processed)
        if self._cycle is not None:  # the same ramp, compiled (cjik.teleop.cycle.ramp)
            need = cycle.ramp(
                world, self._smooth, o.max_linear_accel, o.max_angular_accel, float(dt)
            )
            self._note_ramp(need)
            return self._smooth.copy()
        target, smooth = world.tolist(), self._smooth.tolist()
        if target == smooth:  # (steady: nothing to ramp)
            return self._smooth.copy()
        # the change limited in norm (not per component: a straight command stays straight);
        # on Python floats: six numbers
        change = [a - b for a, b in zip(target, smooth, strict=True)]
        for part, cap in (
            (slice(0, 3), o.max_linear_accel * dt),
            (slice(3, 6), o.max_angular_accel * dt),
        ):
            norm = math.hypot(*change[part])
            if norm > cap:
                change[part] = [x * (cap / norm) for x in change[part]]
        smooth = [a + b for a, b in zip(smooth, change, strict=True)]
        self._smooth = np.array(smooth)
        lag = [a - b for a, b in zip(target, smooth, strict=True)]
        self._note_ramp(
            max(
                math.hypot(*lag[0:3]) / o.max_linear_accel,
                math.hypot(*lag[3:6]) / o.max_angular_accel,
            )
        )
        return self._smooth.copy()

    def _towards_goal(self, dt: float) -> np.ndarray:
        """The twist that brings the reference to the goal: the largest speed that can still
        brake at the acceleration limits (√(2 a d)), capped by max_linear / max_angular and
        by what reaches the goal in one period."""
        o, goal = self.options, self._goal
        assert goal is not None
        ref = self._get_reference()  # where it will be after this cycle's advance:
        p = ref.translation + self._v_last[:3] * dt
        R = pin.exp3(self._v_last[3:] * dt) @ ref.rotation
        twist = np.zeros(6)
        for part, error, vmax, amax in (
            (slice(0, 3), goal.translation - p, o.max_linear, o.max_linear_accel),
            (slice(3, 6), pin.log3(goal.rotation @ R.T), o.max_angular, o.max_angular_accel),
        ):
            distance = float(np.linalg.norm(error))
            if distance > 0.0:
                speed = min(vmax, math.sqrt(2.0 * amax * distance), distance / self.period)
                twist[part] = error * (speed / distance)
        return twist

    def _to_world(self, q: np.ndarray, twist: np.ndarray) -> np.ndarray:
        if self._frame == "world":
            return twist
        R = (
            self.robot.ee_pose(q).rotation
            if self._frame == "tool"
            else self.constraint.pose(q).rotation
        )
        return np.r_[R @ twist[:3], R @ twist[3:]]

    def _halt(self, dt: float) -> np.ndarray | None:
        """The halting ramp of the operator's twist: linear to zero over halt_time."""
        if self._halt_from is None:
            self._halt_from, self._halt_elapsed = self._smooth.copy(), 0.0
        self._halt_elapsed += dt
        s = 1.0 - self._halt_elapsed / self.options.halt_time
        if s <= 0.0 or not np.any(self._halt_from):
            self._halt_from, self._smooth = None, np.zeros(6)
            return None
        self._smooth = s * self._halt_from
        return self._smooth.copy()

    # -- the slow-downs -----------------------------------------------------------------------
    def _slowdowns(
        self, q: np.ndarray, solution: Solution, depth: float, sigma: float
    ) -> tuple[float, list[str]]:
        """The common factor for the singularity, range-end and depth slow-downs (σ_min(J_r)
        at q: ``sigma``, or the solution's when NaN)."""
        o, T = self.options, self.period
        qdot = solution.qdot
        sigma_next, depth_next, s_worst, worst = self._next(q, qdot)
        scales, reasons = [1.0], []
        # singularity: σ_min(J_r) at q⁺, slowed only if the step goes towards it; after a
        # halt, towards it stays blocked until σ_min rises past singular_halt × hysteresis
        if sigma != sigma:
            sigma = solution.sigma_min
        if self._singular_hold and sigma > o.singular_halt * o.singular_hysteresis:
            self._singular_hold = False
        if sigma_next < sigma:
            s = (
                0.0
                if self._singular_hold
                else (sigma_next - o.singular_halt) / (o.singular_slow - o.singular_halt)
            )
            if s < 1.0:
                scales.append(max(0.0, s))
                reasons.append(f"near a singularity (σ_min(J_r) = {sigma:.3g})")
                self._limits.append(Limit(
                    "singularity", margin=sigma_next, scale=max(0.0, s),
                    text=f"σ_min(J_r) {sigma_next:.3g} at q + θ̇T (slowing from "
                    f"{o.singular_slow:g}, halting at {o.singular_halt:g})",
                ))  # fmt: skip
                self._singular_hold = self._singular_hold or s <= 0.0
        # range ends: distance to the end each joint moves towards, in fractions of range
        if s_worst < 1.0:
            scales.append(s_worst)
            reasons.append(f"{self.robot.joint_names[worst]} near its range end")
            self._note_range_ends(q, qdot, _range_scales(self, q + qdot * T, qdot))
        # insertion depth inside the segment
        if self._segment is not None:
            length = self._segment_length
            change = depth_next - depth
            limit = length - o.depth_margin if change > 0 else o.depth_margin
            if change != 0.0 and (depth_next - limit) * np.sign(change) > 0:
                room = max(0.0, (limit - depth) * np.sign(change))
                scales.append(min(1.0, room / abs(change)))
                reasons.append(f"insertion depth {1e3 * depth:.1f} mm at its limit")
                side = "end" if change > 0 else "start"
                self._limits.append(Limit(
                    "insertion_depth", margin=room, scale=min(1.0, room / abs(change)),
                    text=f"the opening {1e3 * depth:.1f} mm along the inserted link, "
                    f"{1e3 * room:.1f} mm from its limit {1e3 * o.depth_margin:g} mm inside "
                    f"the segment's {side}",
                ))  # fmt: skip
        # the true clearance: slowed only if the step brings the arm towards the rim
        if self.clearance is not None:
            now, after = self.clearance.distance(q), self.clearance.distance_after(q, qdot, T)
            if after < now:
                s = (after - o.clearance_halt) / (o.clearance_slow - o.clearance_halt)
                if s < 1.0:
                    scales.append(max(0.0, s))
                    reasons.append(f"clearance {1e3 * now:.2f} mm to the rim")
                    self._limits.append(Limit(
                        "clearance", margin=after, scale=max(0.0, s),
                        text=f"the arm {1e3 * after:.2f} mm from the opening's rim at q + θ̇T "
                        f"(slowing from {1e3 * o.clearance_slow:g} mm, halting at "
                        f"{1e3 * o.clearance_halt:g} mm)",
                    ))  # fmt: skip
        return min(scales), reasons

    def _next(self, q: np.ndarray, qdot: np.ndarray) -> tuple[float, float, float, int]:
        """At q⁺ = q + θ̇T: σ_min(J_r), the depth, the smallest range-end factor and its
        joint (−1: none below 1)."""
        c = self._cycle
        if c is not None:
            c.next(q, qdot, self.period, c.after)
            sigma, depth, s, j = c.after.tolist()
            return sigma, depth, s, int(j)
        q_next = q + qdot * self.period
        sigma = self.solver.sigma_min_at(q_next)
        depth = (
            math.nan if self._segment is None else _depth(self.constraint, q_next, self._segment)
        )
        s_range = _range_scales(self, q_next, qdot)
        j = int(np.argmin(s_range))
        return sigma, depth, float(s_range[j]), (j if s_range[j] < 1.0 else -1)

    # -- the reasons (TeleopStep.limits): reports of what the cycle computed, no control --------
    def _inactive(self, now: float, stale: bool) -> list[Limit]:
        """Why the operator's motion is halting or held: no command yet, a stale stream
        (margin: the last command's age [s]), the deadman released."""
        if self._received is None:
            return [Limit("no_command", scale=0.0, text="no command received yet")]
        out = []
        if stale:
            age = now - self._received
            out.append(Limit(
                "stale_command", margin=age,
                text=f"no command since {self._received:.3f} s (timeout "
                f"{self.options.command_timeout:g} s)",
            ))  # fmt: skip
        if not self._deadman:
            out.append(Limit("deadman", text="deadman released"))
        return out

    def _clip_limit(self, ratio: float) -> Limit:
        """The operator's command ``ratio`` × beyond max_linear / max_angular: clipped."""
        o = self.options
        return Limit(
            "operator_speed", margin=ratio, scale=1.0 / ratio,
            text=f"command {ratio:.3g} × the largest ({o.max_linear:g} m/s, "
            f"{o.max_angular:g} rad/s): clipped",
        )  # fmt: skip

    def _note_ramp(self, need: float) -> None:
        """The smoothed twist still behind the command: ``need`` [s], the time the
        acceleration limits need to close the gap, max(‖Δv‖ / a_lin, ‖Δω‖ / a_ang) (the
        margin)."""
        o = self.options
        if need > 1e-6:  # (a change inside the limit leaves only round-off)
            self._limits.append(Limit(
                "acceleration", margin=need,
                text=f"the twist ramping at {o.max_linear_accel:g} m/s², "
                f"{o.max_angular_accel:g} rad/s² ({need:.2f} s to the command)",
            ))  # fmt: skip

    def _note_range_ends(self, q: np.ndarray, qdot: np.ndarray, s_range: np.ndarray) -> None:
        """Every joint the range-end slow-down scales (margin: the fraction of its range
        left at the measured q to the end it moves towards)."""
        lower, upper = self.robot.position_limits
        flipper = self.robot.flipper_index
        for j in np.flatnonzero(s_range < 1.0):
            end, room = ("upper", upper[j] - q[j]) if qdot[j] > 0 else ("lower", q[j] - lower[j])
            size = f"{1e3 * room:.1f} mm" if j == flipper else f"{math.degrees(room):.2f}°"
            name = self.robot.joint_names[j]
            self._limits.append(Limit(
                "range_end", name, margin=float(room / self._span[j]), scale=float(s_range[j]),
                text=f"{name} at {100 * room / self._span[j]:.1f} % of its range from its "
                f"{end} end ({size})",
            ))  # fmt: skip

    def _note_solution(self, solution: Solution, lower: np.ndarray, upper: np.ndarray) -> None:
        """The joints the solver holds on a step bound (margin: the bound [rad/s, m/s]),
        and a solve that failed (zero output)."""
        if solution.status in (Status.FAILED, Status.INFEASIBLE):
            text = f"{solution.status.value}: {solution.message}" if solution.message else ""
            self._limits.append(Limit("solver", scale=0.0, text=text or solution.status.value))
        names = self.robot.joint_names
        accel = self.robot.acceleration_limits * self.period
        for name in solution.active_bounds:
            j = names.index(name)
            x = float(solution.qdot[j])
            bound = float(upper[j] if abs(upper[j] - x) <= abs(x - lower[j]) else lower[j])
            flipper = self.robot.flipper if j == self.robot.flipper_index else None
            # the acceleration bound θ̇⁻ ± a T, when it is the one that binds
            what = (
                "acceleration bound"
                if math.isfinite(accel[j])
                and abs(abs(bound - float(self._qdot[j])) - float(accel[j])) <= 1e-9
                else "speed bound"
            )
            size = (
                f"{math.degrees(bound):.3g}°/s"
                if flipper is None
                else f"{1e3 * bound:.3g} mm/s: {math.degrees(flipper.speed_limit):g}°/s of the "
                "flipper angle over a period"
            )
            self._limits.append(Limit(
                "speed_bound", name, margin=bound,
                text=f"{name} on its {what} {size} (tracking reduced)",
            ))  # fmt: skip

    # -- output --------------------------------------------------------------------------------
    def _supervise(
        self,
        q: np.ndarray,
        solution: Solution | None,
        u: np.ndarray,
        scale: float,
        message: str,
        distance: float | None = None,
        watched: float | None = None,
    ) -> TeleopStep:
        """The step of a solve, through the supervisor; ``watched``: the axis distance
        the supervisor's rule sees instead of ``distance`` (a reaction's path)."""
        qdot = np.zeros(self.robot.nv) if solution is None else solution.qdot
        if distance is None:
            distance = _axis_distance(self.constraint, q)
        if self.supervisor is not None:
            seen = distance if watched is None else watched
            qdot, state = self.supervisor.step(self._k, self._now or 0.0, q, seen, solution)
            if state == "stop":
                self.state = State.STOPPED
                event = self.supervisor.stop_event
                message = (
                    f"stopped by the supervisor: {event.rule} ({event.detail})" if event else ""
                )
                self._limits.append(Limit("supervisor_stop", scale=0.0, text=message))
        if not all_finite(q):
            q_target = np.full(self.robot.nv, np.nan)
        else:
            if self._cycle is None or solution is None or solution.status is not Status.OK:
                # (the compiled step verifies its bounds: with none active, nothing to clip)
                lower, upper = self._step_bounds(q)
                qdot = np.clip(qdot, lower, upper)  # (already inside: the solvers keep them)
                if solution is not None and self.state is not State.STOPPED:
                    self._note_solution(solution, lower, upper)
            q_target = q + qdot * self.period
        self._qdot = qdot if all_finite(qdot) else np.zeros(self.robot.nv)
        return TeleopStep(
            qdot=qdot,
            q_target=q_target,
            state=self.state,
            status=None if solution is None else solution.status,
            scale=scale,
            message=message if message else ("" if solution is None else solution.message),
            twist=u,
            solution=solution,
            axis_distance=distance,
            limits=tuple(self._limits),
        )

    def _hold(self, q: np.ndarray, message: str, qdot: np.ndarray | None = None) -> TeleopStep:
        """θ̇ = 0: the drives hold position (``qdot``: a hold that still moves, :meth:`_yield`)."""
        finite = bool(np.all(np.isfinite(q)))
        qdot = np.zeros(self.robot.nv) if qdot is None else qdot
        self._qdot = qdot
        return TeleopStep(
            qdot=qdot,
            q_target=q + qdot * self.period if finite else np.full(self.robot.nv, np.nan),
            state=self.state,
            status=None,
            scale=0.0,
            message=message,
            axis_distance=_axis_distance(self.constraint, q),
            limits=tuple(self._limits),
        )

    def _yield(self, q: np.ndarray, message: str) -> TeleopStep:
        """The reaction holds: in a contact still felt, the reflex θ̇_i = clip(K_R r_i,
        ±reflex_speed) on the measured joints (:meth:`cjik.sensing.ContactReaction.reflex`;
        the rim pushes the arm off itself), else θ̇ = 0 — inside the step's bounds (with
        acceleration limits a reflex's speed comes down at a_max, not in one step)."""
        reaction, sensing = self.reaction, self.sensing
        assert reaction is not None and sensing is not None
        if not all_finite(q):
            return self._hold(q, message)
        nv = self.robot.nv
        yielding = sensing.contact and reaction.options.reflex > 0.0
        wanted = (
            reaction.reflex(sensing.external, sensing.observer.index, nv)
            if yielding
            else np.zeros(nv)
        )
        lower, upper = self._step_bounds(q)
        qdot = np.clip(wanted, lower, upper)  # (not yielding: the bounds' slowest speeds)
        return self._hold(q, message, qdot if np.any(qdot) else None)

    def _step_bounds(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """This cycle's step bounds at q from the last command, the height read as the
        solver reads it (:attr:`cjik.solvers.Solver.height_reading`)."""
        return step_bounds(self.robot, q, self.period, self._qdot, self._height_reading)

    @property
    def _height_reading(self) -> HeightReading | None:
        """How the solver reads the flipper height (None: as measured, or a solver that
        does not say)."""
        return getattr(self.solver, "height_reading", None)

    def _stopped(self, q: np.ndarray) -> TeleopStep:
        """After the supervisor's stop: its ramp to zero (inside the bounds), then zero."""
        assert self.supervisor is not None
        distance = _axis_distance(self.constraint, q)
        qdot, _ = self.supervisor.step(self._k, self._now or 0.0, q, distance, None)
        finite = bool(np.all(np.isfinite(q)))
        self._qdot = qdot
        event = self.supervisor.stop_event
        why = f"{event.rule} ({event.detail}) at {event.t:.3f} s" if event else "its rule"
        self._limits.append(
            Limit("supervisor_stop", scale=0.0, text=f"stopped by the supervisor: {why}")
        )
        return TeleopStep(
            qdot=qdot,
            q_target=q + qdot * self.period if finite else np.full(self.robot.nv, np.nan),
            state=self.state,
            status=None,
            scale=0.0,
            message="stopped by the supervisor: reset() to go on",
            axis_distance=distance,
            limits=tuple(self._limits),
        )

    def _anchor_here(self) -> None:
        if self._q is not None and np.all(np.isfinite(self._q)):
            self._set_reference(self.robot.ee_pose(self._q))
        self._smooth = np.zeros(6)
        self._v_last = np.zeros(6)
        self._halt_from = None

    def _check_reset(self) -> None:
        if self._q is None:
            raise InvalidInputError("call Teleop.reset(q) first")


# -- helpers ----------------------------------------------------------------------------------
def _vector(value: npt.ArrayLike, size: int, name: str) -> np.ndarray:
    """``value`` as a finite float vector of ``size`` (:func:`cjik.validation.as_vector`),
    a float64 array of that shape checked without a copy (the sensor's rate)."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == (size,)
        and all_finite(value)
    ):
        return value
    return as_vector(value, size, name)


def _sensing_parts(
    constraint: InsertionConstraint,
    sensing: ContactSensing | None,
    reaction: ContactReaction | None,
) -> tuple[ContactSensing | None, ContactReaction | None]:
    """``sensing`` and ``reaction`` checked: the right types, on the controller's
    constraint, a reaction only with sensing (InvalidInputError otherwise)."""
    if sensing is not None and not isinstance(sensing, ContactSensing):
        raise InvalidInputError(f"sensing must be a cjik.sensing.ContactSensing, got {sensing!r}")
    if reaction is not None and not isinstance(reaction, ContactReaction):
        raise InvalidInputError(
            f"reaction must be a cjik.sensing.ContactReaction, got {reaction!r}"
        )
    if reaction is not None and sensing is None:
        raise InvalidInputError("a contact reaction needs contact sensing (give sensing=)")
    if sensing is not None and sensing.constraint is not constraint:
        raise InvalidInputError("the contact sensing was built for another constraint")
    if reaction is not None and reaction.constraint is not constraint:
        raise InvalidInputError("the contact reaction was built for another constraint")
    return sensing, reaction


def _between(a: pin.SE3, b: pin.SE3, s: float) -> pin.SE3:
    """The pose a fraction s of the way from a to b (s = 0: a, s = 1: b)."""
    rotation = pin.exp3(s * pin.log3(b.rotation @ a.rotation.T)) @ a.rotation
    return pin.SE3(rotation, a.translation + s * (b.translation - a.translation))


def _capped(ref: pin.SE3, pose: pin.SE3, lead: tuple[float, float]) -> pin.SE3:
    """ref moved towards pose so that it leads by at most ``lead`` = (m, rad)."""
    dp = ref.translation - pose.translation
    n = float(np.linalg.norm(dp))
    translation = pose.translation + dp * (lead[0] / n) if n > lead[0] else ref.translation
    dr = pin.log3(ref.rotation @ pose.rotation.T)
    a = float(np.linalg.norm(dr))
    rotation = pin.exp3(dr * (lead[1] / a)) @ pose.rotation if a > lead[1] else ref.rotation
    return pin.SE3(rotation, translation)


def _range_scales(teleop: Teleop, q_next: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """The range-end factor of each joint at q⁺: clip((f − halt)/(slow − halt), 0, 1), f the
    room to the end it moves towards in fractions of its range (1 for a joint at rest)."""
    o = teleop.options
    lower, upper = teleop.robot.position_limits
    with np.errstate(invalid="ignore"):
        room = np.where(qdot > 0, upper - q_next, np.where(qdot < 0, q_next - lower, np.inf))
        frac = np.where(np.isfinite(teleop._span), room / teleop._span, np.inf)
        s = (frac - o.range_halt) / (o.range_slow - o.range_halt)
    return np.clip(np.where(np.isnan(s), 1.0, s), 0.0, 1.0)


def _segment(robot: Robot, constraint: InsertionConstraint) -> tuple[np.ndarray, np.ndarray] | None:
    """(start, end) of the inserted link's axis in its body frame, None if it has none."""
    if isinstance(constraint, OpeningConstraint):
        return (
            constraint.segment_start,
            constraint.segment_start + constraint.length * constraint.direction,
        )
    try:
        return default_segment(robot, constraint.body)
    except ConstraintDefinitionError:
        return None


def _depth(
    constraint: InsertionConstraint, q: np.ndarray, segment: tuple[np.ndarray, np.ndarray]
) -> float:
    """The opening's position along the inserted link's segment [m] (0 at its start)."""
    start, end = segment
    direction = (end - start) / np.linalg.norm(end - start)
    data = constraint.robot.placements(q, constraint.robot.data)
    o_body = data.oMf[constraint.frame_id].actInv(constraint.opening)
    return float(direction @ (o_body - start))


def _axis_distance(constraint: InsertionConstraint, q: np.ndarray) -> float:
    return constraint.axis_distance(q) if np.all(np.isfinite(q)) else float("nan")
