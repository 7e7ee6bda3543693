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

The controlled stop. At the step k_s where a rule fires, the supervisor stops trusting
the solver (its output may pull towards a wrongly believed opening, or be zero or
unusable) and ramps down the last command it sent, θ̇_ref = θ̇_{k_s − 1}, over
N = ⌈``stop_time`` / T⌉ control periods:

.. math::  \dot\theta_{k} = s_k\,\sigma_k\,\dot\theta_{ref},\qquad
           s_k = \max\big(0,\ 1 - (k - k_s + 1)/N\big)

σ_k ∈ [0, 1] is the largest common factor that keeps s_k θ̇_ref inside the step's
bounds at the measured q (:func:`cjik.limits.step_bounds`; zero is always inside), so
the speeds decrease monotonically to zero and never leave the limits. Scaling the whole
vector keeps the constraint's direction: A θ̇_k = s_k σ_k A θ̇_ref = s_k σ_k b, where
θ̇_ref met A θ̇_ref = b (exactly, at q_{k_s − 1}, for the analytic law and the QP alike);
scaling joints one by one would not. After the ramp the command is zero and the
drives hold position. The stop latches for the rest of the run.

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

from cjik.exceptions import InvalidInputError
from cjik.limits import largest_feasible_scale, step_bounds
from cjik.model.robot import Robot
from cjik.solvers import Solution, Status
from cjik.validation import as_positive

logger = logging.getLogger("cjik.safety.supervisor")
logger.addHandler(logging.NullHandler())  # a library: the application decides what is shown

#: The rules, in the order they are checked.
RULES = ("non_finite", "axis_distance", "solver_status")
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
        stop_time: length of the speed ramp to zero [s].
        stop_on: solver statuses that stop the arm (values of :class:`cjik.Status`).
    """

    stop_distance: float = 0.5e-3
    warn_distance: float = 0.25e-3
    stop_time: float = 0.1
    stop_on: tuple[str, ...] = STOP_STATUSES

    def __post_init__(self) -> None:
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
    """

    def __init__(self, options: SupervisorOptions | None = None) -> None:
        self.options = SupervisorOptions() if options is None else options
        self.events: list[Event] = []
        self.stop_event: Event | None = None
        self._robot: Robot | None = None
        self._period = 0.0
        self._last = np.zeros(0)  # the last command sent
        self._reference = np.zeros(0)  # θ̇_ref of the ramp
        self._ramp = 1
        self._warned = False

    @property
    def stopped(self) -> bool:
        return self.stop_event is not None

    def reset(self, robot: Robot, period: float) -> None:
        """Prepare for a run of a loop that controls ``robot`` every ``period`` [s]
        (clears the events and the stop)."""
        self._robot = robot
        self._period = as_positive(period, "period")
        self.events = []
        self.stop_event = None
        self._last = np.zeros(robot.nv)
        self._reference = np.zeros(robot.nv)
        self._ramp = max(1, math.ceil(self.options.stop_time / self._period - 1e-9))
        self._warned = False

    # -- the rules -------------------------------------------------------------------
    def _rule(
        self, q: np.ndarray, distance: float, solution: Solution | None
    ) -> tuple[str, str] | None:
        """(rule, detail) of the first rule that fires, or None."""
        if not np.all(np.isfinite(q)):
            bad = [self._robot.joint_names[i] for i in np.flatnonzero(~np.isfinite(q))]
            return "non_finite", f"measured q is not finite at {', '.join(bad)}"
        if solution is not None and not np.all(np.isfinite(solution.qdot)):
            return "non_finite", "the solver's joint speeds are not finite"
        stop = self.options.stop_distance
        if not math.isfinite(distance) or distance > stop:
            return "axis_distance", (
                f"opening {1e3 * distance:.4g} mm from the link axis > {1e3 * stop:g} mm"
            )
        if solution is not None and solution.status.value in self.options.stop_on:
            detail = solution.status.value + (f" ({solution.message})" if solution.message else "")
            return "solver_status", detail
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
        cmd = s * self._reference
        if s > 0.0 and np.all(np.isfinite(q)):  # a common factor that keeps every bound
            lower, upper = step_bounds(self._robot, q, self._period)
            cmd = cmd * largest_feasible_scale(np.zeros_like(cmd), cmd, lower, upper)
        self._last = cmd
        return cmd, "stop"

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


__all__ = ["RULES", "STATES", "STOP_STATUSES", "Event", "Supervisor", "SupervisorOptions"]
