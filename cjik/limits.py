r"""Joint speed bounds for one control step: the one implementation every solver, the fast
kernel, the supervisor's stop ramp and the simulated drives use.

.. math::

    \max\!\big(\underline{\dot\theta},\ \min(0, (q_{min} - q)/T)\big) \;\le\; \dot\theta
    \;\le\; \min\!\big(\overline{\dot\theta},\ \max(0, (q_{max} - q)/T)\big)

For the arm's joints :math:`\overline{\dot\theta} = -\underline{\dot\theta}` is the rated
speed. For the flipper height they are the mean height speeds the flippers can make over the
step at 45 °/s inside their angle range (:meth:`cjik.Flipper.height_step_bounds`, from
h = l_f cos α, eq. 4), not the instantaneous l_f sin α · α̇_max of eq. 5, which is zero at
α = 0 and too small near it for a whole step. The position part keeps q + θ̇ T inside the
joint ranges. Zero is always inside the bounds, so stopping is always allowed.
"""

from __future__ import annotations

from weakref import WeakKeyDictionary

import numpy as np

from cjik.model.robot import Robot


class StepBounds:
    """The step bounds of one robot, on Python floats (for a handful of joints several
    times faster than NumPy calls; the solvers call it every step).

    Args:
        robot: the robot (speed limits, ranges, flipper).
    """

    def __init__(self, robot: Robot) -> None:
        qmin, qmax = robot.position_limits
        self.joints = list(
            zip(robot.velocity_limits.tolist(), qmin.tolist(), qmax.tolist(), strict=True)
        )
        self.flipper = robot.flipper
        self.flip = robot.flipper_index

    def __call__(self, q: list[float], dt: float) -> tuple[list[float], list[float]]:
        """(lower, upper) for a step of dt [s] from q (finite, nv values)."""
        lower, upper = [], []
        for (v, a, b), x in zip(self.joints, q, strict=True):
            # max(−v, min(0, (q_min − q)/dt)) and min(v, max(0, (q_max − q)/dt))
            lo = (a - x) / dt
            lo = -v if lo < -v else (0.0 if lo > 0.0 else lo)
            hi = (b - x) / dt
            hi = v if hi > v else (0.0 if hi < 0.0 else hi)
            lower.append(lo)
            upper.append(hi)
        if self.flipper is not None and self.flip is not None:
            i = self.flip
            lo, hi = self.flipper.height_step_bounds(q[i], dt)
            lower[i], upper[i] = max(lower[i], lo), min(upper[i], hi)
        return lower, upper


_CACHE: WeakKeyDictionary[Robot, StepBounds] = WeakKeyDictionary()


def step_bounds_of(robot: Robot) -> StepBounds:
    """The (cached) :class:`StepBounds` of ``robot``."""
    bounds = _CACHE.get(robot)
    if bounds is None:
        bounds = _CACHE[robot] = StepBounds(robot)
    return bounds


def step_bounds(robot: Robot, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) joint speed bounds for a step of length dt from q (a finite (nv,) array)."""
    lower, upper = step_bounds_of(robot)(np.asarray(q, dtype=float).tolist(), float(dt))
    return np.array(lower), np.array(upper)


def bound_violation(qdot: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Largest amount by which qdot leaves [lower, upper] (0 when inside)."""
    return float(max(0.0, np.max(qdot - upper), np.max(lower - qdot)))


#: a speed within ACTIVE_TOL · max(1, |bound|) of a bound is on it
ACTIVE_TOL = 1e-9


def active_bounds(
    qdot: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    names: tuple[str, ...],
    tol: float = ACTIVE_TOL,
) -> tuple[str, ...]:
    """Names of the joints whose speed sits on a bound: within tol · max(1, |bound|) of it.

    (On Python floats: for a handful of joints that is several times faster than NumPy
    calls, and this runs on every QP step with a bound active.)
    """
    rows = zip(names, qdot.tolist(), lower.tolist(), upper.tolist(), strict=True)
    return tuple(
        name
        for name, x, lo, hi in rows
        if x >= hi - tol * max(1.0, abs(lo), abs(hi)) or x <= lo + tol * max(1.0, abs(lo), abs(hi))
    )


def largest_feasible_scale(
    base: np.ndarray, direction: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> float:
    """Largest s in [0, 1] with lower <= base + s * direction <= upper (0 if base is outside)."""
    if np.any(base > upper) or np.any(base < lower):
        return 0.0
    s = 1.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # tiny directions
        up = np.where(direction > 0, (upper - base) / direction, np.inf)
        down = np.where(direction < 0, (lower - base) / direction, np.inf)
    s = min(s, float(np.min(up)), float(np.min(down)))
    return max(0.0, s)


def mean_flipper_speed(flipper, h: np.ndarray, dt: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    """|mean α̇| [rad/s] over each step of a height trajectory h (N,): |Δ arccos(h/l_f)| / dt.

    What the flipper drives had to do, computed from the heights alone (independent of
    the bound formula). (N − 1,) values.
    """
    lo, hi = flipper.height_range
    alpha = np.arccos(np.clip(np.clip(h, lo, hi) / flipper.length, -1.0, 1.0))
    return np.abs(np.diff(alpha)) / dt


__all__ = [
    "StepBounds",
    "active_bounds",
    "bound_violation",
    "largest_feasible_scale",
    "mean_flipper_speed",
    "step_bounds",
    "step_bounds_of",
]
