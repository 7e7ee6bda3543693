"""How the closed loop is simulated (:class:`SimOptions`, the task file's ``[sim]`` and
``[limits]`` tables): the mode, and the built-in disturbances it asks for
(:mod:`cjik.sim.disturbances`). Kept apart from :mod:`cjik.sim.loop` so that a task file
can be read and checked without the loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cjik.exceptions import InvalidInputError
from cjik.model.robot import Robot
from cjik.sim.disturbances import (
    CommandDelay,
    Disturbance,
    Saturation,
    SensorNoise,
    TrackingLag,
    per_joint,
)

MODES = ("physics", "kinematic")
MAX_DELAY = 10_000  #: [control periods] beyond this a command is not late but lost


@dataclass(frozen=True)
class SimOptions:
    """How the loop is simulated.

    Attributes:
        mode: "physics" (MuJoCo dynamics, servos) or "kinematic" (q += θ̇ T).
        noise: σ of the zero-mean Gaussian noise added to the measured joint positions
            [rad, m for the flipper height]: a scalar or one value per joint.
        delay: whole control periods between a solve and its command reaching the drives.
        lag: time constant τ [s] of a first-order lag between the command and the speed
            the drives execute (joint tracking lag): a scalar or one value per joint;
            0 = none (for that joint).
        saturate: the drives clip each speed command at its limit (the flipper's 45 °/s
            mapped to a height speed at the current angle), as real drives do; False:
            they follow any command (a law's excess then shows only in the commands).
        seed: seed of the noise generator.
    """

    mode: str = "physics"
    noise: float | tuple[float, ...] = 0.0
    delay: int = 0
    lag: float | tuple[float, ...] = 0.0
    saturate: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidInputError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        noise = np.atleast_1d(np.asarray(self.noise, dtype=float))
        if noise.ndim != 1 or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise InvalidInputError(
                f"noise must be finite and >= 0 (scalar or per joint), got {self.noise!r}"
            )
        if (
            not isinstance(self.delay, int)
            or isinstance(self.delay, bool)
            or not 0 <= self.delay <= MAX_DELAY
        ):
            raise InvalidInputError(
                f"delay must be an int in [0, {MAX_DELAY}] (control periods), got {self.delay!r}"
            )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise InvalidInputError(f"seed must be an int >= 0, got {self.seed!r}")
        lag = np.atleast_1d(np.asarray(self.lag, dtype=float))
        if lag.ndim != 1 or not np.all(np.isfinite(lag)) or np.any(lag < 0):
            raise InvalidInputError(
                f"lag must be finite and >= 0 (scalar or per joint), got {self.lag!r}"
            )
        if not isinstance(self.saturate, bool):
            raise InvalidInputError(f"saturate must be true or false, got {self.saturate!r}")

    def disturbances(self, robot: Robot) -> list[Disturbance]:
        """The built-in disturbances these options ask for, in signal order."""
        out: list[Disturbance] = []
        noise = per_joint(self.noise, robot, "noise")
        lag = per_joint(self.lag, robot, "lag")
        if np.any(noise > 0):
            out.append(SensorNoise(noise, self.seed))
        if self.delay:
            out.append(CommandDelay(self.delay))
        if self.saturate:
            out.append(Saturation(robot))
        if np.any(lag > 0):
            out.append(TrackingLag(lag if lag.size > 1 and np.ptp(lag) > 0 else float(lag[0])))
        return out
