"""``cjik operator`` and :mod:`cjik.ros.operator`: the keyboard's hold rule, the terminal, the
messages on the wire, bad input, and the README's three-terminal example run as written.

DDS runs on loopback only (127.0.0.1, multicast off, peer 127.0.0.1: the CLI's default and
:func:`cjik.ros.loopback_config`), each in-process test on its own random domain; every loop
and wait is bounded in count and time; no assertion is on speed.
"""

from __future__ import annotations

import json
import os
import random
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import DDS_WAIT as WAIT
from conftest import Procs
from conftest import until as _until

pytest.importorskip("cyclonedds")

from cjik.cli import main  # noqa: E402
from cjik.exceptions import InvalidInputError  # noqa: E402
from cjik.ros import loopback_config  # noqa: E402
from cjik.ros import messages as m  # noqa: E402
from cjik.ros.messages import from_time  # noqa: E402
from cjik.ros.operator import (  # noqa: E402
    BridgeStatus,
    KeyHoldRule,
    Operator,
    RawTerminal,
    TerminalKeyboard,
)
from cjik.teleop.devices import ScriptedDevice  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


# -- the keyboard's hold rule (scripted key events, no terminal) -----------------------------
def _held_x(kb: TerminalKeyboard, t: float) -> float:
    return float(kb.read(t).twist[0])


def test_a_held_key_moves_through_the_repeat_delay_and_stops_within_the_repeat_gap():
    kb = TerminalKeyboard(max_linear=0.01, rule=KeyHoldRule(first_gap=0.5, repeat_gap=0.1))
    kb.key("w", 0.0)  # the press; the terminal's auto-repeat starts 0.45 s later, every 33 ms
    repeats = [0.45 + k / 30 for k in range(46)]  # until ~1.95 s, then the key is released
    for t in repeats:
        kb.key("w", t)
    last = repeats[-1]
    for t in (0.0, 0.2, 0.44, 0.46, 1.0, last, last + 0.09):
        assert _held_x(kb, t) == pytest.approx(0.01), t
        assert kb.read(t).deadman
    for t in (last + 0.11, last + 0.5):
        reading = kb.read(t)
        assert reading.twist[0] == 0.0 and not reading.deadman, t


def test_a_tap_moves_for_the_first_gap_only():
    kb = TerminalKeyboard(rule=KeyHoldRule(first_gap=0.5, repeat_gap=0.1))
    kb.key("S", 1.0)  # upper case: the same key
    assert _held_x(kb, 1.49) == pytest.approx(-0.01)
    assert _held_x(kb, 1.51) == 0.0 and not kb.read(1.51).deadman


def test_a_repeat_gap_longer_than_the_rule_is_a_fresh_press():
    rule = KeyHoldRule(first_gap=0.5, repeat_gap=0.1)
    kb = TerminalKeyboard(rule=rule)
    kb.key("a", 0.0)
    kb.key("a", 0.05)  # a repeat: held until 0.15
    assert kb.read(0.14).twist[1] > 0 and kb.read(0.16).twist[1] == 0.0
    kb.key("a", 0.3)  # 0.25 s after the last: fresh, held for first_gap
    assert kb.read(0.79).twist[1] > 0 and kb.read(0.81).twist[1] == 0.0


def test_one_axis_takes_its_latest_key_and_axes_combine():
    kb = TerminalKeyboard(max_linear=0.02, max_angular=0.1)
    kb.key("w", 0.0)
    kb.key("s", 0.1)  # the opposite key, later: it wins
    kb.key("u", 0.1)  # about +z
    twist = kb.read(0.2).twist
    assert twist[0] == pytest.approx(-0.02) and twist[5] == pytest.approx(0.1)
    assert np.count_nonzero(twist) == 2


def test_the_latch_holds_the_deadman_and_drops_by_itself():
    kb = TerminalKeyboard(rule=KeyHoldRule(latch_timeout=3.0))
    assert not kb.read(0.0).deadman
    kb.key(" ", 1.0)
    for t in (1.0, 2.0, 3.9):
        reading = kb.read(t)
        assert reading.deadman and not np.any(reading.twist), t
    assert not kb.read(4.1).deadman  # 3 s after the last key event
    assert not kb.latched and not kb.read(4.2).deadman
    kb.key(" ", 5.0)
    kb.key(" ", 5.5)  # toggled off
    assert not kb.read(5.6).deadman


def test_stop_drops_everything_and_quit_is_seen():
    kb = TerminalKeyboard()
    kb.key(" ", 0.0)
    kb.key("r", 0.0)
    kb.key("x", 0.1)
    reading = kb.read(0.1)
    assert not reading.deadman and not np.any(reading.twist)
    kb.key("e", 0.2)  # not a key of the operator: ignored
    assert not kb.quit and not np.any(kb.read(0.2).twist)
    kb.key("q", 0.3)
    assert kb.quit and not kb.read(0.3).deadman


def test_z_publishes_one_reset(dds):
    """Z on the keyboard: one True on the bridge's reset topic at the next spin (the bridge
    resets a contact hold with it); nothing without it."""
    resets = dds.subscriber("/cjik/reset", m.Bool)
    kb = TerminalKeyboard()
    op = Operator(dds, kb, rate=40.0)
    _until(lambda: resets.matched() >= 1 and op._reset.matched() >= 1)
    op.spin_once(0.0)
    kb.key("z", 0.05)
    op.spin_once(0.05)
    op.spin_once(0.1)  # (asked once: one message)
    got: list = []
    _until(lambda: got.extend(resets.take()) or got)
    time.sleep(0.2)
    got.extend(resets.take())
    assert [msg.data for msg in got] == [True] and op.resets == 1


@pytest.mark.parametrize(
    "options",
    [{"first_gap": 0.0}, {"repeat_gap": -1.0}, {"latch_timeout": float("nan")},
     {"first_gap": 0.05, "repeat_gap": 0.1}, {"first_gap": True}],
)  # fmt: skip
def test_bad_hold_rules(options):
    with pytest.raises(InvalidInputError):
        KeyHoldRule(**options)


class _Keys:
    """A terminal stand-in: the keys typed since the last read."""

    def __init__(self) -> None:
        self.pending = ""

    def read_keys(self) -> str:
        keys, self.pending = self.pending, ""
        return keys


def test_the_keyboard_takes_its_terminals_keys_at_each_read():
    keys = _Keys()
    kb = TerminalKeyboard(terminal=keys)
    keys.pending = "w"
    assert kb.read(0.0).twist[0] > 0
    assert kb.read(0.4).twist[0] > 0 and kb.read(0.6).twist[0] == 0.0


# -- the terminal (a pseudo-terminal: no real tty needed) -------------------------------------
def test_the_terminal_is_cbreak_inside_and_restored_after_an_error():
    termios = pytest.importorskip("termios")
    master, slave = os.openpty()
    try:
        with os.fdopen(os.dup(slave), "r") as stream:
            before = termios.tcgetattr(slave)
            with pytest.raises(RuntimeError, match="boom"):
                with RawTerminal(stream) as term:
                    inside = termios.tcgetattr(slave)
                    assert not inside[3] & termios.ICANON and not inside[3] & termios.ECHO
                    assert inside[3] & termios.ISIG  # Ctrl-C still raises SIGINT
                    os.write(master, b"w\x1b[Aa q")  # an arrow key's escape sequence between
                    end = time.monotonic() + WAIT
                    got = ""
                    while time.monotonic() < end and len(got) < 4:
                        got += term.read_keys()
                        time.sleep(0.01)
                    assert got == "wa q"
                    assert term.read_keys() == ""  # never blocks
                    raise RuntimeError("boom")
            assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_a_keyboard_without_a_terminal_is_one_clear_error(capsys):
    import io

    with pytest.raises(InvalidInputError, match="stdin is not a terminal"):
        RawTerminal(io.StringIO("w"))


# -- the messages on the wire ------------------------------------------------------------------
class _FakeBridge:
    """The bridge's side of the wire, in a thread at 40 Hz until stopped: takes the twists
    and enables (often: the readers keep the last 10) and publishes a status (state
    ``idle``, an axis distance)."""

    def __init__(self, dds, state: str = "idle", level: int = m.DiagnosticStatus.OK) -> None:
        self.twists = dds.subscriber("/cjik/twist", m.TwistStamped)
        self.enables = dds.subscriber("/cjik/enable", m.Bool)
        self.status = dds.publisher("/cjik/status", m.DiagnosticArray)
        self.state, self.level = state, level
        self.got_twists: list[tuple[float, m.TwistStamped]] = []
        self.got_enables: list[bool] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for _ in range(2000):  # bounded: 50 s at 40 Hz
            if self.stop.is_set():
                break
            self.drain()
            values = [m.KeyValue("state", self.state), m.KeyValue("axis_distance_mm", "0.0042")]
            status = m.DiagnosticStatus(level=self.level, name="cjik", message="", values=values)
            self.status.write(m.DiagnosticArray(status=[status]))
            self.stop.wait(0.025)

    def drain(self) -> None:
        for msg in self.twists.take():
            self.got_twists.append((time.time(), msg))
        self.got_enables += [bool(e.data) for e in self.enables.take()]

    def __enter__(self) -> _FakeBridge:
        self.thread.start()
        return self

    def released(self) -> bool:
        """The last enable taken is False (the operator's halt arrived)."""
        return bool(self.got_enables) and not self.got_enables[-1]

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.drain()


def test_the_operator_publishes_the_devices_twists_in_its_frame_then_a_halt(dds):
    speed = np.array([0.01, -0.02, 0.003, 0.0, 0.05, -0.1])

    def script(t: float):
        return (speed, True) if t < 0.5 else None  # then silent

    with _FakeBridge(dds) as bridge:
        op = Operator(dds, ScriptedDevice(script), frame="tool", rate=40.0)
        reports: list[float] = []
        ready = op.run(
            duration=10.0, until=0.5, tail=0.3, report=lambda o: reports.append(o.elapsed),
            report_every=0.2,
        )  # fmt: skip
        _until(bridge.released)
    assert ready and op.status.engaged and op.waited < WAIT
    assert 10 <= op.published <= 30 and op.with_deadman == op.published and op.halts == 1
    twists = [msg for _, msg in bridge.got_twists]
    assert len(twists) == op.published + op.halts  # reliable: every one arrived
    for received, msg in bridge.got_twists[:-1]:
        assert msg.header.frame_id == "tool"
        v = msg.twist
        got = [v.linear.x, v.linear.y, v.linear.z, v.angular.x, v.angular.y, v.angular.z]
        assert got == pytest.approx(speed.tolist())
        assert 0.0 <= received - from_time(msg.header.stamp) < WAIT  # wall-clock stamps
    halt = twists[-1].twist
    assert [halt.linear.x, halt.linear.y, halt.angular.z] == [0.0, 0.0, 0.0]
    assert bridge.got_enables[:-1] == [True] * op.published and bridge.got_enables[-1] is False
    assert reports  # the status line ran
    assert op.status.heard > 0 and op.status.max_axis_distance_mm == pytest.approx(0.0042)
    assert "OK idle" in op.status.describe()


def test_sigterm_publishes_the_halt_before_the_operator_ends(dds):
    with _FakeBridge(dds) as bridge:
        op = Operator(dds, ScriptedDevice(lambda t: ([0.01, 0, 0, 0, 0, 0], True)), rate=40.0)
        handler = signal.getsignal(signal.SIGTERM)
        timer = threading.Timer(0.8, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        try:
            t0 = time.monotonic()
            op.run(duration=10.0)  # (the handler is the operator's while it runs)
            ended = time.monotonic() - t0
        finally:
            timer.cancel()
        _until(bridge.released)
    assert ended < 5.0 and op.halts == 1 and op.published > 0
    assert bridge.got_enables[-1] is False and bridge.got_enables[-2] is True
    assert signal.getsignal(signal.SIGTERM) is handler  # given back


def test_without_a_bridge_the_operator_waits_its_duration_and_publishes_nothing_but_a_halt(dds):
    enables = dds.subscriber("/cjik/enable", m.Bool)
    op = Operator(dds, ScriptedDevice(lambda t: ([0.01, 0, 0, 0, 0, 0], True)))
    assert not op.run(duration=0.5)
    assert op.published == 0 and op.halts == 1 and op.status.heard == 0
    got: list = []
    _until(lambda: bool(got.extend(enables.take()) or got))
    assert [e.data for e in got] == [False]


def test_a_stale_or_faulted_bridge_is_not_ready(dds):
    with _FakeBridge(dds, state="stale", level=m.DiagnosticStatus.STALE):
        op = Operator(dds, ScriptedDevice(lambda t: None))
        assert not op.run(duration=0.5)
    assert op.status.heard > 0 and not op.status.engaged
    assert op.status.describe().startswith("STALE,")  # (no state shown for stale)


def test_the_status_reader_keeps_the_latest_and_the_largest_distance():
    status = BridgeStatus()
    for value, state in (("0.002", "following"), ("0.007", "following"), ("0.001", "idle")):
        values = [m.KeyValue("state", state), m.KeyValue("axis_distance_mm", value),
                  m.KeyValue("solver status", "ok")]  # fmt: skip
        status.take(m.DiagnosticArray(status=[m.DiagnosticStatus(level=1, message="near a "
                                                                 "singularity", values=values)]))  # fmt: skip
    assert status.heard == 3 and status.states == {"following", "idle"}
    assert status.max_axis_distance_mm == pytest.approx(0.007)
    assert status.describe() == (
        "WARN idle, solver ok, axis distance 0.0010 mm: near a singularity"
    )
    status.take(m.DiagnosticArray())  # no status in it: ignored
    assert status.heard == 3


def test_bad_operator_arguments(dds):
    with pytest.raises(InvalidInputError, match="frame"):
        Operator(dds, ScriptedDevice(lambda t: None), frame="camera")
    with pytest.raises(InvalidInputError, match="rate"):
        Operator(dds, ScriptedDevice(lambda t: None), rate=0.0)
    op = Operator(dds, ScriptedDevice(lambda t: None))
    with pytest.raises(InvalidInputError, match="6 finite"):
        op.publish(np.array([np.nan, 0, 0, 0, 0, 0]), True)


def test_the_keyboard_operator_in_a_terminal_then_sigterm(dds, tmp_path):
    """``cjik operator`` (keyboard) as a process on a pseudo-terminal: typed W's and their
    auto-repeat drive +x with the deadman; SIGTERM publishes the halt, gives the terminal its
    mode back and ends the process (status 0: it heard the bridge)."""
    termios = pytest.importorskip("termios")
    master, slave = os.openpty()
    before = termios.tcgetattr(slave)
    procs = Procs(tmp_path, _env(), bound=60.0)
    try:
        with _FakeBridge(dds) as bridge:
            with os.fdopen(os.dup(slave), "rb", buffering=0) as stdin:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "cjik.cli", "operator", "--domain", str(dds.domain_id),
                     "--duration", "30"],
                    stdin=stdin, stdout=(tmp_path / "operator.out").open("w"),
                    stderr=(tmp_path / "operator.err").open("w"), env=_env(), cwd=tmp_path,
                )  # fmt: skip
            procs.procs["operator"], procs.started["operator"] = proc, time.monotonic()
            _until(lambda: bool(bridge.got_enables) or proc.poll() is not None, 30)  # it runs
            assert proc.poll() is None, procs.err("operator")  # (it waited for the bridge)
            pressed = len(bridge.got_twists)
            for _ in range(30):  # a held key: a press, then its auto-repeat at 30 Hz
                os.write(master, b"w")
                time.sleep(1 / 30)
            _until(lambda: any(m_.twist.linear.x > 0 for _, m_ in bridge.got_twists[pressed:]))
            proc.send_signal(signal.SIGTERM)
            code = procs.wait("operator", 20)
            _until(bridge.released)
    finally:
        procs.close()
        after = termios.tcgetattr(slave)
        os.close(master)
        os.close(slave)
    out, err = procs.out("operator"), procs.err("operator")
    print(out, err)
    assert code == 0, out + err
    assert after == before  # the terminal's mode restored
    moving = [msg for _, msg in bridge.got_twists if msg.twist.linear.x > 0]
    assert moving and all(msg.twist.linear.x == pytest.approx(0.01) for msg in moving)
    assert all(msg.header.frame_id == "world" for _, msg in bridge.got_twists)
    assert True in bridge.got_enables and bridge.got_enables[-1] is False
    assert out.splitlines()[0].startswith("operator start: keyboard")
    assert out.splitlines()[-1].startswith("operator: ") and "Traceback" not in err


# -- bad input on the command line: one line, exit 1 --------------------------------------------
def _bad_csv(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--device", "joystick"], "unknown device 'joystick'"),
        (["--device", "keybaord"], "did you mean 'keyboard'"),
        (["--device", "csv"], "needs the CSV FILE"),
        (["--device", "csv", "no/such.csv"], "cannot read device file"),
        (["--device", "csv", "bad_header"], "the header must be"),
        (["--device", "csv", "bad_number"], "could not convert"),
        (["--device", "csv", "nan"], "non-finite"),
        (["--device", "csv", "backwards"], "t must not decrease"),
        (["--device", "keyboard"], "stdin is not a terminal"),  # (pytest's stdin)
        (["--device", "keyboard", "x.csv"], "is for --device csv"),
        (["--device", "csv", "nan", "--frame", "camera"], "--frame must be one of"),
        (["--device", "csv", "nan", "--rate", "0"], "--rate must be in"),
        (["--device", "csv", "nan", "--duration", "-1"], "--duration"),
    ],
)
def test_bad_input_is_one_line_and_exit_1(tmp_path, capsys, argv, words):
    header = "t,vx,vy,vz,wx,wy,wz,deadman\n"
    files = {
        "bad_header": _bad_csv(tmp_path, "h.csv", "t,vx,vy\n0,0,0\n"),
        "bad_number": _bad_csv(tmp_path, "n.csv", header + "0,0.01,0,0,0,0,zero,1\n"),
        "nan": _bad_csv(tmp_path, "nan.csv", header + "0,nan,0,0,0,0,0,1\n"),
        "backwards": _bad_csv(tmp_path, "b.csv", header + "1,0,0,0,0,0,0,1\n0,0,0,0,0,0,0,1\n"),
    }
    argv = [files.get(a, a) for a in argv]
    assert main(["operator", *argv]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cjik: error: ") and words in err, err


def test_a_spacemouse_without_its_package_names_the_extra(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)  # import fails
    assert main(["operator", "--device", "spacemouse"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'pip install "cjik[teleop]"' in err, err


def test_a_spacemouse_that_cannot_open_is_one_line(capsys, monkeypatch):
    import types

    def broken():
        raise RuntimeError("HID API is probably not installed")

    monkeypatch.setitem(sys.modules, "pyspacemouse", types.SimpleNamespace(open=broken))
    assert main(["operator", "--device", "spacemouse"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open it: HID API" in err, err


def test_a_nan_in_the_csv_from_the_shell_is_no_traceback(tmp_path):
    path = _bad_csv(tmp_path, "nan.csv", "t,vx,vy,vz,wx,wy,wz,deadman\n0,0,0,NaN,0,0,0,1\n")
    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "operator", "--device", "csv", path],
        capture_output=True, text=True, timeout=60, check=False, env=_env(), cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        f"cjik: error: device file {path}: non-finite values"
    ]


# -- the exit statuses of the bridge and the sim-robot --------------------------------------------
def test_a_sim_robot_never_commanded_exits_4_with_strict_json(tmp_path):
    domain = str(random.randint(1, 232))
    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "sim-robot", "--domain", domain, "--duration", "1.5",
         "--metrics", "m.json"],
        capture_output=True, text=True, timeout=120, check=False, env=_env(), cwd=tmp_path,
    )  # fmt: skip
    lines = done.stdout.splitlines()
    assert done.returncode == 4, done.stdout + done.stderr
    assert lines[0].startswith("sim-robot start: ") and lines[-1].startswith("sim-robot: ")
    assert any(line.startswith("sim-robot 1.0 s: 0 commands") for line in lines)
    assert done.stderr.strip().splitlines() == [
        "cjik: sim-robot: never commanded: no valid command on "
        "/joint_trajectory_controller/joint_trajectory (0 received, 0 rejected)"
    ]
    metrics = json.loads((tmp_path / "m.json").read_text(), parse_constant=_no_constant)
    assert metrics["first_command_time"] is None and metrics["last_motion_time"] is None


def test_a_bridge_that_ends_in_error_exits_4(dds, tmp_path):
    """Valid joint states (the four flipper angles) until the bridge is engaged, then states
    without a joint: the bridge commanded the arm, then ended in ERROR."""
    from cjik.experiments.taskhead import build_controller, load_task_head
    from cjik.ros import SENSOR_QOS, to_time
    from cjik.ros.bridge import FLIPPER_JOINTS

    robot, q0, _ = build_controller(load_task_head("paper_sine_x"))
    fi = robot.flipper_index
    names = [n for i, n in enumerate(robot.joint_names) if i != fi] + list(FLIPPER_JOINTS)
    positions = [float(x) for i, x in enumerate(q0) if i != fi]
    positions += [robot.flipper.alpha(q0[fi])] * 4
    states = dds.publisher("/joint_states", m.JointState, SENSOR_QOS)
    heard = BridgeStatus()
    status = dds.subscriber("/cjik/status", m.DiagnosticArray)
    stop, broken = threading.Event(), threading.Event()

    def publish() -> None:
        for _ in range(6000):  # bounded: 60 s at 100 Hz
            if stop.is_set():
                break
            n = len(names) - 1 if broken.is_set() else len(names)  # the last flipper missing
            states.write(m.JointState(header=m.Header(stamp=to_time(time.time())),
                                      name=names[:n], position=positions[:n]))  # fmt: skip
            stop.wait(0.01)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    procs = Procs(tmp_path, _env(), bound=60.0)
    try:
        procs.start("bridge", ["-m", "cjik.cli", "bridge", "--domain", str(dds.domain_id),
                               "--duration", "8"])  # fmt: skip

        def engaged() -> bool:
            for msg in status.take():
                heard.take(msg)
            return heard.engaged

        _until(engaged, 30)
        time.sleep(0.5)  # commanding a while
        broken.set()
        code = procs.wait("bridge", 30)
    finally:
        stop.set()
        thread.join(timeout=5)
        procs.close()
    out, err = procs.out("bridge"), procs.err("bridge")
    print(out, err)
    assert code == 4, out + err
    assert "final status ERROR (joint state lacks joint(s) flipper_rear_right" in out
    assert err.startswith("cjik: bridge: ended in ERROR: joint state lacks joint(s)"), err


# -- the README's three terminals, run as written ------------------------------------------------
MARKER = "three terminals"  #: the README line before the fenced block this test runs
CSV = ROOT / "tasks" / "data" / "operator_push.csv"


def _readme_block(marker: str) -> str | None:
    """The fenced code block after the first README line containing ``marker`` (None: absent)."""
    if not README.is_file():
        return None
    lines = README.read_text().splitlines()
    for i, line in enumerate(lines):
        if marker in line and not line.lstrip().startswith("```"):
            for j in range(i + 1, min(i + 8, len(lines))):  # the block follows closely
                if lines[j].startswith("```"):
                    end = next(
                        (k for k in range(j + 1, len(lines)) if lines[k].startswith("```")), None
                    )
                    return None if end is None else "\n".join(lines[j + 1 : end])
            return None
    return None


def _commands(block: str) -> list[list[str]]:
    """Each command line of a shell block (comments dropped), split as the shell would."""
    return [words for line in block.splitlines() if (words := shlex.split(line, comments=True))]


def _env() -> dict[str, str]:
    """This environment with DDS on loopback: Cyclone's configuration bound to 127.0.0.1,
    multicast off, peer 127.0.0.1 (the CLI's own default too), no ROS_DOMAIN_ID."""
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    env["CYCLONEDDS_URI"] = loopback_config()
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _cjik() -> list[str]:
    """How to run the ``cjik`` command: its console script beside this interpreter."""
    script = Path(sys.executable).parent / "cjik"
    return [str(script)] if script.is_file() else ["-m", "cjik.cli"]


def test_the_readmes_three_terminals_move_the_arm(tmp_path):
    block = _readme_block(MARKER)
    if block is None:
        pytest.skip(f"README.md has no fenced block after a line containing {MARKER!r} yet")
    commands = _commands(block)
    names = [words[1] for words in commands]
    assert [w[0] for w in commands] == ["cjik"] * 3, block
    assert sorted(names) == ["bridge", "operator", "sim-robot"], block
    csv_paths = [w for words in commands for w in words if w.endswith(".csv")]
    metrics_path = next(words[words.index("--metrics") + 1] for words in commands
                        if "--metrics" in words)  # fmt: skip
    (tmp_path / "tasks").symlink_to(ROOT / "tasks")  # the commands' relative paths
    procs = Procs(tmp_path, _env(), bound=90.0)
    t0 = time.monotonic()
    try:
        for words in commands:  # exactly as written, one process each
            procs.start(words[1], [*_cjik(), *words[1:]])
        codes = {name: procs.wait(name) for name in names}
    finally:
        procs.close()
    outputs = {name: procs.out(name) + procs.err(name) for name in names}
    for name in names:
        print(f"--- {name} (exit {codes[name]})\n{outputs[name]}")
    print(f"wall {time.monotonic() - t0:.1f} s")
    assert codes == dict.fromkeys(names, 0), outputs  # every process: the documented 0

    # the operator's commanded motion, from its CSV: Σ v Δt over the rows with the deadman
    from cjik.teleop.devices import read_device_csv

    rows = read_device_csv(tmp_path / csv_paths[0])
    dt = np.diff(rows[:, 0], append=rows[-1, 0])
    commanded = ((rows[:, 7] > 0.5)[:, None] * rows[:, 1:4] * dt[:, None]).sum(axis=0)
    text = (tmp_path / metrics_path).read_text()
    metrics = json.loads(text, parse_constant=_no_constant)  # strict JSON: no NaN, Infinity
    from cjik.experiments.taskhead import build_controller, load_task_head

    task = next(words[2] for words in commands if words[1] == "sim-robot")
    robot, _, _ = build_controller(load_task_head(task))
    moved = (
        robot.ee_pose(np.array(metrics["q"])).translation
        - robot.ee_pose(np.array(metrics["q0"])).translation
    )
    along = float(moved @ commanded / np.linalg.norm(commanded))
    across = float(np.linalg.norm(moved - along * commanded / np.linalg.norm(commanded)))
    print(f"commanded {1e3 * commanded} mm; moved {1e3 * moved} mm: {1e3 * along:.2f} mm "
          f"along, {1e3 * across:.3f} mm across; max axis distance "
          f"{1e3 * metrics['max_axis_distance']:.4f} mm; contacts {metrics['contact_steps']}")  # fmt: skip
    assert np.linalg.norm(commanded) > 0.01  # the example pushes centimetres
    assert along == pytest.approx(np.linalg.norm(commanded), rel=0.1)
    assert across < 0.05 * along
    assert metrics["max_axis_distance"] < 5e-5  # the opening within 0.05 mm of the axis
    assert metrics["contact_steps"] == 0 and metrics["commands_rejected"] == 0
    # what each printed: start, status lines, summary
    for name, prefix in (
        ("bridge", "bridge"),
        ("sim-robot", "sim-robot"),
        ("operator", "operator"),
    ):
        lines = outputs[name].splitlines()
        assert lines[0].startswith(f"{prefix} start: "), outputs[name]
        assert any(re.match(rf"{prefix} \d+\.\d s: ", line) for line in lines), outputs[name]
        assert any(line.startswith(f"{prefix}: ") for line in lines), outputs[name]


def _no_constant(name: str) -> None:
    raise AssertionError(f"the metrics file holds {name}: not strict JSON")


def test_the_shipped_push_is_a_push_then_a_release():
    from cjik.teleop.devices import read_device_csv

    rows = read_device_csv(CSV)
    held = rows[:, 7] > 0.5
    assert held[0] and not held[-1] and np.all(np.diff(held.astype(int)) <= 0)  # one release
    assert np.all(rows[held, 1] == 0.01) and not np.any(rows[~held, 1:7])
    assert np.all(rows[:, 2:7][held] == 0.0)
    assert np.allclose(np.diff(rows[:, 0]), 1 / 40)


# -- the README's configuration format ----------------------------------------------------------
CONFIG_MARKER = "bridge's configuration file"  #: the README line before the TOML block


def test_the_readmes_config_format_is_the_defaults(tmp_path):
    from cjik.ros.bridge import BridgeConfig

    block = _readme_block(CONFIG_MARKER)
    if block is None:
        pytest.skip(f"README.md has no fenced block after a line containing {CONFIG_MARKER!r}")
    path = tmp_path / "bridge.toml"
    path.write_text(block)
    config = BridgeConfig.from_toml(path)
    defaults = BridgeConfig()
    for name in ("topics", "qos", "joint_names", "flipper_joints", "command_type", "rate",
                 "base_frame", "stale_periods", "security"):  # fmt: skip
        assert getattr(config, name) == getattr(defaults, name), name
    shown = set(re.findall(r"^#?\s*([a-z_]+)\s*=", block, flags=re.MULTILINE))  # keys
    shown |= set(re.findall(r"^#?\s*\[([a-z_]+)\]", block, flags=re.MULTILINE))  # tables
    from dataclasses import fields

    assert {f.name for f in fields(BridgeConfig)} <= shown  # every key shown
