"""``cjik operator [--device keyboard|spacemouse|csv] [FILE] ...``: an operator of ``cjik bridge``
from the shell (:mod:`cjik.ros.operator`).

It publishes geometry_msgs/TwistStamped on the bridge's twist topic (``/cjik/twist``,
``header.frame_id`` = ``--frame``) and the std_msgs/Bool deadman on its enable topic
(``/cjik/enable``), with the names and QoS of ``--config`` (the bridge's TOML), from:

- ``keyboard`` (default): the terminal's keys (W/S, A/D, R/F along ±x, ±y, ±z; I/K, J/L,
  U/O about them; space toggles a deadman latch that drops 3 s after the last key; X stops
  everything; Q or Ctrl-C quits). A key counts as held from its press for
  ``--repeat-delay`` (0.5 s, longer than the terminal's auto-repeat delay) and from each
  auto-repeat for 0.1 s; the deadman is on while a key is held or the latch is on. The
  terminal is in cbreak mode while it runs and restored on every exit;
- ``spacemouse``: a 3Dconnexion SpaceMouse through pyspacemouse (``[teleop]`` extra), button
  0 the deadman;
- ``csv FILE``: rows ``t,vx,vy,vz,wx,wy,wz,deadman`` played in real time from when the bridge
  is ready, then nothing more is published (the bridge's stale-command watchdog halts the
  arm) and the operator listens one second before it ends.

It first waits for the bridge (its status on ``/cjik/status`` says it has joint states, and
it subscribes to both topics), then reads the device at ``--rate`` until ``--duration``, the
end of the CSV, Q, SIGINT or SIGTERM, and publishes the deadman released and a zero twist
before it exits. A status line read back from ``/cjik/status`` (level, state, solver status,
axis distance, the reason) is rewritten in place when stdout is a terminal, printed once a
second otherwise; a summary at the end.

Exit status 0; 1 bad input (an unknown device, a missing or malformed CSV, a missing extra:
one line ``cjik: error: ...``); :data:`cjik.cli.wire.WIRE_FAILED` (4) when the bridge was
never heard or never got ready, or its last status was ERROR.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cjik.cli.wire import (
    add_dds_arguments,
    add_enclave_argument,
    dds_settings,
    failed,
    wire_config,
)

NAME = "operator"
HELP = "an operator of `cjik bridge` from the shell: keyboard, SpaceMouse or CSV twists on DDS"
DEVICES = ("keyboard", "spacemouse", "csv")
FRAMES = ("world", "tool", "insertion")  #: cjik.teleop.controller.FRAMES (no import here)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", type=Path, help="the CSV file of --device csv")
    p.add_argument(
        "--device",
        default="keyboard",
        metavar="|".join(DEVICES),
        help="where the twists come from (default keyboard: this terminal)",
    )
    p.add_argument(
        "--domain",
        type=int,
        help="DDS domain (ROS_DOMAIN_ID); default: --config's, else the environment's, else 0",
    )
    p.add_argument(
        "--frame",
        default="world",
        metavar="|".join(FRAMES),
        help="the twists' frame, their header.frame_id (default world)",
    )
    p.add_argument("--rate", type=float, help="device reads per second [Hz] (default 40)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: never)")
    p.add_argument("--config", type=Path, help="the bridge's configuration (TOML: topics, QoS)")
    p.add_argument(
        "--linear", type=float, help="keyboard: a key's speed (0.01); spacemouse: full (0.05) [m/s]"
    )
    p.add_argument(
        "--angular",
        type=float,
        help="keyboard: a key's turn (0.05); spacemouse: full (0.3) [rad/s]",
    )
    p.add_argument(
        "--repeat-delay",
        type=float,
        default=0.5,
        metavar="S",
        help="keyboard: a fresh press counts as held this long [s], longer than the terminal's "
        "auto-repeat delay (default 0.5; X11's default delay is 0.66: give 0.7)",
    )
    add_enclave_argument(p)
    add_dds_arguments(p)


def _positive(flag: str, value: float | None, default: float) -> float:
    import math

    from cjik.exceptions import InvalidInputError

    if value is None:
        return default
    if not (math.isfinite(value) and value > 0):
        raise InvalidInputError(f"{flag} must be > 0, got {value!r}")
    return float(value)


def _device(args: argparse.Namespace) -> tuple[Any, Any, float | None, str]:
    """(device, terminal or None, the device's end [s] or None, what it is)."""
    from cjik.exceptions import InvalidInputError, did_you_mean

    kind = args.device
    if kind not in DEVICES:
        raise InvalidInputError(
            f"--device: unknown device {kind!r}{did_you_mean(kind, DEVICES)}; valid: "
            f"{', '.join(DEVICES)}"
        )
    if kind != "csv" and args.file is not None:
        raise InvalidInputError(f"a FILE ({args.file}) is for --device csv, not {kind}")
    if kind == "csv":
        from cjik.teleop.devices import FileDevice

        if args.file is None:
            raise InvalidInputError("--device csv needs the CSV FILE (t,vx,vy,vz,wx,wy,wz,deadman)")
        device = FileDevice(args.file)
        return device, None, float(device.rows[-1, 0]), f"csv {args.file}"
    if kind == "spacemouse":
        from cjik.teleop.devices import SpaceMouse

        linear = _positive("--linear", args.linear, 0.05)
        angular = _positive("--angular", args.angular, 0.3)
        try:
            device = SpaceMouse(max_linear=linear, max_angular=angular)
        except (RuntimeError, OSError) as exc:  # pyspacemouse's: no HID library, no access
            raise InvalidInputError(f"--device spacemouse: cannot open it: {exc}") from None
        return device, None, None, f"spacemouse ({linear:g} m/s, {angular:g} rad/s at full)"
    from cjik.ros.operator import KeyHoldRule, RawTerminal, TerminalKeyboard

    linear = _positive("--linear", args.linear, 0.01)
    angular = _positive("--angular", args.angular, 0.05)
    try:
        rule = KeyHoldRule(first_gap=args.repeat_delay)
    except InvalidInputError as exc:
        raise InvalidInputError(f"--repeat-delay: {exc}") from None
    terminal = RawTerminal(sys.stdin)  # (not a terminal: one-line error)
    device = TerminalKeyboard(linear, angular, rule, terminal)
    keys = "W/S A/D R/F: ±x ±y ±z, I/K J/L U/O: about them, space: deadman latch, X: stop, Q: quit"
    return device, terminal, None, f"keyboard ({linear:g} m/s, {angular:g} rad/s; {keys})"


def execute(args: argparse.Namespace) -> int:
    import contextlib
    import math
    import shutil

    from cjik.cli.run import check_duration_flag
    from cjik.exceptions import InvalidInputError
    from cjik.ros import messages as m
    from cjik.ros.operator import Operator
    from cjik.ros.transport import Participant

    check_duration_flag(args.duration)
    if args.frame not in FRAMES:
        raise InvalidInputError(f"--frame must be one of {', '.join(FRAMES)}, got {args.frame!r}")
    if args.rate is not None and not (math.isfinite(args.rate) and 0 < args.rate <= 1000):
        raise InvalidInputError(f"--rate must be in (0, 1000] Hz, got {args.rate!r}")
    rate = 40.0 if args.rate is None else float(args.rate)
    config = wire_config(args)
    domain, dds_config, where = dds_settings(args, config)
    device, terminal, until, what = _device(args)
    topics = config.topics
    live = sys.stdout.isatty()
    if until is not None:
        until_text = f"until the file's end ({until:g} s) and 1 s more"
    else:
        until_text = "until Q or Ctrl-C" if terminal is not None else "until Ctrl-C"
    if args.duration is not None:
        until_text += f", at most {args.duration:g} s"
    print(
        f"operator start: {what} at {rate:g} Hz, frame {args.frame}, on DDS domain {domain} "
        f"({where}); out {topics['twist']}, {topics['enable']}; in {topics['status']}; "
        f"{until_text}",
        flush=True,
    )

    shown = []  # a live line is on the screen (it needs a newline at the end)

    def line(text: str) -> None:
        if live:  # one line, rewritten in place
            width = max(20, shutil.get_terminal_size().columns - 1)
            print(f"\r{text[:width]}\x1b[K", end="", flush=True)
            shown[:] = [True]
        else:
            print(text, flush=True)

    def report(op: Operator) -> None:
        if not op.running:  # still waiting for the bridge
            line(f"operator {op.waited:.1f} s: waiting for the bridge: {op.status.describe()}")
            return
        v, deadman = op.last
        names = ("vx", "vy", "vz", "wx", "wy", "wz")
        motion = ", ".join(
            f"{name} {x:+.3f} {'m/s' if k < 3 else 'rad/s'}"
            for k, (name, x) in enumerate(zip(names, v, strict=True))
            if x != 0.0
        )
        # the bridge first: what a narrow terminal must not cut off
        line(
            f"operator {op.elapsed:.1f} s: bridge {op.status.describe()} | deadman "
            f"{'on' if deadman else 'off'}, {motion or 'no motion'}, {op.published} sent"
        )

    def waiting(op: Operator) -> None:
        print(f"operator: waiting for the bridge on {topics['status']} ...", flush=True)

    try:
        with Participant(domain, dds_config) as dds:
            op = Operator(dds, device, config, frame=args.frame, rate=rate)
            with terminal if terminal is not None else contextlib.nullcontext():
                ready = op.run(
                    args.duration,
                    until=until,
                    report=report,
                    report_every=0.1 if live else 1.0,
                    on_wait=waiting,
                )
    finally:
        if shown:  # end the live line (also before an error's message)
            print(flush=True)
    status = op.status
    largest = (
        f"{status.max_axis_distance_mm:.4f} mm"
        if math.isfinite(status.max_axis_distance_mm)
        else "–"
    )
    print(
        f"operator: {op.elapsed:.1f} s of {what.split(' (')[0]}, {op.published} twists "
        f"published ({op.with_deadman} with the deadman) and {op.halts} halt, waited "
        f"{op.waited:.1f} s for the bridge; heard {status.heard} status messages, the last: "
        f"{status.describe()}; largest axis distance reported {largest}",
        flush=True,
    )
    if status.heard == 0:
        return failed(f"operator: never heard the bridge on {topics['status']} (domain {domain})")
    if not ready:
        return failed(f"operator: the bridge never got ready: {status.describe()}")
    if status.level == m.DiagnosticStatus.ERROR:
        return failed(f"operator: the bridge's last status was ERROR: {status.message}")
    return 0
