r"""The ROSI flippers as a prismatic joint (seed paper §2.2, eq. 4-5).

Four flippers of length :math:`l_f`, driven in sync at one angle :math:`\alpha`,
raise the chassis by

.. math::  h = l_f \cos\alpha \qquad (4) \qquad\qquad \dot h = -l_f \sin\alpha\,\dot\alpha \qquad (5)

with :math:`\alpha \in [0°, 90°]` (so :math:`h \in [0, l_f]`). The kinematic model uses
:math:`h` (the slide joint ``flipper_height``); the drives take :math:`\dot\alpha`, limited to
45 °/s. At an instant that bounds :math:`|\dot h| \le l_f \sin\alpha\,\dot\alpha_{max}`, but
over a control step of length T the height can change by as much as the angle can move in
T inside its range (:meth:`Flipper.height_step_bounds`): the instantaneous bound is zero at
α = 0 although the flippers can leave it, and it underestimates what 45 °/s allows near
α = 0 over a step. The mapping assumes the tracks do not slip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cjik.exceptions import FlipperRangeError, FlipperSingularityError, InvalidInputError


@dataclass(frozen=True)
class Flipper:
    """Synchronised flipper geometry and limits.

    Attributes:
        length: flipper length :math:`l_f` [m].
        alpha_min: smallest flipper angle [rad] (0 = flippers vertical, chassis highest).
        alpha_max: largest flipper angle [rad] (pi/2 = flat, chassis lowest).
        speed_limit: largest flipper angular speed [rad/s] (45 °/s on ROSI).
        min_sin: below this :math:`\\sin\\alpha` the angle speed for a height speed is
            treated as unbounded (eq. 5 cannot be inverted).
    """

    length: float = 0.3
    alpha_min: float = 0.0
    alpha_max: float = math.pi / 2
    speed_limit: float = math.radians(45.0)
    min_sin: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("length", "speed_limit"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"flipper {name} must be finite and > 0, got {value!r}")
        if not (0.0 <= self.alpha_min < self.alpha_max <= math.pi / 2 + 1e-12):
            raise InvalidInputError(
                "flipper angle range must satisfy 0 <= alpha_min < alpha_max <= 90 deg, got "
                f"[{math.degrees(self.alpha_min):.3f}, {math.degrees(self.alpha_max):.3f}] deg"
            )

    # -- positions ---------------------------------------------------------------
    def check_alpha(self, alpha: float) -> float:
        """Return ``alpha`` [rad] or raise FlipperRangeError outside [alpha_min, alpha_max]."""
        alpha = float(alpha)
        tol = 1e-12
        if not math.isfinite(alpha) or not (self.alpha_min - tol <= alpha <= self.alpha_max + tol):
            raise FlipperRangeError(
                f"flipper angle {math.degrees(alpha) if math.isfinite(alpha) else alpha} deg is "
                f"outside [{math.degrees(self.alpha_min):g}, {math.degrees(self.alpha_max):g}] deg"
            )
        return min(max(alpha, self.alpha_min), self.alpha_max)

    def height(self, alpha: float) -> float:
        """Chassis height h = l_f cos(alpha) [m] (eq. 4)."""
        return self.length * math.cos(self.check_alpha(alpha))

    @property
    def height_range(self) -> tuple[float, float]:
        """(h_min, h_max) [m] reached over the angle range."""
        return self.length * math.cos(self.alpha_max), self.length * math.cos(self.alpha_min)

    def alpha(self, height: float) -> float:
        """Flipper angle alpha = arccos(h / l_f) [rad] (inverse of eq. 4)."""
        height = float(height)
        lo, hi = self.height_range
        tol = 1e-12
        if not math.isfinite(height) or not (lo - tol <= height <= hi + tol):
            raise FlipperRangeError(
                f"flipper height {height!r} m is outside [{lo:.6g}, {hi:.6g}] m "
                f"(alpha in [{math.degrees(self.alpha_min):g}, {math.degrees(self.alpha_max):g}] deg)"
            )
        return math.acos(min(max(height / self.length, -1.0), 1.0))

    # -- speeds --------------------------------------------------------------------
    def height_rate(self, alpha: float, alpha_rate: float) -> float:
        """Height speed dh/dt = -l_f sin(alpha) dalpha/dt [m/s] (eq. 5)."""
        return -self.length * math.sin(self.check_alpha(alpha)) * float(alpha_rate)

    def alpha_rate(self, alpha: float, height_rate: float) -> float:
        """Flipper speed dalpha/dt = -dh/dt / (l_f sin(alpha)) [rad/s] (eq. 5 inverted).

        Raises:
            FlipperSingularityError: where sin(alpha) < ``min_sin`` (flippers vertical):
                no finite flipper speed gives a non-zero height speed there.
        """
        s = math.sin(self.check_alpha(alpha))
        if s < self.min_sin:
            raise FlipperSingularityError(
                f"sin(alpha) = {s:.3g} at alpha = {math.degrees(alpha):.4g} deg: the flipper speed "
                "for a height speed is unbounded (eq. 5); keep alpha away from 0 deg"
            )
        return -float(height_rate) / (self.length * s)

    def height_rate_bound(self, height: float) -> float:
        """Largest |dh/dt| [m/s] at height h: l_f sin(alpha) * speed_limit (eq. 5).

        It goes to zero as alpha -> 0: there the height cannot change at a bounded
        flipper speed, which a QP respects as a zero-width speed bound.
        """
        return self.length * math.sin(self.alpha(height)) * self.speed_limit

    def height_step_bounds(self, height: float, dt: float) -> tuple[float, float]:
        r"""(lower, upper) bounds [m/s] of the mean height speed over a step of dt [s] from h.

        .. math::
            \overline{\dot h} = l_f\,[\cos(\max(\alpha - \dot\alpha_{max} T, \alpha_{min}))
                                 - \cos\alpha] / T \qquad
            \underline{\dot h} = l_f\,[\cos(\min(\alpha + \dot\alpha_{max} T, \alpha_{max}))
                                  - \cos\alpha] / T

        the height changes the angle can make at ``speed_limit`` inside [α_min, α_max] (going
        up, α decreases). A height beyond the range's ends (servo overshoot, a faulty
        reading) is taken at the nearest end. Both bounds are 0 only where the range allows
        no motion that way; there is no absorbing state at α = 0 or 90°.
        """
        lo, hi = self.height_range
        h = min(max(float(height), lo), hi)
        alpha = math.acos(min(max(h / self.length, -1.0), 1.0))
        swing = self.speed_limit * dt
        c = math.cos(alpha)
        up = self.length * (math.cos(max(alpha - swing, self.alpha_min)) - c) / dt
        down = self.length * (math.cos(min(alpha + swing, self.alpha_max)) - c) / dt
        return min(down, 0.0), max(up, 0.0)
