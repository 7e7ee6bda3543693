r"""Safe behaviour: a supervisor between the solver and the drives, the same for every solver.

It sees only what the controller sees: the measured joint positions, the controller's
own robot model and constraint (with the opening where the controller believes it
is), and each step's :class:`cjik.Solution`. Once per control period it applies its
rules in this order; the first that fires stops the arm:

1. ``non_finite`` — the measurement q (or the solver's θ̇) has a NaN or an infinity.
   The loop does not give such a reading to the solver.
2. ``axis_distance`` — the opening's distance from the link axis,
   d = |[e_x e_y]ᵀ R_rᵀ (p_r − o)| (:meth:`cjik.InsertionConstraint.axis_distance` at the
   measured q), exceeds ``stop_distance`` (0.5 mm by default). Above
   ``warn_distance`` (0.25 mm) it records a warning each time d crosses it upwards.
3. ``solver_status`` — the solver's status is one of ``stop_on`` (infeasible,
   singular, failed, constraint_violated, limits_exceeded by default: every status
   that says the constraint or the bounds were not kept, or cannot be).
4. ``clearance`` — off by default; with ``min_clearance`` [m] set, the true clearance
   (:class:`cjik.constraints.clearance.Clearance`: the arm's capsules from the rim, on the
   controller's model and its believed opening) at the measured q, or predicted at
   q + θ̇T for the solver's θ̇, is below it (:class:`ClearanceRule`).

The controlled stop. At the step k_s where a rule fires, the supervisor stops trusting
the solver (its output may pull towards a wrongly believed opening, or be zero or
unusable) and ramps down the last command it sent, θ̇_ref = θ̇_{k_s − 1}, over
N = ⌈``stop_time`` / T⌉ control periods:

.. math::  \dot\theta_{k} = t_k\,\dot\theta_{ref},\qquad
           t_k = \min\!\big(\max(s_k,\ t^-_k),\ t^+_k\big),\qquad
           s_k = \max\big(0,\ 1 - (k - k_s + 1)/N\big)

[t⁻_k, t⁺_k] is the segment of the ray t θ̇_ref inside the step's bounds at the measured q,
given the last command θ̇_{k−1} (:func:`cjik.limits.step_bounds`: speeds, ranges, and the
acceleration limits |θ̇_k − θ̇_{k−1}| ≤ a_max T). Without acceleration limits zero is
inside (t⁻_k ≤ 0), t_k = min(s_k, t⁺_k), and the speeds decrease monotonically to zero
within N periods, never leaving the limits. With them the ramp is as steep as they allow and
no steeper: t decreases by at most min_i a_i T / |θ̇_ref,i| a period (t⁻_k > s_k while a
joint cannot slow down faster), so from θ̇_ref it lasts at least max_i |θ̇_ref,i| / a_i
(0.87 s from 0.8727 rad/s at 1.0 rad/s², for a stop_time of 0.1 s) and ends when zero is
inside the bounds. Scaling the whole vector keeps the constraint's direction:
A θ̇_k = t_k A θ̇_ref = t_k b, where θ̇_ref met A θ̇_ref = b (exactly, at q_{k_s − 1}, for
the analytic law and the QP alike); scaling joints one by one would not. Where the ray
leaves the bounds altogether (a range end met at speed: the ranges win), the command is
t = s_k's point clipped joint by joint into the bounds (the limits kept, the direction
not). After the ramp the command is zero and the drives hold position. The stop latches
for the rest of the run. With a measured q that is not finite the range part is left out
(the speed and acceleration parts still hold).

A ramp that long lets the arm move far enough for A(q) to turn away from θ̇_ref: over the
0.7 s stop of the speed_limit task (ros2_kortex profile) the fixed direction took the
opening 2.7 mm off the link axis. So where the robot has acceleration limits and the
supervisor was given the constraint (:meth:`Supervisor.reset`), the ray is taken each
period along the reference made to keep the link still in the opening at the measured q,

.. math::  \dot\theta_{ref,k} = \dot\theta_{ref} - A(q_k)^\dagger A(q_k)\,\dot\theta_{ref}

(A the constraint's Jacobian), t_k as above on its ray, and the command then corrected by
two Newton steps on c(q_k + θ̇_k T) = c(q_k), each clipped into the bounds (over a period at
these speeds the link's curvature alone moves it 0.1 mm: the velocity-level A θ̇ = 0 is not
enough). No drift feedback: the stop does not trust where the opening is believed to be;
it keeps the link where it is. Measured on that stop: the opening 0.08 µm off the axis at
most (A(q) θ̇ = 0 alone: 2.6 mm), the arm at rest 0.85 s after the stop from 0.725 rad/s
(0.725 s is the least 1.0 rad/s² allows). The command leaves the ray by the correction,
which is small against θ̇_ref; the bounds hold exactly.

Every event (warnings, the stop) is kept in :attr:`Supervisor.events`, copied into the
run log (``events``, ``stop_rule``, ``stop_time``) and sent to the ``cjik.safety.supervisor``
logger (WARNING).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cjik.constraints.clearance import Clearance
from cjik.exceptions import InvalidInputError
from cjik.limits import HeightReading, step_bounds
from cjik.model.robot import Robot
from cjik.solvers import Solution, Status
from cjik.validation import all_finite, as_positive

logger = logging.getLogger("cjik.safety.supervisor")
logger.addHandler(logging.NullHandler())  # a library: the application decides what is shown

#: The rules, in the order they are checked.
RULES = ("non_finite", "axis_distance", "solver_status", "clearance")
#: Statuses that stop the arm by default: the constraint or the bounds were not kept.
STOP_STATUSES = (
    Status.INFEASIBLE.value,
    Status.SINGULAR.value,
    Status.FAILED.value,
    Status.CONSTRAINT_VIOLATED.value,
    Status.LIMITS_EXCEEDED.value,
)
STATES = ("ok", "warn", "stop")


@dataclass(frozen=True)
class SupervisorOptions:
    """Thresholds of the supervisor's rules (module docstring).

    Attributes:
        stop_distance: d above which the arm stops [m] (0.5 mm).
        warn_distance: d above which a warning is recorded [m] (0.25 mm); ≤ stop_distance.
        stop_time: length of the speed ramp to zero [s] (longer where the acceleration
            limits need it: module docstring).
        stop_on: solver statuses that stop the arm (values of :class:`cjik.Status`).
        min_clearance: the true clearance [m] below which the arm stops (rule
            ``clearance``); None (the default): the rule is off. It needs the clearance
            model: ``Supervisor(options, clearance=...)``.
    """

    stop_distance: float = 0.5e-3
    warn_distance: float = 0.25e-3
    stop_time: float = 0.1
    stop_on: tuple[str, ...] = STOP_STATUSES
    min_clearance: float | None = None

    def __post_init__(self) -> None:
        check_min_clearance(self.min_clearance)
        as_positive(self.stop_distance, "stop_distance")
        as_positive(self.warn_distance, "warn_distance")
        if self.warn_distance > self.stop_distance:
            raise InvalidInputError(
                f"warn_distance {self.warn_distance!r} must not exceed stop_distance "
                f"{self.stop_distance!r}"
            )
        as_positive(self.stop_time, "stop_time", allow_zero=True)
        valid = [s.value for s in Status if s not in (Status.OK, Status.LIMITED)]
        if isinstance(self.stop_on, str) or not isinstance(self.stop_on, Sequence):
            raise InvalidInputError(f"stop_on must be a list of statuses, got {self.stop_on!r}")
        for status in self.stop_on:
            if status not in valid:
                raise InvalidInputError(
                    f"stop_on: unknown status {status!r}; valid: {', '.join(valid)}"
                )


@dataclass(frozen=True)
class Event:
    """One thing the supervisor noticed: at step k (time t [s]), a warning or the stop."""

    k: int
    t: float
    level: str  # "warn" or "stop"
    rule: str  # one of RULES
    detail: str

    def __str__(self) -> str:
        return f"t={self.t:.3f} s (k={self.k}) {self.level} {self.rule}: {self.detail}"


class Supervisor:
    """Watches the controller's own view each period and stops the arm safely (module doc).

    Args:
        options: thresholds (:class:`SupervisorOptions`; defaults when None).
        clearance: the controller's clearance model, for the rule ``clearance``
            (needed when ``options.min_clearance`` is set; :meth:`attach_clearance`).
    """

    def __init__(
        self, options: SupervisorOptions | None = None, clearance: Clearance | None = None
    ) -> None:
        self.options = SupervisorOptions() if options is None else options
        self.clearance_rule: ClearanceRule | None = None
        if clearance is not None:
            self.attach_clearance(clearance)
        self.events: list[Event] = []
        self.stop_event: Event | None = None
        self._robot: Robot | None = None
        self._period = 0.0
        self._last = np.zeros(0)  # the last command sent
        self._reference = np.zeros(0)  # θ̇_ref of the ramp
        self._ramp = 1
        self._warned = False
        self._constraint = None
        #: how the flipper height in q is read (cjik.limits.HeightReading; None: as
        #: measured), for the stop ramp's bounds
        self.height_reading: HeightReading | None = None

    @property
    def stopped(self) -> bool:
        return self.stop_event is not None

    def attach_clearance(self, clearance: Clearance) -> None:
        """Watch ``clearance`` with the options' ``min_clearance`` (rule ``clearance``)."""
        self.clearance_rule = (
            None
            if self.options.min_clearance is None
            else ClearanceRule(clearance, self.options.min_clearance)
        )

    def reset(self, robot: Robot, period: float, constraint: object = None) -> None:
        """Prepare for a run of a loop that controls ``robot`` every ``period`` [s]
        (clears the events and the stop). ``constraint`` (an
        :class:`cjik.InsertionConstraint`, optional): where the robot has acceleration
        limits, the stop ramp keeps A(q) θ̇ = 0 with it (module docstring)."""
        self._robot = robot
        self._constraint = constraint if robot.limits.bounds_acceleration else None
        self._period = as_positive(period, "period")
        self.events = []
        self.stop_event = None
        self._last = np.zeros(robot.nv)
        self._reference = np.zeros(robot.nv)
        self._ramp = max(1, math.ceil(self.options.stop_time / self._period - 1e-9))
        self._warned = False
        if self.options.min_clearance is not None and self.clearance_rule is None:
            raise InvalidInputError(
                "min_clearance is set but the supervisor has no clearance model: "
                "Supervisor(options, clearance=Clearance(...)) or attach_clearance()"
            )

    # -- the rules -------------------------------------------------------------------
    def _rule(
        self, q: np.ndarray, distance: float, solution: Solution | None
    ) -> tuple[str, str] | None:
        """(rule, detail) of the first rule that fires, or None."""
        if not all_finite(q):
            bad = [self._robot.joint_names[i] for i in np.flatnonzero(~np.isfinite(q))]
            return "non_finite", f"measured q is not finite at {', '.join(bad)}"
        qdot = None if solution is None else solution.qdot
        if qdot is not None and not all_finite(qdot):
            return "non_finite", "the solver's joint speeds are not finite"
        stop = self.options.stop_distance
        if not math.isfinite(distance) or distance > stop:
            return "axis_distance", (
                f"opening {1e3 * distance:.4g} mm from the link axis > {1e3 * stop:g} mm"
            )
        if solution is not None and solution.status.value in self.options.stop_on:
            detail = solution.status.value + (f" ({solution.message})" if solution.message else "")
            return "solver_status", detail
        if self.clearance_rule is not None:
            qdot = None if solution is None else solution.qdot
            detail = self.clearance_rule.check(q, qdot, self._period)
            if detail is not None:
                return "clearance", detail
        return None

    def _record(self, event: Event) -> None:
        self.events.append(event)
        logger.warning("%s", event)

    # -- one control period ------------------------------------------------------------
    def step(
        self, k: int, t: float, q: np.ndarray, distance: float, solution: Solution | None
    ) -> tuple[np.ndarray, str]:
        """The command to send at step k and the state ("ok", "warn" or "stop").

        Args:
            k, t: control step and its time [s].
            q: the measured joint positions (nv,) (may be non-finite).
            distance: the opening's distance from the link axis at q [m] (NaN if unknown).
            solution: the solver's output at q, or None when no solve ran.
        """
        if self._robot is None:
            raise InvalidInputError("call Supervisor.reset(robot, period) before step()")
        if not self.stopped:
            fired = self._rule(q, distance, solution)
            if fired is None:
                assert solution is not None
                self._warn(k, t, distance)
                self._last = np.array(solution.qdot)
                return self._last, "warn" if distance > self.options.warn_distance else "ok"
            self.stop_event = Event(k, t, "stop", *fired)
            self._record(self.stop_event)
            self._reference = self._last.copy()
        assert self.stop_event is not None
        j = k - self.stop_event.k + 1
        s = max(0.0, 1.0 - j / self._ramp)
        finite = bool(np.all(np.isfinite(q)))
        lower, upper = step_bounds(
            self._robot, q if finite else None, self._period, self._last, self.height_reading
        )
        reference = self._reference
        if self._constraint is not None and finite and np.any(reference):
            # the link kept still in the opening at q: θ̇_ref − A^†(A θ̇_ref)
            A = self._constraint.jacobian(q)
            reference = reference - np.linalg.lstsq(A, A @ reference, rcond=None)[0]
        cmd = _along(reference, s, lower, upper)
        if self._constraint is not None and finite and np.any(cmd):
            cmd = self._hold_opening(q, cmd, lower, upper)
        self._last = cmd
        return cmd, "stop"

    def _hold_opening(
        self, q: np.ndarray, cmd: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> np.ndarray:
        """The ramp's command corrected (two Newton steps, each clipped into the bounds) so
        that the opening error does not change over the period: c(q + θ̇T) = c(q)."""
        c, T = self._constraint, self._period
        assert c is not None
        c0 = c.error(q)
        for _ in range(2):
            q_next = q + cmd * T
            J = c.error_jacobian(q_next)
            step = np.linalg.lstsq(J, c.error(q_next) - c0, rcond=None)[0] / T
            cmd = np.minimum(np.maximum(cmd - step, lower), upper)
        return cmd

    def _warn(self, k: int, t: float, distance: float) -> None:
        above = distance > self.options.warn_distance
        if above and not self._warned:
            warn = 1e3 * self.options.warn_distance
            self._record(
                Event(
                    k,
                    t,
                    "warn",
                    "axis_distance",
                    f"opening {1e3 * distance:.4g} mm from the link axis > {warn:g} mm",
                )
            )
        self._warned = above


def _along(reference: np.ndarray, s: float, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """t θ̇_ref with t = s moved into the segment [t⁻, t⁺] of the ray inside [lower, upper]
    (module docstring); the ray outside the bounds: s θ̇_ref clipped into them."""
    t_lo, t_hi = -np.inf, np.inf
    for r, lo, hi in zip(reference.tolist(), lower.tolist(), upper.tolist(), strict=True):
        if r > 0.0:
            t_lo, t_hi = max(t_lo, lo / r), min(t_hi, hi / r)
        elif r < 0.0:
            t_lo, t_hi = max(t_lo, hi / r), min(t_hi, lo / r)
        elif not lo <= 0.0 <= hi:
            t_lo, t_hi = np.inf, -np.inf  # a joint at rest that must move: no point on the ray
    if t_lo <= t_hi:
        t = min(max(s, t_lo), t_hi)
        return np.minimum(np.maximum(t * reference, lower), upper)  # (round-off of t r)
    return np.minimum(np.maximum(s * reference, lower), upper)


# -- rule 4, the true clearance (self-contained: cjik.constraints.clearance) ----------------
def check_min_clearance(value: object) -> None:
    """``min_clearance`` is None (off) or a finite number [m] (it may be ≤ 0: a stop only
    once the arm is that deep in the metal). Raises InvalidInputError."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInputError(f"min_clearance must be a finite number [m] or None, got {value!r}")


class ClearanceRule:
    r"""Rule ``clearance``: stop when the true clearance δ falls below ``min_clearance``.

    Each period it evaluates, on the controller's model (:class:`Clearance`: the arm's
    capsules from the rim around the believed opening),

    .. math::  δ_k = δ(q_k), \qquad \hat δ_{k+1} = δ(q_k + \dot\theta_k T)

    with θ̇_k the solver's command (held for the period T), and fires when
    min(δ_k, δ̂_{k+1}) < ``min_clearance``: the prediction stops the arm one period
    before the step that would take it below. The detail names both numbers, the
    capsule and the polygon side. ``last`` keeps (δ_k, δ̂_{k+1}) of the last check [m]
    (NaN before the plate is placed: the rule waits for the constraint's engagement).
    """

    def __init__(self, clearance: Clearance, min_clearance: float) -> None:
        check_min_clearance(min_clearance)
        self.clearance = clearance
        self.min_clearance = float(min_clearance)
        self.last = (math.nan, math.nan)

    def check(self, q: np.ndarray, qdot: np.ndarray | None, period: float) -> str | None:
        """The stop's detail, or None (q finite; qdot the command, None: none)."""
        clearance = self.clearance
        if not clearance.placed:
            self.last = (math.nan, math.nan)
            return None
        now = clearance.distance(q)
        ahead = now
        if qdot is not None and np.all(np.isfinite(qdot)):
            ahead = clearance.distance_after(q, qdot, period)
        self.last = (now, ahead)
        if min(now, ahead) >= self.min_clearance:
            return None
        where = clearance.closest(q if now <= ahead else q + np.asarray(qdot) * period)
        return (
            f"true clearance {1e3 * now:.4g} mm now, {1e3 * ahead:.4g} mm predicted at "
            f"q + θ̇T ({where.geom} to side {where.side}) < {1e3 * self.min_clearance:g} mm"
        )


__all__ = [
    "RULES",
    "STATES",
    "STOP_STATUSES",
    "ClearanceRule",
    "Event",
    "Supervisor",
    "SupervisorOptions",
]
