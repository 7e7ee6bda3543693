r"""How far the operator can drive the end effector from a posture before a bound stops it.

For each of the twelve world-aligned directions — translation along ±x, ±y, ±z and
rotation about ±x, ±y, ±z — :func:`reach_along` runs a kinematic closed loop of
:class:`cjik.Teleop` (q ← q + θ̇ T, no simulator; the controller's own slow-downs, smoothing
and lead cap, exactly as in a teleoperation session) under a constant operator command in
that direction (2 cm/s or 0.1 rad/s by default), with the insertion constraint held, until

- the arm no longer progresses: its advance along the direction stays below
  ``stall_fraction`` (2 %) of the command's for ``stall_time`` (1 s) — a slow-down has
  brought it (nearly) to a stop;
- or it has gone ``linear_cap`` (0.25 m) / ``angular_cap`` (90°) — the bounds are further;
- or the supervisor stopped it, or the time ran out (``max_time``).

The reach is the end effector's displacement along the direction at that moment: (p − p₀)·d
[m] for a translation, the rotation vector of R R₀ᵀ projected on the axis [rad] for a
rotation. The bound that stopped it is read from the last step's
:attr:`cjik.teleop.TeleopStep.limits` (:class:`cjik.teleop.reasons.Limit`): the slow-down
with the smallest factor — a joint's range end (with the fraction of its range left), the
insertion depth margin, σ_min(J_r) — else a joint held on its speed bound by the solver, a
supervisor stop, a failed solve, or the solver's status where it scaled the step itself.

:func:`posture_reach` measures all twelve from one posture (:class:`PostureReach`). The
module needs the core alone (no MuJoCo): a robot computer can ask how much room its arm has.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.exceptions import InvalidInputError
from cjik.solvers import Status
from cjik.teleop.controller import State, Teleop, TeleopStep
from cjik.teleop.reasons import Limit
from cjik.validation import as_positive

MOTIONS = ("translation", "rotation")
AXES = "xyz"


@dataclass(frozen=True)
class Direction:
    """A world-aligned direction of the operator's command.

    Attributes:
        motion: "translation" (along the axis) or "rotation" (about it).
        axis: 0, 1, 2 for x, y, z (world axes).
        sign: +1 or −1.
    """

    motion: str
    axis: int
    sign: int

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS or self.axis not in (0, 1, 2) or self.sign not in (1, -1):
            raise InvalidInputError(
                f"not a direction: {self.motion!r}, {self.axis!r}, {self.sign!r}"
            )

    @property
    def name(self) -> str:
        """ "+x" … "−z" (ASCII minus): the axis with its sign."""
        return f"{'+' if self.sign > 0 else '-'}{AXES[self.axis]}"

    @property
    def unit(self) -> np.ndarray:
        """The signed world axis (3,)."""
        e = np.zeros(3)
        e[self.axis] = self.sign
        return e

    def twist(self, speed: float) -> np.ndarray:
        """The operator's command [v; ω] (6,) at ``speed`` [m/s or rad/s]."""
        out = np.zeros(6)
        out[(0 if self.motion == "translation" else 3) + self.axis] = self.sign * speed
        return out


#: the twelve directions: translations +x, −x, +y, −y, +z, −z, then rotations about them
DIRECTIONS: tuple[Direction, ...] = tuple(
    Direction(motion, axis, sign) for motion in MOTIONS for axis in range(3) for sign in (1, -1)
)


@dataclass(frozen=True)
class ReachSettings:
    """How a reach is measured. Units: m, rad, s.

    Attributes:
        linear_speed, angular_speed: the operator's constant command [m/s, rad/s].
        linear_cap, angular_cap: the reach at which the run ends without a bound [m, rad].
        stall_fraction: an advance per step below this fraction of the command's counts as
            no progress.
        stall_time: how long without progress ends the run [s].
        max_time: the longest run [s] (None: 4 × cap / speed + 10 s).
    """

    linear_speed: float = 0.02
    angular_speed: float = 0.1
    linear_cap: float = 0.25
    angular_cap: float = math.pi / 2
    stall_fraction: float = 0.02
    stall_time: float = 1.0
    max_time: float | None = None

    def __post_init__(self) -> None:
        for name in ("linear_speed", "angular_speed", "linear_cap", "angular_cap", "stall_time"):
            as_positive(getattr(self, name), name)
        as_positive(self.stall_fraction, "stall_fraction")
        if not self.stall_fraction < 1.0:
            raise InvalidInputError(f"stall_fraction must be < 1, got {self.stall_fraction!r}")
        if self.max_time is not None:
            as_positive(self.max_time, "max_time")

    def speed(self, direction: Direction) -> float:
        return self.linear_speed if direction.motion == "translation" else self.angular_speed

    def cap(self, direction: Direction) -> float:
        return self.linear_cap if direction.motion == "translation" else self.angular_cap

    def time_limit(self, direction: Direction) -> float:
        if self.max_time is not None:
            return self.max_time
        return 4.0 * self.cap(direction) / self.speed(direction) + 10.0


#: the bound kinds a reach can end at, besides the controller's Limit kinds
CAP, TIME = "cap", "time"
STRUCTURE = "structure"  #: the arm came within the margin of the scene's structure
#: Limit kinds that scale the operator's twist, in the order that names a tie
_SLOWDOWNS = ("range_end", "insertion_depth", "singularity")


@dataclass(frozen=True)
class Bound:
    """What ended a reach.

    Attributes:
        kind: a :class:`cjik.teleop.reasons.Limit` kind ("range_end", "insertion_depth",
            "singularity", "speed_bound", "supervisor_stop", "solver": a failed solve, or
            a status other than ok when no Limit names a cause), "cap" (the reach got to
            the cap), "time" (``max_time`` ran out while still moving) or "none".
        joint: the joint ("range_end", "speed_bound"), else "".
        margin: as the Limit's (range_end: the fraction of the joint's range left at the
            end of the reach; insertion_depth: the room left [m]; singularity: σ_min(J_r)
            predicted at q + θ̇T; speed_bound: the bound [rad/s, m/s]); cap: the cap [m,
            rad]; NaN where there is none.
        scale: the factor the bound applied to the operator's twist at the end (NaN: none).
        text: the controller's sentence about it ("" for cap and time).
    """

    kind: str
    joint: str = ""
    margin: float = math.nan
    scale: float = math.nan
    text: str = ""

    @classmethod
    def of(cls, limit: Limit) -> Bound:
        return cls(limit.kind, limit.joint, limit.margin, limit.scale, limit.text)


@dataclass(frozen=True)
class Reach:
    """The reach along one direction (module docstring).

    Attributes:
        direction: the command's direction.
        reach: the end effector's displacement along it when the run ended [m, rad].
        bound: what ended the run; reason: it in words ("flipper_height range end (at 1.1 %
            of its range)").
        time: the run's length [s]; steps: its control steps.
        q: the joint positions at the end (nv,).
        axis_distance: the largest distance of the opening from the link axis over the run
            [m] (the insertion constraint held).
        speed: the command [m/s, rad/s]; cap: the cap [m, rad].
    """

    direction: Direction
    reach: float
    bound: Bound
    reason: str
    time: float
    steps: int
    q: np.ndarray
    axis_distance: float
    speed: float
    cap: float

    @property
    def capped(self) -> bool:
        return self.bound.kind == CAP

    def as_dict(self) -> dict[str, object]:
        """JSON-ready (NaN → None in :func:`cjik.experiments.jsonio.dumps`)."""
        translation = self.direction.motion == "translation"
        return {
            "motion": self.direction.motion,
            "direction": self.direction.name,
            "reach": self.reach,
            "unit": "m" if translation else "rad",
            "reach_mm" if translation else "reach_deg": (
                1e3 * self.reach if translation else math.degrees(self.reach)
            ),
            "reason": self.reason,
            "bound": {
                "kind": self.bound.kind,
                "joint": self.bound.joint,
                "margin": self.bound.margin,
                "scale": self.bound.scale,
                "text": self.bound.text,
            },
            "capped": self.capped,
            "time_s": self.time,
            "steps": self.steps,
            "axis_distance_max_m": self.axis_distance,
            "command": self.speed,
            "cap": self.cap,
            "q_end": [float(x) for x in self.q],
        }


@dataclass(frozen=True)
class PostureReach:
    """The reaches from one posture.

    Attributes:
        q: the posture (nv,); joint_names: the robot's joints.
        reaches: one :class:`Reach` per direction measured (:data:`DIRECTIONS` order).
        settings: how they were measured; period: the control period [s].
    """

    q: np.ndarray
    joint_names: tuple[str, ...]
    reaches: tuple[Reach, ...]
    settings: ReachSettings = field(default_factory=ReachSettings)
    period: float = 1 / 40

    def of(self, motion: str) -> tuple[Reach, ...]:
        """The reaches of one motion ("translation" or "rotation")."""
        return tuple(r for r in self.reaches if r.direction.motion == motion)

    def smallest(self, motion: str = "translation") -> Reach | None:
        """The shortest reach of ``motion`` (None when none was measured)."""
        rows = self.of(motion)
        return min(rows, key=lambda r: r.reach) if rows else None

    def as_dict(self) -> dict[str, object]:
        """JSON-ready: the posture, the settings, every reach, the smallest of each motion."""
        s = self.settings
        out: dict[str, object] = {
            "q": [float(x) for x in self.q],
            "joint_names": list(self.joint_names),
            "period_s": self.period,
            "settings": {
                "linear_speed_m_s": s.linear_speed,
                "angular_speed_rad_s": s.angular_speed,
                "linear_cap_m": s.linear_cap,
                "angular_cap_rad": s.angular_cap,
                "stall_fraction": s.stall_fraction,
                "stall_time_s": s.stall_time,
            },
            "reaches": [r.as_dict() for r in self.reaches],
        }
        for motion in MOTIONS:
            low = self.smallest(motion)
            out[f"smallest_{motion}"] = (
                None if low is None else {"direction": low.direction.name, "reach": low.reach}
            )
        return out


def _progress(direction: Direction, pose: pin.SE3, start: pin.SE3) -> float:
    """The end effector's displacement from ``start`` along ``direction`` [m, rad]."""
    if direction.motion == "translation":
        return float(direction.unit @ (pose.translation - start.translation))
    return float(direction.unit @ pin.log3(pose.rotation @ start.rotation.T))


def _bound(step: TeleopStep) -> Bound | None:
    """The bound a step was held back by: the slow-down with the smallest factor, else a
    supervisor stop, a failed solve, a speed bound, or the solver's status when it is not
    ok (None: nothing held it)."""
    slowing = [
        x for x in step.limits if x.kind in _SLOWDOWNS and math.isfinite(x.scale) and x.scale < 1
    ]
    if slowing:
        return Bound.of(min(slowing, key=lambda x: (x.scale, _SLOWDOWNS.index(x.kind))))
    for kind in ("supervisor_stop", "solver", "speed_bound"):
        for x in step.limits:
            if x.kind == kind:
                return Bound.of(x)
    if step.status is not None and step.status is not Status.OK:  # the solver held it back
        return Bound("solver", text=f"{step.status.value}: {step.message}")
    return None


def describe(bound: Bound, direction: Direction, teleop: Teleop) -> str:
    """The bound in a few words, as the operator would name it."""
    o = teleop.options
    if bound.kind == "range_end":
        return f"{bound.joint} range end (at {100 * bound.margin:.1f} % of its range)"
    if bound.kind == "insertion_depth":
        return f"insertion depth margin ({1e3 * o.depth_margin:g} mm inside the link's segment)"
    if bound.kind == "singularity":
        return f"singularity (σ_min(J_r) = {bound.margin:.2g}, halt at {o.singular_halt:g})"
    if bound.kind == "speed_bound":
        return f"{bound.joint} speed bound"
    if bound.kind == "supervisor_stop":
        return bound.text or "supervisor stop"
    if bound.kind == "solver":  # its status; the solver's whole message stays in the text
        return f"solver: {bound.text.split(':', 1)[0]}"
    if bound.kind == STRUCTURE:
        return f"the structure: {bound.text}"
    if bound.kind == CAP:
        cap = f"{1e3 * bound.margin:g} mm" if direction.motion == "translation" else (
            f"{math.degrees(bound.margin):g}°"
        )  # fmt: skip
        return f"no bound within the cap ({cap})"
    if bound.kind == TIME:
        return "still moving when the time ran out"
    return "no progress (no bound named)"


#: ``clearance(q) -> (distance [m], what)``: the arm's distance from the structure at q and
#: the pair of bodies (a scene's, e.g. :meth:`cjik.sim.scene.ContactMonitor.clearance`)
Clearance = Callable[[np.ndarray], tuple[float, str]]


def reach_along(
    teleop: Teleop,
    q0: npt.ArrayLike,
    direction: Direction,
    settings: ReachSettings | None = None,
    clearance: Clearance | None = None,
    margin: float = 0.0,
) -> Reach:
    """The reach from q0 along ``direction`` (module docstring): a kinematic closed loop of
    ``teleop`` (reset at q0: the opening where the link is) under a constant world-frame
    command, q += θ̇ T at the controller's period T. With ``clearance`` the reach also ends
    where the arm comes within ``margin`` [m] of the structure (the bound "structure": the
    controller does not see the structure, an operator's arm would touch it there).

    Raises:
        InvalidInputError: q0 not finite or of the wrong length.
    """
    settings = ReachSettings() if settings is None else settings
    robot = teleop.robot
    q = robot.check_q(q0, "q0").copy()
    T = teleop.period
    speed, cap = settings.speed(direction), settings.cap(direction)
    twist = direction.twist(speed)
    teleop.reset(q)
    start = robot.ee_pose(q)
    stall_steps = max(1, math.ceil(settings.stall_time / T - 1e-9))
    max_steps = math.ceil(settings.time_limit(direction) / T)
    floor = settings.stall_fraction * speed * T  # the advance per step that counts
    reached, still, worst = 0.0, 0, 0.0
    bound = Bound(TIME)  # unless something ends the run first
    k = 0
    while k < max_steps:
        t = k * T
        teleop.command(twist, stamp=t, frame="world", deadman=True)
        step = teleop.update(q, t)
        q = q + step.qdot * T
        k += 1
        worst = max(worst, float(teleop.constraint.axis_distance(q)))
        now = _progress(direction, robot.ee_pose(q), start)
        still = still + 1 if now - reached < floor else 0
        reached = now
        if clearance is not None:
            distance, what = clearance(q)
            if distance <= margin:
                bound = Bound(STRUCTURE, margin=distance, text=f"{what} within "
                              f"{1e3 * max(distance, 0.0):.1f} mm")  # fmt: skip
                break
        if reached >= cap:
            bound = Bound(CAP, margin=cap)
            break
        if step.state is State.STOPPED:
            bound = _bound(step) or Bound("supervisor_stop", text=step.message)
            break
        if still >= stall_steps:
            bound = _bound(step) or Bound("none", text=step.message)
            break
    return Reach(
        direction=direction,
        reach=reached,
        bound=bound,
        reason=describe(bound, direction, teleop),
        time=k * T,
        steps=k,
        q=q,
        axis_distance=worst,
        speed=speed,
        cap=cap,
    )


def posture_reach(
    teleop: Teleop,
    q0: npt.ArrayLike,
    settings: ReachSettings | None = None,
    directions: Sequence[Direction] = DIRECTIONS,
    clearance: Clearance | None = None,
    margin: float = 0.0,
) -> PostureReach:
    """The reach from q0 along each of ``directions`` (default: all twelve), each from a
    fresh :meth:`Teleop.reset` at q0 (``clearance``, ``margin``: :func:`reach_along`)."""
    settings = ReachSettings() if settings is None else settings
    q = teleop.robot.check_q(q0, "q0")
    rows = tuple(reach_along(teleop, q, d, settings, clearance, margin) for d in directions)
    return PostureReach(q.copy(), teleop.robot.joint_names, rows, settings, teleop.period)


__all__ = [
    "DIRECTIONS",
    "Bound",
    "Direction",
    "PostureReach",
    "Reach",
    "ReachSettings",
    "describe",
    "posture_reach",
    "reach_along",
]
