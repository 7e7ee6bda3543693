r"""The bounds of one control step: the one implementation every solver, the fast kernel
(``cjik/_kernel/step.cpp``, mirrored line by line), the supervisor's stop ramp, Teleop's
last clip and the simulated drives use. The figures come from the robot's limit profile
(:attr:`cjik.Robot.limits`, :mod:`cjik.model.limits`).

**Speed and range** (every step). For a step of T from q:

.. math::

    \ell = \max\!\big(-v_{max},\ \min(0, (q_{min} - q)/T)\big) \;\le\; \dot\theta
    \;\le\; \min\!\big(v_{max},\ \max(0, (q_{max} - q)/T)\big) = u

For the arm's joints v_max is the profile's speed. For the flipper height the bounds are the
mean height speeds the flippers can make over the step at 45 °/s inside their angle range
(:meth:`cjik.Flipper.height_step_bounds`, from h = l_f cos α, eq. 4), not the instantaneous
l_f sin α · α̇_max of eq. 5, which is zero at α = 0 and too small near it for a whole step.
The position part keeps q + θ̇ T inside the joint ranges. Zero is always inside [ℓ, u].

**Acceleration** (when the caller gives the previous step's speed θ̇⁻, for the joints with a
finite a_max). First the range ends are made reachable at a_max: towards an end at distance
d the speed is at most the one from which decelerating at a_max still stops before it
(a step at θ̇, then a ramp: θ̇T + θ̇²/(2a) ≤ d),

.. math::

    u \leftarrow \min\!\big(u,\ -aT + \sqrt{(aT)^2 + 2a\max(0, q_{max} - q)}\big), \qquad
    \ell \leftarrow \max\!\big(\ell,\ aT - \sqrt{(aT)^2 + 2a\max(0, q - q_{min})}\big)

(within it the next step's bound still admits θ̇ − aT: braking at a_max is always allowed
again), then the change from θ̇⁻ is bounded by a_max T, **the speed and the range winning**
where the two conflict:

.. math::

    \underline{\dot\theta} = \min\!\big(\max(\dot\theta^- - aT,\ \ell),\ u\big) \;\le\;
    \dot\theta \;\le\; \max\!\big(\min(\dot\theta^- + aT,\ u),\ \ell\big) = \overline{\dot\theta}

i.e. [θ̇⁻ − aT, θ̇⁻ + aT] ∩ [ℓ, u] where they meet, and where they do not (a joint that
came to a range end faster than a_max can stop it — a measurement off the commanded
motion, a profile changed on the way — or a previous speed beyond v_max) the end of [ℓ, u]
nearest that window: the speed limit and the range are kept, the acceleration limit exceeded
by as little as they allow. The bounds are never empty. **Zero is not always inside them**:
only where |θ̇⁻| ≤ a_max T (a joint moving faster cannot stop in one step); the speed inside
the bounds closest to standing still is :func:`slowest` (zero where zero is inside). Without
a previous speed (``previous=None``) or with a_max = ∞ (the ``"urdf"`` profile) the
acceleration part is absent and the bounds are [ℓ, u].

**A height read with a gain** (:class:`HeightReading`). A controller that reads the
platform's height as h_c = h_0 + g (h − h_0) (a contact re-registration's fit of an
unobserved track slip or a wrong flipper length, :class:`cjik.sensing.ContactReaction`)
moves h_c by g ḣ per ḣ the flippers make, so its bounds on ḣ_c are g times the measured
height's at h = h_0 + (h_c − h_0)/g, with the previous speed ḣ_c⁻/g: the range, the
flippers' angle speed and the acceleration all stay the flippers' own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from weakref import WeakKeyDictionary

import numpy as np
import numpy.typing as npt

from cjik.model.limits import JointLimits, Profile, limit_profiles
from cjik.model.robot import Robot
from cjik.validation import as_finite, as_positive, as_vector


@dataclass(frozen=True)
class HeightReading:
    """The platform's height as a controller reads it, h_c = h_0 + g (h − h_0) of the
    measured h (module docstring): ``gain`` g > 0, ``origin`` h_0 [m]."""

    gain: float
    origin: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain", as_positive(self.gain, "height reading gain"))
        object.__setattr__(self, "origin", as_finite(self.origin, "height reading origin"))

    def measured(self, height: float) -> float:
        """The measured h of the height read as ``height`` (h_c) [m]."""
        return self.origin + (height - self.origin) / self.gain


class StepBounds:
    """The step bounds of one robot (module docstring), on Python floats (for a handful of
    joints several times faster than NumPy calls; the solvers call it every step).

    Args:
        robot: the robot (its limits: speeds, accelerations, ranges; its flipper).
    """

    def __init__(self, robot: Robot) -> None:
        qmin, qmax = robot.position_limits
        self.joints = list(
            zip(robot.velocity_limits.tolist(), qmin.tolist(), qmax.tolist(), strict=True)
        )
        self.acceleration = robot.acceleration_limits.tolist()
        self.flipper = robot.flipper
        self.flip = robot.flipper_index

    def __call__(
        self,
        q: Sequence[float] | None,
        dt: float,
        previous: Sequence[float] | None = None,
        reading: HeightReading | None = None,
    ) -> tuple[list[float], list[float]]:
        """(lower, upper) for a step of dt [s] from q (finite, nv values), given the previous
        step's speeds (nv finite values; None: no acceleration bound). ``q=None``: the speed
        and acceleration parts alone (no range, the flipper height's largest speed), for a
        measurement that is not finite. ``reading``: q's (and previous's) flipper height is
        read with a gain (module docstring)."""
        i = self.flip
        if reading is not None and i is not None:
            g = reading.gain
            if q is not None:
                q = list(q)
                q[i] = reading.measured(q[i])
            if previous is not None:
                previous = list(previous)
                previous[i] /= g
            lower, upper = self(q, dt, previous)
            lower[i], upper[i] = g * lower[i], g * upper[i]
            return lower, upper
        lower, upper = [], []
        if q is None:
            for v, _, _ in self.joints:
                lower.append(-v)
                upper.append(v)
        else:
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
        if previous is None:
            return lower, upper
        for i, (p, acc) in enumerate(zip(previous, self.acceleration, strict=True)):
            if acc == math.inf:
                continue
            lo, hi, step = lower[i], upper[i], acc * dt
            if q is not None:
                # braking: the fastest speed towards a range end that a_max still stops before it
                _, qmin, qmax = self.joints[i]
                x = q[i]
                room = qmax - x
                brake = math.sqrt(step * step + 2.0 * acc * room) - step if room > 0.0 else 0.0
                hi = brake if brake < hi else hi
                room = x - qmin
                brake = step - math.sqrt(step * step + 2.0 * acc * room) if room > 0.0 else 0.0
                lo = brake if brake > lo else lo
            # [p − aT, p + aT] ∩ [lo, hi]; disjoint: the end of [lo, hi] nearest it (ranges win)
            down, up = p - step, p + step
            down = lo if down < lo else down
            lower[i] = hi if down > hi else down
            up = hi if up > hi else up
            upper[i] = lo if up < lo else up
        return lower, upper


_CACHE: WeakKeyDictionary[Robot, StepBounds] = WeakKeyDictionary()


def step_bounds_of(robot: Robot) -> StepBounds:
    """The (cached) :class:`StepBounds` of ``robot``."""
    bounds = _CACHE.get(robot)
    if bounds is None:
        bounds = _CACHE[robot] = StepBounds(robot)
    return bounds


def step_bounds(
    robot: Robot,
    q: np.ndarray | None,
    dt: float,
    previous: npt.ArrayLike | None = None,
    reading: HeightReading | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) joint speed bounds for a step of length dt from q (a finite (nv,)
    array; None: no range part), given the previous step's speeds ``previous`` ((nv,)
    finite; None: no acceleration bound), with the flipper height read through
    ``reading`` (None: as measured). Module docstring: the equations."""
    prev = None if previous is None else as_vector(previous, robot.nv, "previous").tolist()
    where = None if q is None else np.asarray(q, dtype=float).tolist()
    lower, upper = step_bounds_of(robot)(where, float(dt), prev, reading)
    return np.array(lower), np.array(upper)


def slowest(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The speeds inside [lower, upper] closest to standing still, joint by joint: zero where
    the bounds contain it, else the bound nearest it (a joint that cannot stop within the
    step's acceleration bound)."""
    return np.minimum(np.maximum(0.0, lower), upper)


def can_stop(
    robot: Robot,
    q: np.ndarray,
    dt: float,
    previous: npt.ArrayLike | None,
    reading: HeightReading | None = None,
) -> bool:
    """Whether zero is inside the step's bounds: every joint can come to rest this step
    from ``previous`` (always without acceleration bounds; with them, where every
    |θ̇⁻_i| ≤ a_i T)."""
    lower, upper = step_bounds(robot, q, dt, previous, reading)
    return bool(np.all(lower <= 0.0) and np.all(upper >= 0.0))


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
    "HeightReading",
    "JointLimits",
    "Profile",
    "StepBounds",
    "active_bounds",
    "bound_violation",
    "can_stop",
    "largest_feasible_scale",
    "limit_profiles",
    "mean_flipper_speed",
    "slowest",
    "step_bounds",
    "step_bounds_of",
]
