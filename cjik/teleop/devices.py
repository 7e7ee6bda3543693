"""Operator input devices: one small interface, ``read(now) -> DeviceReading | None``.

A device returns the operator's latest twist [v; ω] (in the frame the front end declares),
its buttons and the reading's time stamp, or None when it has nothing new (a silent
device: the controller's command timeout then halts the arm). Devices here:

- :class:`FileDevice`: a recorded or scripted CSV with header ``t,vx,vy,vz,wx,wy,wz,deadman``
  (rows at any rate, gaps allowed: a gap is a silent device);
- :class:`ScriptedDevice`: a Python function of time (tests, demos);
- :class:`SpaceMouse`: a 3Dconnexion SpaceMouse through ``pyspacemouse`` 2.x (the
  ``[teleop]`` extra);
- :class:`MouseDevice`: a target dragged with the mouse in the viewer (the scene's mocap
  body ``teleop_target``: double-click it, then Ctrl + right-drag to move it, Ctrl +
  left-drag to turn it), a pose goal for :meth:`cjik.Teleop.target`.

The keyboard is the browser console's (:mod:`cjik.console.operator`: keys held, never
toggled) and the terminal's (:mod:`cjik.ros.operator`); MuJoCo's viewer reports key presses
only, so none is bound there.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from cjik.exceptions import InvalidInputError
from cjik.optional import require

COLUMNS = ("t", "vx", "vy", "vz", "wx", "wy", "wz", "deadman")


@dataclass(frozen=True)
class DeviceReading:
    """One reading: the twist (6,) [m/s, rad/s], the buttons, the stamp [s]; ``deadman`` is
    the operator's enable; ``pose``, if given, is a pose goal (world frame) instead of the
    twist."""

    twist: np.ndarray
    deadman: bool
    stamp: float
    buttons: tuple[bool, ...] = ()
    pose: pin.SE3 | None = None


class Device(Protocol):
    """What the teleoperation loop reads once per control cycle."""

    def read(self, now: float) -> DeviceReading | None: ...


class FileDevice:
    """Rows of a CSV (header ``t,vx,vy,vz,wx,wy,wz,deadman``), each delivered once when the
    clock passes its ``t``; between rows the device is silent.

    Args:
        path: the CSV file (t [s] non-decreasing from any start, world or tool twists as
            the front end declares, deadman 0/1).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.rows = read_device_csv(self.path)
        self._next = 0

    def reset(self) -> None:
        self._next = 0

    def read(self, now: float) -> DeviceReading | None:
        """The latest row with t ≤ now not delivered yet (earlier ones are superseded)."""
        rows, k = self.rows, self._next
        while k < len(rows) and rows[k, 0] <= now + 1e-12:
            k += 1
        if k == self._next:
            return None
        self._next = k
        row = rows[k - 1]
        return DeviceReading(row[1:7].copy(), bool(row[7] > 0.5), float(row[0]))


class ScriptedDevice:
    """A device driven by ``script(now) -> (twist, deadman) | None`` (None: silent)."""

    def __init__(self, script: Callable[[float], tuple[Any, bool] | None]) -> None:
        self.script = script

    def reset(self) -> None:
        pass

    def read(self, now: float) -> DeviceReading | None:
        out = self.script(now)
        if out is None:
            return None
        twist, deadman = out
        return DeviceReading(np.asarray(twist, dtype=float), bool(deadman), float(now))


class SpaceMouse:
    """A 3Dconnexion SpaceMouse through ``pyspacemouse`` 2.x (``pip install "cjik[teleop]"``).

    The device's six axes (x, y, z, roll, pitch, yaw in [−1, 1]) map to [v; ω] scaled by
    ``max_linear`` / ``max_angular``; ``deadman_button`` is the button that enables motion
    (None: always enabled, as the spacenav driver's twist topic is).

    Args:
        max_linear, max_angular: the command at full deflection [m/s, rad/s].
        deadman_button: index of the enabling button, or None.
        device: an already opened device object with ``read()`` returning a state with
            x, y, z, roll, pitch, yaw, t and buttons (tests pass a fake one); default:
            ``pyspacemouse.open()``.
    """

    def __init__(
        self,
        max_linear: float = 0.05,
        max_angular: float = 0.3,
        deadman_button: int | None = 0,
        device: Any = None,
    ) -> None:
        if device is None:
            pyspacemouse = require("pyspacemouse", "teleop", "the SpaceMouse device")
            device = pyspacemouse.open()
            if not device:
                raise InvalidInputError("no SpaceMouse found (pyspacemouse.open() failed)")
        self.device = device
        self.scale = np.r_[[max_linear] * 3, [max_angular] * 3]
        self.deadman_button = deadman_button
        self._stamp = -math.inf

    def reset(self) -> None:
        self._stamp = -math.inf

    def read(self, now: float) -> DeviceReading | None:
        state = self.device.read()
        if state is None:
            return None
        axes = np.array([state.x, state.y, state.z, state.roll, state.pitch, state.yaw], float)
        if not np.all(np.isfinite(axes)):
            return None  # a garbled HID report: treat as silence
        buttons = tuple(bool(b) for b in getattr(state, "buttons", ()))
        stamp = float(getattr(state, "t", now))
        if stamp <= self._stamp:
            return None  # nothing new since the last read
        self._stamp = stamp
        deadman = True
        if self.deadman_button is not None:
            deadman = len(buttons) > self.deadman_button and buttons[self.deadman_button]
        return DeviceReading(np.clip(axes, -1.0, 1.0) * self.scale, deadman, now, buttons)


class MouseDevice:
    """The scene's mocap target, dragged with the mouse in the MuJoCo viewer (the convention
    of mink's examples): each read gives its pose as a goal, with the deadman on.

    Args:
        body: the mocap body's name in the scene (``cjik.sim.scene.TARGET_BODY``).
    """

    def __init__(self, body: str = "teleop_target") -> None:
        self.body = body
        self._data: Any = None
        self._mocap = -1

    def attach(self, model: Any, data: Any) -> None:
        """Read the target from this MuJoCo model and data (the loop's)."""
        import mujoco

        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.body)
        if body < 0 or model.body_mocapid[body] < 0:
            raise InvalidInputError(f"the scene has no mocap body {self.body!r} to drag")
        self._data, self._mocap = data, int(model.body_mocapid[body])

    def reset(self) -> None:
        pass

    def read(self, now: float) -> DeviceReading | None:
        if self._data is None:
            return None
        position = np.array(self._data.mocap_pos[self._mocap], dtype=float)
        w, x, y, z = (float(v) for v in self._data.mocap_quat[self._mocap])
        rotation = pin.Quaternion(w, x, y, z).normalized().matrix()
        return DeviceReading(np.zeros(6), True, now, pose=pin.SE3(rotation, position))


def read_device_csv(path: Path) -> np.ndarray:
    """Rows (n, 8) of a device CSV (header t,vx,vy,vz,wx,wy,wz,deadman), validated."""
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise InvalidInputError(f"cannot read device file {path}: {exc.strerror}") from exc
    if not rows or tuple(h.strip() for h in rows[0]) != COLUMNS:
        raise InvalidInputError(f"device file {path}: the header must be {','.join(COLUMNS)}")
    try:
        data = np.array([[float(x) for x in row] for row in rows[1:] if row], dtype=float)
    except ValueError as exc:
        raise InvalidInputError(f"device file {path}: {exc}") from exc
    if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] != len(COLUMNS):
        raise InvalidInputError(f"device file {path}: need rows of {len(COLUMNS)} numbers")
    if not np.all(np.isfinite(data)):
        raise InvalidInputError(f"device file {path}: non-finite values")
    if np.any(np.diff(data[:, 0]) < 0):
        raise InvalidInputError(f"device file {path}: t must not decrease")
    return data


def write_device_csv(path: str | Path, rows: np.ndarray) -> Path:
    """Write rows (n, 8) as a device CSV."""
    path = Path(path)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for row in np.asarray(rows, dtype=float):
            writer.writerow([repr(float(x)) for x in row[:7]] + [int(row[7] > 0.5)])
    return path
