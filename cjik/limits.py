r"""Joint speed bounds for one control step.

.. math::

    \max\!\big(\underline{\dot\theta},\ \min(0, (q_{min} - q)/dt)\big) \;\le\; \dot\theta
    \;\le\; \min\!\big(\overline{\dot\theta},\ \max(0, (q_{max} - q)/dt)\big)

The speed limits :math:`\overline{\dot\theta}` include the flipper's 45 °/s mapped to a
height speed at the current angle (eq. 5); the position part keeps
:math:`q + \dot\theta\,dt` inside the joint ranges. Zero is always inside the bounds,
so stopping is always allowed.
"""

from __future__ import annotations

import numpy as np

from cjik.model.robot import Robot


def step_bounds(robot: Robot, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) joint speed bounds for a step of length dt from q (a finite (nv,) array)."""
    lo, hi = robot.bounds_at(q)
    qmin, qmax = robot.position_limits
    with np.errstate(invalid="ignore"):
        lo_pos = np.minimum(0.0, (qmin - q) / dt)
        hi_pos = np.maximum(0.0, (qmax - q) / dt)
    return np.maximum(lo, lo_pos), np.minimum(hi, hi_pos)


def bound_violation(qdot: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Largest amount by which qdot leaves [lower, upper] (0 when inside)."""
    return float(max(0.0, np.max(qdot - upper), np.max(lower - qdot)))


def active_bounds(
    qdot: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    names: tuple[str, ...],
    tol: float = 1e-9,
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
