r"""Desired end-effector trajectories: pose and twist at time t from the start pose.

Every trajectory is a small frozen parameter record (validated on construction, so a
task file is checked before anything runs) with ``bind(start, insertion_rotation)``,
which fixes the start pose :math:`(p_0, R_0)` (the pose measured at the first control
step, t = 0) and returns a :class:`Reference`, a callable
``reference(t) -> (pin.SE3 desired pose, (6,) desired twist [v; ω])``. Twists are
world-aligned, as the pose law's ū (eq. 21-22): v the end effector's point velocity,
ω its angular velocity, both in the world frame F_0 (the robot's base frame).

Directions are given in the world frame (``frame = "world"``) or in the insertion
frame F_r at t = 0 (``frame = "insertion"``: z is the link axis through the opening,
pointing out of the structure; "deeper" is −z).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import pinocchio as pin

from cjik.exceptions import InvalidInputError
from cjik.validation import as_direction, as_positive, as_vector

Reference = Callable[[float], tuple[pin.SE3, np.ndarray]]
FRAMES = ("world", "insertion")


class Trajectory(Protocol):
    """What the runner needs of a trajectory: bind it to the start pose."""

    def bind(self, start: pin.SE3, insertion_rotation: np.ndarray) -> Reference:
        """The reference t -> (desired pose, desired twist) from the pose at t = 0."""
        ...


def _frame(frame: str) -> str:
    if frame not in FRAMES:
        raise InvalidInputError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    return frame


def _direction(axis: np.ndarray, frame: str, insertion_rotation: np.ndarray) -> np.ndarray:
    return insertion_rotation @ axis if frame == "insertion" else axis


@dataclass(frozen=True)
class Hold:
    """Hold the start pose (regulation): p_d = p_0, R_d = R_0, zero twist."""

    def bind(self, start: pin.SE3, insertion_rotation: np.ndarray) -> Reference:
        pose, zero = pin.SE3(start), np.zeros(6)
        return lambda t: (pose, zero)


@dataclass(frozen=True)
class _Line:
    r"""Motion along a fixed direction a with a periodic profile s(φ), orientation held.

    .. math::  p_d(t) = p_0 + A\, s(\varphi)\, a,\qquad R_d = R_0,\qquad
               \qquad \varphi = 2\pi t / P

    Attributes:
        amplitude: A [m]; period: P [s]; axis: a (normalised); frame: "world" or
        "insertion" (a in F_r's axes at t = 0).
    """

    amplitude: float
    period: float
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    frame: str = "world"

    def __post_init__(self) -> None:
        as_vector([self.amplitude], 1, "amplitude")
        as_positive(self.period, "period")
        as_direction(self.axis, "axis")
        _frame(self.frame)

    @staticmethod
    def profile(phase: float) -> tuple[float, float]:
        """(s(φ), s'(φ))."""
        raise NotImplementedError

    def bind(self, start: pin.SE3, insertion_rotation: np.ndarray) -> Reference:
        a = _direction(as_direction(self.axis, "axis"), self.frame, insertion_rotation)
        p0, R0, w = start.translation.copy(), start.rotation.copy(), 2 * math.pi / self.period

        def reference(t: float) -> tuple[pin.SE3, np.ndarray]:
            s, ds = self.profile(w * t)
            v = self.amplitude * w * ds * a
            return pin.SE3(R0, p0 + self.amplitude * s * a), np.concatenate([v, np.zeros(3)])

        return reference


@dataclass(frozen=True)
class Sine(_Line):
    r"""Sinusoid along a direction, s(φ) = sin φ (the paper's §4 experiment).

    The paper's x_d = x_0 + 0.05 sin(πt/20) is A = 0.05 m, P = 40 s, a = world x.
    """

    @staticmethod
    def profile(phase: float) -> tuple[float, float]:
        return math.sin(phase), math.cos(phase)


@dataclass(frozen=True)
class Bump(_Line):
    r"""Out and back along a direction with zero speed at both ends, s(φ) = (1 − cos φ)/2.

    With frame "insertion" and axis (0, 0, −1) (the defaults) it pushes the link deeper
    into the opening by A and brings it back every period P.
    """

    axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    frame: str = "insertion"

    @staticmethod
    def profile(phase: float) -> tuple[float, float]:
        return 0.5 * (1.0 - math.cos(phase)), 0.5 * math.sin(phase)


@dataclass(frozen=True)
class Circle:
    r"""Circle through the start position in a plane, with an orientation swing.

    .. math::
        p_d(t) = p_0 + \rho\,[(\cos\varphi - 1)\, e_1 + \sin\varphi\, e_2],\quad
        \varphi = 2\pi t / P

        R_d(t) = \exp(\theta(t)[b]_\times)\,R_0,\quad \theta(t) = \theta_{max}\sin\varphi,\quad
        \omega_d = \dot\theta\, b

    e_1, e_2 span the plane (world axes for ``plane = "yz"``: e_1 = y, e_2 = z); b is the
    (world) axis of the orientation swing.
    """

    radius: float
    period: float
    plane: str = "yz"
    rotation_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    rotation_amplitude: float = 0.0  # [deg]

    _PLANES = {"xy": (0, 1), "yz": (1, 2), "zx": (2, 0)}

    def __post_init__(self) -> None:
        as_positive(self.radius, "radius")
        as_positive(self.period, "period")
        if self.plane not in self._PLANES:
            raise InvalidInputError(
                f"plane must be one of {', '.join(self._PLANES)}, got {self.plane!r}"
            )
        as_direction(self.rotation_axis, "rotation_axis")
        as_vector([self.rotation_amplitude], 1, "rotation_amplitude")

    def bind(self, start: pin.SE3, insertion_rotation: np.ndarray) -> Reference:
        i, j = self._PLANES[self.plane]
        e1, e2 = np.eye(3)[i], np.eye(3)[j]
        b = as_direction(self.rotation_axis, "rotation_axis")
        p0, R0, w = start.translation.copy(), start.rotation.copy(), 2 * math.pi / self.period
        theta_max = math.radians(self.rotation_amplitude)

        def reference(t: float) -> tuple[pin.SE3, np.ndarray]:
            phi = w * t
            p = p0 + self.radius * ((math.cos(phi) - 1.0) * e1 + math.sin(phi) * e2)
            v = self.radius * w * (-math.sin(phi) * e1 + math.cos(phi) * e2)
            theta = theta_max * math.sin(phi)
            R = pin.exp3(theta * b) @ R0
            omega = theta_max * w * math.cos(phi) * b
            return pin.SE3(R, p), np.concatenate([v, omega])

        return reference


@dataclass(frozen=True)
class Figure8:
    r"""A figure-eight (Lissajous 1:2) through the start position, orientation held.

    .. math::  p_d(t) = p_0 + A \sin\varphi\, a_1 + \tfrac{A}{2} \sin 2\varphi\, a_2,
               \qquad \varphi = 2\pi t / P

    Attributes:
        amplitude: A [m]; period: P [s]; axis, second_axis: a_1, a_2 (normalised);
        frame: "world" or "insertion" (the axes in F_r's axes at t = 0).
    """

    amplitude: float
    period: float
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    second_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    frame: str = "insertion"

    def __post_init__(self) -> None:
        as_vector([self.amplitude], 1, "amplitude")
        as_positive(self.period, "period")
        as_direction(self.axis, "axis")
        as_direction(self.second_axis, "second_axis")
        _frame(self.frame)

    def bind(self, start: pin.SE3, insertion_rotation: np.ndarray) -> Reference:
        a1 = _direction(as_direction(self.axis, "axis"), self.frame, insertion_rotation)
        a2 = _direction(
            as_direction(self.second_axis, "second_axis"), self.frame, insertion_rotation
        )
        p0, R0, w, A = (
            start.translation.copy(),
            start.rotation.copy(),
            2 * math.pi / self.period,
            self.amplitude,
        )

        def reference(t: float) -> tuple[pin.SE3, np.ndarray]:
            phi = w * t
            p = p0 + A * math.sin(phi) * a1 + 0.5 * A * math.sin(2 * phi) * a2
            v = A * w * (math.cos(phi) * a1 + math.cos(2 * phi) * a2)
            return pin.SE3(R0, p), np.concatenate([v, np.zeros(3)])

        return reference


@dataclass(frozen=True)
class Wobble:
    r"""An orientation wobble about a fixed axis b, position held.

    .. math::  R_d(t) = \exp(\theta_{max} \sin\varphi\,[b]_\times) R_0,\qquad
               \omega_d = \theta_{max}\,\tfrac{2\pi}{P} \cos\varphi\; b

    Attributes:
        amplitude: θ_max [deg]; period: P [s]; axis: b; frame: "world" or "insertion".
    """

    amplitude: float
    period: float
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    frame: str = "insertion"

    def __post_init__(self) -> None:
        as_vector([self.amplitude], 1, "amplitude")
        as_positive(self.period, "period")
        as_direction(self.axis, "axis")
        _frame(self.frame)

    def bind(self, start: pin.SE3, insertion_rotation: np.ndarray) -> Reference:
        b = _direction(as_direction(self.axis, "axis"), self.frame, insertion_rotation)
        p0, R0, w = start.translation.copy(), start.rotation.copy(), 2 * math.pi / self.period
        theta_max = math.radians(self.amplitude)

        def reference(t: float) -> tuple[pin.SE3, np.ndarray]:
            phi = w * t
            R = pin.exp3(theta_max * math.sin(phi) * b) @ R0
            omega = theta_max * w * math.cos(phi) * b
            return pin.SE3(R, p0), np.concatenate([np.zeros(3), omega])

        return reference


@dataclass(frozen=True)
class TwistStream:
    r"""A recorded twist stream (an operator's spacemouse), integrated to a desired pose.

    The file is a CSV with header ``t,vx,vy,vz,wx,wy,wz`` (s, m/s, rad/s; world-aligned),
    t strictly increasing from 0. Each sample is held until the next (zero-order hold);
    the pose integrates it exactly for a constant twist over each interval:

    .. math::  p_d(t) = p_d(t_i) + v_i (t - t_i),\qquad
               R_d(t) = \exp((t - t_i)[\omega_i]_\times)\, R_d(t_i)

    and the twist itself is fed forward (v_d = v_i, ω_d = ω_i). After the last sample
    the pose is held and the twist is zero.

    Attributes:
        file: the CSV path (a task file's relative path is resolved by the loader).
    """

    file: str
    samples: np.ndarray = field(init=False, repr=False, compare=False)

    COLUMNS = ("t", "vx", "vy", "vz", "wx", "wy", "wz")

    def __post_init__(self) -> None:
        object.__setattr__(self, "samples", read_twist_csv(self.file))

    def bind(self, start: pin.SE3, insertion_rotation: np.ndarray) -> Reference:
        t = self.samples[:, 0]
        twists = self.samples[:, 1:]
        positions = [start.translation.copy()]
        rotations = [start.rotation.copy()]
        for k in range(len(t) - 1):
            h = t[k + 1] - t[k]
            positions.append(positions[-1] + h * twists[k, :3])
            rotations.append(pin.exp3(h * twists[k, 3:]) @ rotations[-1])

        def reference(time: float) -> tuple[pin.SE3, np.ndarray]:
            k = int(np.searchsorted(t, time, side="right")) - 1
            if k >= len(t) - 1:
                return pin.SE3(rotations[-1], positions[-1]), np.zeros(6)
            k = max(k, 0)
            h = max(time - t[k], 0.0)
            twist = twists[k]
            R = pin.exp3(h * twist[3:]) @ rotations[k]
            return pin.SE3(R, positions[k] + h * twist[:3]), twist.copy()

        return reference


def read_twist_csv(path: str | Path) -> np.ndarray:
    """Samples (n, 7) of a twist-stream CSV (header t,vx,vy,vz,wx,wy,wz), validated."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise InvalidInputError(f"cannot read twist stream {path}: {exc.strerror}") from exc
    if not rows or tuple(h.strip() for h in rows[0]) != TwistStream.COLUMNS:
        raise InvalidInputError(
            f"twist stream {path}: the header must be {','.join(TwistStream.COLUMNS)}"
        )
    try:
        data = np.array([[float(x) for x in row] for row in rows[1:] if row], dtype=float)
    except ValueError as exc:
        raise InvalidInputError(f"twist stream {path}: {exc}") from exc
    if data.ndim != 2 or data.shape[0] < 2 or data.shape[1] != 7:
        raise InvalidInputError(f"twist stream {path}: need at least 2 rows of 7 numbers")
    if not np.all(np.isfinite(data)):
        raise InvalidInputError(f"twist stream {path}: non-finite values")
    if data[0, 0] != 0.0 or np.any(np.diff(data[:, 0]) <= 0):
        raise InvalidInputError(f"twist stream {path}: t must start at 0 and strictly increase")
    return data


TRAJECTORIES: dict[str, type] = {
    "hold": Hold,
    "sine": Sine,
    "bump": Bump,
    "circle": Circle,
    "figure8": Figure8,
    "wobble": Wobble,
    "twist_stream": TwistStream,
}
