r"""An operator on the ROS 2 wire: a device's twists and deadman for ``cjik bridge``.

:class:`Operator` reads a teleoperation device (:mod:`cjik.teleop.devices`: a CSV file, a
SpaceMouse, or the terminal keyboard here) at a fixed rate and publishes what the bridge
takes (:mod:`cjik.ros.bridge`, the same topic names and QoS from the same
:class:`~cjik.ros.bridge.BridgeConfig`):

- geometry_msgs/TwistStamped on ``topics.twist`` (``/cjik/twist``): the device's twist
  [m/s, rad/s], ``header.frame_id`` the frame (``world``, ``tool`` or ``insertion``),
  ``header.stamp`` the wall clock at publication (the bridge's stale-command watchdog
  compares it with its own clock: both on this host, or on synchronised clocks);
- std_msgs/Bool on ``topics.enable`` (``/cjik/enable``): the deadman, written just before
  each twist so the bridge takes them together.

Each reading the device gives is published once; a silent device (None) publishes nothing,
so the bridge's watchdog halts the arm (``command_timeout`` 0.1 s, then its 0.15 s ramp).
It reads back the bridge's diagnostic_msgs/DiagnosticArray on ``topics.status``
(``/cjik/status``: level, state, solver status, axis distance, the reason) for a live
status line. On every exit — the end of ``duration``, the end of a CSV, the ``stop`` event,
SIGINT, SIGTERM, an error — it publishes the deadman released and a zero twist.

**The terminal keyboard** (:class:`TerminalKeyboard`, :class:`KeyHoldRule`). A terminal
reports key presses and its auto-repeat of a held key, never a release, and it repeats only
the last key pressed (one motion at a time). The hold rule:

- a motion key (W/S, A/D, R/F: ±x, ±y, ±z; I/K, J/L, U/O: about ±x, ±y, ±z) counts as
  held from its press for ``first_gap`` (0.5 s: it bridges the terminal's auto-repeat
  delay, 0.25 s on the Linux console, 0.5 s on GNOME and macOS; X11's default is 0.66 s,
  give ``first_gap`` 0.7 there), and after each repeat for ``repeat_gap`` (0.1 s: 2.5
  repeat intervals at 25-33 Hz). An event within ``repeat_gap`` of the key's previous one
  is a repeat, any other a fresh press;
- the deadman is on while a motion key counts as held, or while the latch is on: the space
  bar toggles it, and it drops by itself ``latch_timeout`` (3 s) after the last key event
  (a forgotten latch does not leave the arm enabled); X drops every key and the latch at
  once; Z asks the bridge to reset a contact hold (a True on its reset topic); Q quits (so
  does Ctrl-C);
- latency: a held key's motion ends ``repeat_gap`` (≤ 0.1 s) after its release, plus
  the key poll (one period, 25 ms at 40 Hz) and the bridge's 0.15 s halting ramp; a single
  tap moves the arm for ``first_gap`` (0.5 s), its start limited by the bridge's
  acceleration limit (0.05 m/s²: 1 cm/s is reached after 0.2 s).

:class:`RawTerminal` puts the terminal in cbreak mode (no echo, no line buffering; Ctrl-C
still raises SIGINT) and restores it on exit, on errors and on signals (its ``with``
block); escape sequences (arrow keys) are dropped.
"""

from __future__ import annotations

import math
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np

from cjik.exceptions import InvalidInputError
from cjik.ros import messages as m
from cjik.ros.bridge import _QOS, BridgeConfig, describe_status
from cjik.ros.messages import to_time
from cjik.ros.transport import Participant
from cjik.teleop.controller import FRAMES
from cjik.teleop.devices import Device, DeviceReading

__all__ = [
    "KEY_AXES",
    "BridgeStatus",
    "KeyHoldRule",
    "Operator",
    "RawTerminal",
    "TerminalKeyboard",
]

#: terminal keys (lower case; upper case means the same) → (twist component, sign)
KEY_AXES: dict[str, tuple[int, float]] = {
    "w": (0, 1.0), "s": (0, -1.0), "a": (1, 1.0), "d": (1, -1.0),
    "r": (2, 1.0), "f": (2, -1.0), "i": (3, 1.0), "k": (3, -1.0),
    "j": (4, 1.0), "l": (4, -1.0), "u": (5, 1.0), "o": (5, -1.0),
}  # fmt: skip
LATCH_KEY, STOP_KEY, QUIT_KEY, RESET_KEY = " ", "x", "q", "z"
_ESCAPE = re.compile(r"\x1b(\[[0-9;?]*[ -/]*[@-~]|O.|.)?", re.DOTALL)  # CSI, SS3, or ESC x


@dataclass(frozen=True)
class KeyHoldRule:
    """When a terminal key counts as held (module docstring). Times [s].

    Attributes:
        first_gap: a fresh press holds this long (longer than the terminal's auto-repeat
            delay, so a held key moves without a pause before its repeats).
        repeat_gap: a repeat holds this long; an event closer than this to the key's
            previous one is a repeat (longer than the repeat interval, 30-40 ms).
        latch_timeout: the space bar's latch drops this long after the last key event.
    """

    first_gap: float = 0.5
    repeat_gap: float = 0.1
    latch_timeout: float = 3.0

    def __post_init__(self) -> None:
        for name in ("first_gap", "repeat_gap", "latch_timeout"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InvalidInputError(f"{name} must be a number of seconds, got {value!r}")
            if not (math.isfinite(value) and 0 < value <= 10):
                raise InvalidInputError(f"{name} must be in (0, 10] s, got {value!r}")
        if self.repeat_gap > self.first_gap:
            raise InvalidInputError(
                f"repeat_gap ({self.repeat_gap:g} s) must not exceed first_gap "
                f"({self.first_gap:g} s)"
            )


class TerminalKeyboard:
    """Motion keys from a terminal as a device (module docstring: the hold rule).

    Feed it key events with :meth:`key` (tests, or any front end), or give it a ``terminal``
    (:class:`RawTerminal`) whose pending keys each :meth:`read` takes, stamped with the read's
    time. Every :meth:`read` returns a reading (the keyboard is never silent: the deadman is
    published explicitly, released when nothing is held).

    Args:
        max_linear, max_angular: the command of a held key [m/s, rad/s].
        rule: :class:`KeyHoldRule`.
        terminal: an object with ``read_keys() -> str`` (the keys typed since the last call).
    """

    def __init__(
        self,
        max_linear: float = 0.01,
        max_angular: float = 0.05,
        rule: KeyHoldRule | None = None,
        terminal: Any = None,
    ) -> None:
        for name, value in (("max_linear", max_linear), ("max_angular", max_angular)):
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"{name} must be > 0, got {value!r}")
        self.scale = np.r_[[float(max_linear)] * 3, [float(max_angular)] * 3]
        self.rule = KeyHoldRule() if rule is None else rule
        self.terminal = terminal
        self.quit = False
        self.reset_asked = False  # Z pressed: the operator publishes a reset (once)
        self.reset()

    def reset(self) -> None:
        """Nothing held, latch off (the quit request stays)."""
        self._last: dict[str, float] = {}  # key → time of its latest event
        self._until: dict[str, float] = {}  # key → held until
        self.latched = False
        self._last_event = -math.inf

    def key(self, char: str, now: float) -> None:
        """One key event (a press or an auto-repeat) at ``now`` [s]."""
        c = char.lower()
        self._last_event = now
        if c in KEY_AXES:
            previous = self._last.get(c, -math.inf)
            repeat = now - previous <= self.rule.repeat_gap
            self._until[c] = now + (self.rule.repeat_gap if repeat else self.rule.first_gap)
            self._last[c] = now
        elif c == LATCH_KEY:
            self.latched = not self.latched
        elif c == STOP_KEY:
            self._until.clear()
            self.latched = False
        elif c == RESET_KEY:
            self.reset_asked = True
        elif c == QUIT_KEY:
            self.quit = True
            self._until.clear()
            self.latched = False

    def held(self, now: float) -> dict[int, float]:
        """Twist component → sign of the keys held at ``now`` (on one axis the key with the
        latest event wins)."""
        latest: dict[int, tuple[float, float]] = {}
        for c, until in self._until.items():
            if now <= until:
                component, sign = KEY_AXES[c]
                t = self._last[c]
                if component not in latest or t >= latest[component][0]:
                    latest[component] = (t, sign)
        return {component: sign for component, (_, sign) in latest.items()}

    def deadman(self, now: float) -> bool:
        """A motion key held, or the latch on and a key event within ``latch_timeout``."""
        if self.latched and now - self._last_event > self.rule.latch_timeout:
            self.latched = False  # a forgotten latch drops by itself
        return bool(self.held(now)) or self.latched

    def read(self, now: float) -> DeviceReading:
        """Take the terminal's pending keys (stamped ``now``), then the held keys' twist and
        the deadman at ``now``."""
        if self.terminal is not None:
            for char in self.terminal.read_keys():
                self.key(char, now)
        twist = np.zeros(6)
        for component, sign in self.held(now).items():
            twist[component] = sign * self.scale[component]
        return DeviceReading(twist, self.deadman(now), float(now))


class RawTerminal:
    """The terminal on ``stream`` (stdin) in cbreak mode while in its ``with`` block: keys
    arrive one by one without echo, Ctrl-C still raises SIGINT; the previous mode is restored
    on leaving the block (normally, on an exception, or after a signal ended the loop).

    Raises InvalidInputError when ``stream`` is not a terminal.
    """

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = sys.stdin if stream is None else stream
        try:
            tty_ok = self.stream.isatty()
        except (AttributeError, ValueError):  # closed or not a file
            tty_ok = False
        if not tty_ok:
            raise InvalidInputError(
                "--device keyboard reads key presses from a terminal, but stdin is not a "
                "terminal (run it in one, or give --device csv FILE)"
            )
        self.fd = self.stream.fileno()
        self._saved: list[Any] | None = None

    def __enter__(self) -> RawTerminal:
        import termios
        import tty

        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd, termios.TCSANOW)
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()

    def restore(self) -> None:
        """Put the terminal back as it was (idempotent)."""
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def read_keys(self) -> str:
        """The keys typed since the last call (never blocks), escape sequences removed."""
        import select

        chunks = []
        for _ in range(16):  # bounded: at most 16 × 1 KiB per call
            ready, _, _ = select.select([self.fd], [], [], 0.0)
            if not ready:
                break
            data = os.read(self.fd, 1024)
            if not data:
                break
            chunks.append(data.decode("utf-8", errors="ignore"))
        return _ESCAPE.sub("", "".join(chunks))


@dataclass
class BridgeStatus:
    """What the operator heard of the bridge on /cjik/status.

    Attributes:
        heard: status messages received.
        level, message, values: the latest (DiagnosticStatus level, message, key → value).
        max_axis_distance_mm: the largest axis distance reported [mm] (NaN: none).
        states: every ``state`` value seen.
    """

    heard: int = 0
    level: int | None = None
    message: str = ""
    values: dict[str, str] = field(default_factory=dict)
    max_axis_distance_mm: float = math.nan
    states: set[str] = field(default_factory=set)

    def take(self, msg: m.DiagnosticArray) -> None:
        """Read one DiagnosticArray (its status named "cjik", else its first)."""
        if not msg.status:
            return
        status = next((s for s in msg.status if s.name == "cjik"), msg.status[0])
        self.heard += 1
        self.level, self.message = int(status.level), status.message
        self.values = {v.key: v.value for v in status.values}
        self.states.add(self.values.get("state", "?"))
        try:
            distance = float(self.values.get("axis_distance_mm", "nan"))
        except ValueError:
            distance = math.nan
        if math.isfinite(distance) and not distance <= self.max_axis_distance_mm:
            self.max_axis_distance_mm = distance

    @property
    def engaged(self) -> bool:
        """The bridge has valid, fresh joint states (its state is neither stale nor fault)."""
        return self.heard > 0 and self.values.get("state") not in (None, "stale", "fault")

    def describe(self) -> str:
        """One line: level, state, solver status, axis distance, the reason."""
        if self.level is None:
            return "not heard yet"
        return describe_status(self.level, self.message, self.values)


class Operator:
    """Publishes a device's twists and deadman to the bridge (module docstring).

    Args:
        participant: the DDS participant.
        device: ``read(now) -> DeviceReading | None`` (``now``: seconds since the operator
            started reading it: a CSV's clock).
        config: the bridge's :class:`BridgeConfig` (topics and QoS); default: the defaults.
        frame: ``"world"``, ``"tool"`` or ``"insertion"`` (the twist's ``header.frame_id``).
        rate: how often the device is read [Hz].

    Attributes:
        published, with_deadman: twists published from the device (in all, with the
            deadman on); halts: the halts published (deadman released, zero twist).
        last: the last (twist, deadman) published.
        status: :class:`BridgeStatus`.
        elapsed: seconds since the device started being read (0 before).
        waited: seconds spent waiting for the bridge.
        running: the device is being read (the bridge was ready).
    """

    def __init__(
        self,
        participant: Participant,
        device: Device,
        config: BridgeConfig | None = None,
        frame: str = "world",
        rate: float = 40.0,
    ) -> None:
        if frame not in FRAMES:
            raise InvalidInputError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
        if isinstance(rate, bool) or not (math.isfinite(rate) and 0 < rate <= 1000):
            raise InvalidInputError(f"rate must be in (0, 1000] Hz, got {rate!r}")
        self.config = config = BridgeConfig() if config is None else config
        self.device, self.frame, self.rate = device, frame, float(rate)
        topics, qos = config.topics, config.qos
        self._enable = participant.publisher(topics["enable"], m.Bool, _QOS[qos["enable"]])
        self._twist = participant.publisher(topics["twist"], m.TwistStamped, _QOS[qos["twist"]])
        self._reset = participant.publisher(topics["reset"], m.Bool, _QOS[qos["reset"]])
        self.resets = 0
        self._status = participant.subscriber(
            topics["status"], m.DiagnosticArray, _QOS[qos["status"]]
        )
        self.published = 0
        self.with_deadman = 0
        self.halts = 0
        self.last: tuple[np.ndarray, bool] = (np.zeros(6), False)
        self.status = BridgeStatus()
        self.elapsed = 0.0
        self.waited = 0.0
        self.running = False

    # -- one step ------------------------------------------------------------------------------
    def publish(self, twist: np.ndarray, deadman: bool, stamp: float | None = None) -> None:
        """Publish the deadman, then the twist stamped ``stamp`` (default: the wall clock)."""
        v = np.asarray(twist, dtype=float)
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            raise InvalidInputError(f"a twist is 6 finite numbers, got {twist!r}")
        self._write(v, bool(deadman), time.time() if stamp is None else stamp)
        self.published += 1
        self.with_deadman += bool(deadman)

    def _write(self, v: np.ndarray, deadman: bool, stamp: float) -> None:
        self._enable.write(m.Bool(deadman))
        msg = m.TwistStamped(
            header=m.Header(stamp=to_time(stamp), frame_id=self.frame),
            twist=m.Twist(
                linear=m.Vector3(*map(float, v[:3])), angular=m.Vector3(*map(float, v[3:]))
            ),
        )
        self._twist.write(msg)
        self.last = (v.copy(), deadman)

    def halt(self) -> None:
        """Publish the deadman released and a zero twist (not counted in :attr:`published`)."""
        self._write(np.zeros(6), False, time.time())
        self.halts += 1

    def listen(self) -> None:
        """Take the bridge's status messages that have arrived."""
        for _ in range(16):  # bounded: 16 × 64 messages at most
            got = self._status.take(64)
            for msg in got:
                self.status.take(msg)
            if len(got) < 64:
                break

    def spin_once(self, now: float) -> DeviceReading | None:
        """Listen, read the device at ``now`` (its clock [s]) and publish its reading, if
        any (a reading that is not finite is dropped: silence). Returns the reading."""
        self.listen()
        reading = self.device.read(now)
        if getattr(self.device, "reset_asked", False):  # a keyboard's Z
            self.device.reset_asked = False  # type: ignore[attr-defined]
            self._reset.write(m.Bool(True))
            self.resets += 1
        if reading is None or reading.pose is not None:
            return None
        if not np.all(np.isfinite(reading.twist)):
            return None
        self.publish(reading.twist, reading.deadman)
        return reading

    def ready(self) -> bool:
        """The bridge is engaged and hears this operator (both publishers matched)."""
        return self.status.engaged and self._twist.matched() >= 1 and self._enable.matched() >= 1

    # -- the process loop ----------------------------------------------------------------------
    def run(
        self,
        duration: float | None = None,
        until: float | None = None,
        tail: float = 1.0,
        wait: bool = True,
        stop: threading.Event | None = None,
        report: Callable[[Operator], None] | None = None,
        report_every: float = 1.0,
        on_wait: Callable[[Operator], None] | None = None,
    ) -> bool:
        """Wait for the bridge (``wait``; reading and discarding the device, so keys typed
        meanwhile do nothing), then read and publish at :attr:`rate` until ``until``
        [s of the device's clock: a CSV's end], and listen ``tail`` [s] more; the whole run
        bounded by ``duration`` [s], the ``stop`` event, SIGINT or SIGTERM (handled when
        called from the main thread), or the device's ``quit``. Publishes a halt on every
        exit. ``report(self)`` every ``report_every`` [s] (also while waiting: then
        :attr:`published` is 0); ``on_wait(self)`` once when waiting starts. Returns whether the bridge got ready (always True without
        ``wait``)."""
        stop = threading.Event() if stop is None else stop
        previous: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda *_: stop.set())
        start = time.monotonic()
        deadline = math.inf if duration is None else start + float(duration)
        period = 1.0 / self.rate
        ready = not wait
        try:
            if wait:
                ready = self._wait(deadline, stop, period, on_wait, report, report_every)
            if ready:
                self._loop(deadline, until, tail, stop, period, report, report_every)
        finally:
            try:
                self.halt()
                linger = time.monotonic() + min(0.2, period * 4)
                while time.monotonic() < linger:  # let the halt go out; hear the reaction
                    self.listen()
                    time.sleep(0.01)
            finally:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)
        return ready

    def _wait(
        self,
        deadline: float,
        stop: threading.Event,
        period: float,
        on_wait: Callable[[Operator], None] | None,
        report: Callable[[Operator], None] | None,
        report_every: float,
    ) -> bool:
        t0 = time.monotonic()
        next_report = t0 + report_every
        if on_wait is not None:
            on_wait(self)
        while not stop.is_set() and time.monotonic() < deadline:
            self.listen()
            if report is not None and time.monotonic() >= next_report:
                self.waited = time.monotonic() - t0
                report(self)  # (what the bridge says while it is not ready)
                next_report = max(next_report + report_every, time.monotonic())
            self.device.read(0.0)  # discarded (a keyboard's quit still counts)
            if getattr(self.device, "quit", False):
                break
            if self.ready():
                self.waited = time.monotonic() - t0
                reset = getattr(self.device, "reset", None)
                if reset is not None:
                    reset()
                return True
            stop.wait(min(period, 0.05))
        self.waited = time.monotonic() - t0
        return False

    def _loop(
        self,
        deadline: float,
        until: float | None,
        tail: float,
        stop: threading.Event,
        period: float,
        report: Callable[[Operator], None] | None,
        report_every: float,
    ) -> None:
        start = time.monotonic()
        self.running = True
        end = math.inf if until is None else start + float(until)
        wake, next_report = start, start + report_every
        while not stop.is_set() and not getattr(self.device, "quit", False):
            now = time.monotonic()
            if now >= deadline or now >= end + tail:
                break
            self.elapsed = now - start
            if now <= end + period:  # (one cycle more: the device's last row is due at end)
                self.spin_once(self.elapsed)
            else:
                self.listen()  # the device is done: silence, the bridge's watchdog halts
            if report is not None and now >= next_report:
                report(self)
                next_report = max(next_report + report_every, now)
            wake += period
            pause = wake - time.monotonic()
            if pause < -period:  # fell behind: do not catch up
                wake = time.monotonic()
            elif pause > 0:
                stop.wait(min(pause, max(0.0, deadline - time.monotonic())))
        self.elapsed = time.monotonic() - start
