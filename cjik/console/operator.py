"""The page's inputs as a teleoperation device, and who holds control.

The page sends its whole input state — which jog keys are held, whether the deadman is
held, the speeds, the frame — on every change and at least every 50 ms while it is
connected and visible. :class:`ConsoleInput` turns the latest state into a
:class:`cjik.teleop.devices.DeviceReading` at each control step:

- **hold to enable**: the deadman counts as held only while the page says so *and* its
  last message is younger than ``input_timeout`` (0.25 s). A release, a hidden tab (the
  page sends a release at once), a closed connection (the server releases at once) or a
  page silent for ``input_timeout`` (frozen, or its network stalled) therefore give
  ``deadman=False``, and :class:`cjik.Teleop` halts: the twist ramps to zero over its
  ``halt_time``, θ̇ = 0 within 0.25 s of the release (0.5 s of a page's last message).
  It is never latched. (A page stalls for more than 0.1 s now and then — garbage
  collection, a screenshot, a loaded machine — so the timeout is not Teleop's 0.1 s:
  that would halt a held arm on every stall.)
- **jog**: W/S, A/D, R/F along ±x, ±y, ±z at the translation speed; I/K, J/L, U/O about
  ±x, ±y, ±z at the rotation speed, in the frame chosen on the page (world, tool,
  insertion). Opposite keys cancel. No key does anything but the command.
- **pose target**: a pose dragged on the page (the gizmo) is a goal for
  :meth:`cjik.Teleop.target`; a jog key clears it.
- **emergency stop**: latches ``deadman=False`` until a reset on the page.
- **reset of a contact hold** (``--domain``): :meth:`ConsoleInput.ask_reset` sets
  ``reset_asked``, which :class:`cjik.ros.operator.Operator` reads as it reads a terminal
  keyboard's Z: one True on the bridge's reset topic, the flag cleared.

:class:`ControlDesk` lets one page hold control at a time; the others see the same scene
and status and may take control only after it was handed over (or its page left).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from cjik.exceptions import InvalidInputError
from cjik.teleop.controller import FRAMES
from cjik.teleop.devices import DeviceReading

#: jog keys (KeyboardEvent.code on the page) → (twist component, sign)
JOG_KEYS: Mapping[str, tuple[int, int]] = {
    "KeyW": (0, 1), "KeyS": (0, -1), "KeyA": (1, 1), "KeyD": (1, -1),
    "KeyR": (2, 1), "KeyF": (2, -1), "KeyI": (3, 1), "KeyK": (3, -1),
    "KeyJ": (4, 1), "KeyL": (4, -1), "KeyU": (5, 1), "KeyO": (5, -1),
}  # fmt: skip
MAX_LINEAR = 0.05  #: the speed slider's range [m/s]
MAX_ANGULAR = 0.3  #: [rad/s]


@dataclass(frozen=True)
class InputState:
    """One message of the page: held keys, deadman, speeds [m/s, rad/s], frame."""

    keys: frozenset[str]
    deadman: bool
    linear: float
    angular: float
    frame: str

    @classmethod
    def parse(cls, message: Mapping[str, object]) -> InputState:
        """The page's ``input`` message, checked (InvalidInputError on anything else)."""
        keys = message.get("keys", [])
        if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
            raise InvalidInputError("input.keys must be a list of key codes")
        unknown = sorted(set(keys) - set(JOG_KEYS))
        if unknown:
            raise InvalidInputError(f"unknown jog keys {unknown}; valid: {sorted(JOG_KEYS)}")
        deadman = message.get("deadman", False)
        if not isinstance(deadman, bool):
            raise InvalidInputError("input.deadman must be true or false")
        frame = message.get("frame", "world")
        if frame not in FRAMES:
            raise InvalidInputError(f"unknown frame {frame!r}; valid: {', '.join(FRAMES)}")
        linear = _speed(message.get("linear", 0.01), MAX_LINEAR, "input.linear")
        angular = _speed(message.get("angular", 0.05), MAX_ANGULAR, "input.angular")
        return cls(frozenset(keys), deadman, linear, angular, str(frame))


def _speed(value: object, top: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInputError(f"{name} must be a finite number")
    if not 0.0 <= value <= top:
        raise InvalidInputError(f"{name} must be in [0, {top:g}], got {value!r}")
    return float(value)


def parse_pose(message: Mapping[str, object]) -> pin.SE3:
    """A ``target`` message's pose: position [m] and quaternion (w, x, y, z), world frame."""
    p, quat = message.get("position"), message.get("quaternion")
    try:
        p = np.asarray(p, dtype=float)
        quat = np.asarray(quat, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"target: position and quaternion must be numbers: {exc}") from exc
    if (
        p.shape != (3,)
        or quat.shape != (4,)
        or not (np.isfinite(p).all() and np.isfinite(quat).all())
    ):
        raise InvalidInputError("target: position (3) and quaternion (4) must be finite")
    norm = float(np.linalg.norm(quat))
    if norm < 1e-6:
        raise InvalidInputError("target: the quaternion is zero")
    w, x, y, z = quat / norm
    return pin.SE3(pin.Quaternion(w, x, y, z).matrix(), p)


class ConsoleInput:
    """The console as a device (module docstring); thread-safe (the server writes, the
    control loop reads).

    Args:
        input_timeout: a page's state older than this is no longer held [s].
        clock: the time base of freshness (``time.monotonic``).
    """

    def __init__(
        self, input_timeout: float = 0.25, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.input_timeout = input_timeout
        self.clock = clock
        self._lock = threading.Lock()
        self._state = InputState(frozenset(), False, 0.01, 0.05, "world")
        self._received = -math.inf
        self._pose: pin.SE3 | None = None
        self.estop = False
        # read and cleared by cjik.ros.operator.Operator.spin_once: a reset published once
        self.reset_asked = False
        self.gaps: list[tuple[float, float]] = []  # (time, gap since the previous message)

    # -- written by the server (the page holding control) ----------------------------------
    def update(self, state: InputState) -> None:
        with self._lock:
            now = self.clock()
            self.gaps = [g for g in self.gaps if g[0] > now - 1.0] + [(now, now - self._received)]
            self._state, self._received = state, now
            if state.keys:
                self._pose = None  # a jog key takes over from a pose target

    def set_target(self, pose: pin.SE3) -> None:
        with self._lock:
            self._pose = pose

    def release(self) -> None:
        """Nothing held (the controlling page left, hid, or handed over)."""
        with self._lock:
            self._state = InputState(frozenset(), False, self._state.linear,
                                     self._state.angular, self._state.frame)  # fmt: skip
            self._pose = None

    def emergency_stop(self) -> None:
        with self._lock:
            self.estop = True
            self._pose = None

    def reset_stop(self) -> None:
        with self._lock:
            self.estop = False

    def ask_reset(self) -> None:
        """Ask the bridge to resume from a contact hold: the
        :class:`cjik.ros.operator.Operator` that reads this device publishes one True on
        the reset topic at its next cycle (asks before then make that one)."""
        self.reset_asked = True

    def largest_gap(self) -> float:
        """The longest wait between two of the page's messages over the last second [s]."""
        with self._lock:
            now = self.clock()
            gaps = [g for t, g in self.gaps if t > now - 1.0]
            return max(gaps) if gaps and now - self._received < 1.0 else math.nan

    # -- read by the control loop --------------------------------------------------------
    @property
    def frame(self) -> str:
        return self._state.frame

    def held(self) -> tuple[bool, frozenset[str]]:
        """(deadman held, jog keys held), freshness and e-stop applied."""
        with self._lock:
            fresh = self.clock() - self._received <= self.input_timeout
            state = self._state
            deadman = state.deadman and fresh and not self.estop
            return deadman, state.keys if fresh else frozenset()

    def twist(self) -> np.ndarray:
        """The jog twist [v; ω] of the held keys, in the page's frame [m/s, rad/s]."""
        _, keys = self.held()
        state = self._state
        twist = np.zeros(6)
        for key in keys:
            component, sign = JOG_KEYS[key]
            twist[component] += sign * (state.linear if component < 3 else state.angular)
        return twist

    def read(self, now: float) -> DeviceReading:
        """A reading every control step (fresh stamp: Teleop's own timeout never fires while
        the page is there; the deadman carries the page's presence)."""
        deadman, _ = self.held()
        with self._lock:
            pose = self._pose
        return DeviceReading(self.twist(), deadman, now, pose=pose if deadman else None)


class ControlDesk:
    """Which connected page holds control (at most one); the others are view-only."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.holder: str | None = None

    def join(self, client: str) -> bool:
        """A page connects: it holds control if nobody does; returns whether it does."""
        with self._lock:
            if self.holder is None:
                self.holder = client
            return self.holder == client

    def leave(self, client: str) -> bool:
        """A page leaves; True if it held control (which is then free)."""
        with self._lock:
            if self.holder == client:
                self.holder = None
                return True
            return False

    def hand_over(self, client: str) -> bool:
        """The holder gives control up (another page may then take it)."""
        return self.leave(client)

    def take(self, client: str) -> bool:
        """A page takes control if it is free."""
        return self.join(client)

    def holds(self, client: str) -> bool:
        return self.holder == client
