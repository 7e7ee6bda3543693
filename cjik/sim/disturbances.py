r"""Disturbances of the simulated loop: hooks on what the controller reads, what leaves it
and what the drives execute (:class:`Disturbance`), and the built-in ones of
:class:`cjik.sim.options.SimOptions`: sensor noise, command delay, drive saturation and
tracking lag. More (dropped cycles, stalls, slip, model and opening errors) live in
:mod:`cjik.sim.faults`.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.limits import step_bounds
from cjik.model.robot import Robot
from cjik.validation import as_positive

if TYPE_CHECKING:
    import mujoco


class Loop(Protocol):
    """What a disturbance may read of the loop it is reset for (a ClosedLoop)."""

    robot: Robot
    constraint: InsertionConstraint
    period: float  #: the control period T [s] (the command is held over it)


def per_joint(value: float | tuple[float, ...], robot: Robot, name: str) -> np.ndarray:
    """A scalar or per-joint setting as an (nv,) array (InvalidInputError on a wrong length)."""
    array = np.atleast_1d(np.asarray(value, dtype=float))
    if array.size not in (1, robot.nv):
        raise InvalidInputError(
            f"{name} needs 1 or {robot.nv} values (one per joint), got {array.size}"
        )
    return np.broadcast_to(array, (robot.nv,)).copy()


class Disturbance:
    """A fault or imperfection of the loop; override the hooks it acts on.

    The loop calls, in the order the disturbances are given: ``reset`` once before the
    run, ``measure`` on the controller's reading, ``opening`` once at t = 0 (the centre
    the controller engages the constraint with), ``command`` on the controller's output
    once per control period, ``actuate`` on the drives' speed every physics step, and
    ``stepped`` with the simulation's data after every physics step (physics mode only).
    Hooks receive and return arrays and must not modify their input.
    """

    def reset(self, loop: Loop) -> None:
        """Prepare for a run (seed generators, clear buffers)."""

    def opening(self, centre: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The opening's centre (3,) the controller believes in, given the true one and
        its first measurement q (t = 0)."""
        return centre

    def measure(self, k: int, q: np.ndarray) -> np.ndarray:
        """What the controller reads at control step k, given the true positions."""
        return q

    def command(self, k: int, qdot: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        """What reaches the drives at control step k, given the controller's output."""
        return qdot

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        """The speed the drives execute over the next physics step of length dt."""
        return qdot

    def stepped(self, data: mujoco.MjData) -> None:
        """Read the simulation after a physics step (a sensor: :mod:`cjik.sim.torques`);
        ``data`` must not be modified."""


class SensorNoise(Disturbance):
    """Zero-mean Gaussian noise of σ (nv,) on the measured joint positions."""

    def __init__(self, sigma: npt.ArrayLike, seed: int = 0) -> None:
        self.sigma = np.array(sigma, dtype=float)
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, loop: Loop) -> None:
        self.rng = np.random.default_rng(self.seed)

    def measure(self, k: int, q: np.ndarray) -> np.ndarray:
        return q + self.sigma * self.rng.standard_normal(q.shape)


class CommandDelay(Disturbance):
    """The command reaches the drives ``periods`` control periods late (zero before)."""

    def __init__(self, periods: int) -> None:
        self.periods = periods
        self.queue: deque[np.ndarray] = deque()

    def reset(self, loop: Loop) -> None:
        self.queue = deque(np.zeros(loop.robot.nv) for _ in range(self.periods))

    def command(self, k: int, qdot: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        self.queue.append(qdot)
        return self.queue.popleft()


class Saturation(Disturbance):
    """Drives that cannot exceed their rated speeds nor pass their range ends: θ̇ clipped
    to :func:`cjik.limits.step_bounds` at the true q for the loop's control period T (the
    command is held over T), given the speed they executed over the last period (zero at
    the start): the robot's acceleration limits hold between periods too (none in the
    ``"urdf"`` profile).

    The range part is included: real drives stop at their range ends (the Gen3's joint
    limits, the flippers' end stops). MuJoCo's joint limits stop the joints in physics
    mode too, but not kinematic mode's q += θ̇ T, and without the clip the position
    servos' reference would wind up past the end. The flipper height's bounds are the
    height changes 45 °/s can make over T inside the angle range
    (:meth:`cjik.Flipper.height_step_bounds`): the flippers can leave α = 0.
    """

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.period: float | None = None
        self.previous = np.zeros(robot.nv)  # the speeds the drives executed last period

    def reset(self, loop: Loop) -> None:
        self.period = as_positive(loop.period, "control period")
        self.previous = np.zeros(self.robot.nv)

    def command(self, k: int, qdot: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        if self.period is None:
            raise InvalidInputError("call Saturation.reset(loop) before command()")
        lower, upper = step_bounds(self.robot, q_true, self.period, self.previous)
        out = np.clip(qdot, lower, upper)
        self.previous = out if np.all(np.isfinite(out)) else np.zeros(self.robot.nv)
        return out


class TrackingLag(Disturbance):
    r"""First-order lag of time constant τ on the executed speed (exact discretisation).

    .. math::  \dot\theta_{exec} \leftarrow \dot\theta_{exec}
               + (1 - e^{-\delta t/\tau})(\dot\theta_{cmd} - \dot\theta_{exec})

    τ is a scalar, or one value per joint (nv,) with τ_i = 0 for a joint without lag.
    """

    def __init__(self, tau: float | npt.ArrayLike) -> None:
        if np.ndim(tau) == 0:
            self.tau: float | np.ndarray = as_positive(tau, "lag")
        else:
            self.tau = np.array(tau, dtype=float)
            if not np.all(np.isfinite(self.tau)) or np.any(self.tau < 0):
                raise InvalidInputError(f"lag must be finite and >= 0 per joint, got {tau!r}")
        self.state: np.ndarray | None = None

    def reset(self, loop: Loop) -> None:
        self.state = np.zeros(loop.robot.nv)

    def _gain(self, dt: float) -> float | np.ndarray:
        if isinstance(self.tau, float):
            return 1.0 - math.exp(-dt / self.tau)
        with np.errstate(divide="ignore"):  # τ_i = 0: gain 1, no lag on that joint
            return np.where(self.tau > 0, -np.expm1(-dt / self.tau), 1.0)

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        assert self.state is not None
        self.state = self.state + self._gain(dt) * (qdot - self.state)
        return self.state
