"""Teleop that says why: each slow-down and stop named (TeleopStep.limits, the CLI's live
status and summary), the operator's checks and exit status, portable recordings, strict
JSON, ``--video`` without a path."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import cjik
from cjik.cli.main import main
from cjik.teleop import State, Teleop
from cjik.teleop.devices import write_device_csv
from cjik.teleop.reasons import Limit, LimitHistory, describe

TASKS = Path(cjik.__file__).resolve().parent.parent / "tasks"
T = 0.025


def _strict(text: str):
    """json.loads that refuses NaN and infinities (strict JSON)."""

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _nulls(value) -> int:
    if isinstance(value, dict):
        return sum(_nulls(v) for v in value.values())
    if isinstance(value, list):
        return sum(_nulls(v) for v in value)
    return int(value is None)


def _limit(metrics, kind, joint=""):
    found = [e for e in metrics["teleop"]["limits"] if e["kind"] == kind and e["joint"] == joint]
    assert found, f"no {kind} {joint} in {[e['label'] for e in metrics['teleop']['limits']]}"
    return found[0]


@pytest.fixture(scope="module")
def push_file(tmp_path_factory):
    """The README's example: a 2 s push, 2 cm/s along y, −1 cm/s along z, 0.05 rad/s about z
    (rows every 20 ms from 0 to 2 s, deadman pressed)."""
    rows = [[t, 0, 0.02, -0.01, 0, 0, 0.05, 1] for t in np.linspace(0.0, 2.0, 101)]
    return write_device_csv(tmp_path_factory.mktemp("push") / "push.csv", np.array(rows))


@pytest.fixture(scope="module")
def operator_file(tmp_path_factory):
    """1 s along x, a 0.4 s gap (stale), 0.6 s of a turn, the deadman released at 2 s."""
    rows = [[t, 0.01, 0, 0, 0, 0, 0, 1] for t in np.linspace(0.0, 0.98, 50)]
    rows += [[t, 0, 0, 0, 0, 0, 0.05, 1] for t in np.linspace(1.4, 1.98, 30)]
    rows += [[2.0, 0, 0, 0, 0, 0, 0, 0]]
    return write_device_csv(tmp_path_factory.mktemp("op") / "operator.csv", np.array(rows))


def _task(folder: Path, extra: str = "", name: str = "task.toml") -> Path:
    """paper_sine_x in kinematic mode (plus ``extra`` TOML), as a task file in ``folder``."""
    text = (TASKS / "paper_sine_x.toml").read_text().replace('"physics"', '"kinematic"')
    path = folder / name
    path.write_text(text + extra)
    return path


# -- the README's example ----------------------------------------------------------------------
def test_the_readme_push_names_the_flipper_range_end(push_file, tmp_path, capsys):
    """MuJoCo physics as the README runs it: the chassis rises until the flipper height's
    range-end slow-down stops the arm (measured: it begins at 0.825 s, the height comes to
    1.3 % of its range from its upper end, the speed below 5 % from 1.375 s); the flipper's
    speed bound before it (from 0.7 s); the stale stream after the file ends (2.1 s)."""
    out = tmp_path / "out"
    argv = ["teleop", "paper_sine_x", "--device", str(push_file), "--headless",
            "--duration", "3", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr()
    text = printed.out
    assert "flipper_height range end: from 0.825 s" in text
    assert "closest: flipper_height at 1.3 % of its range from its upper end" in text
    assert "stale command: from 2.100 s" in text and "at the end: stale command" in text
    # the operator's checks, not the paper's (the measured flipper speed is shown, not judged)
    checks = next(line for line in text.splitlines() if line.startswith("checks: "))
    assert "flipper_command_deg_s ok" in checks and "axis_distance_mm ok" in checks
    assert "position_error_mm" not in checks and "flipper_speed_deg_s" not in checks
    assert "skipped 31 (no solve: idle 31)" in text
    # the live status (stderr is no terminal here: one line per change)
    assert "teleop t=0.825 s: flipper_height range end: flipper_height at 8.1 %" in printed.err

    metrics = _strict((out / "metrics.json").read_text())
    end = _limit(metrics, "range_end", "flipper_height")
    assert end["first_s"] == pytest.approx(0.825, abs=0.05)
    assert end["min_margin"] == pytest.approx(0.013, abs=0.003)
    assert end["stopped_s"] == pytest.approx(1.375, abs=0.1)
    assert end["total_s"] == pytest.approx(1.425, abs=0.1) and not end["to_the_end"]
    assert _limit(metrics, "speed_bound", "flipper_height")["first_s"] == pytest.approx(
        0.7, abs=0.05
    )
    stale = _limit(metrics, "stale_command")
    assert stale["first_s"] == pytest.approx(2.1) and stale["to_the_end"]
    assert stale["total_s"] == pytest.approx(0.9)
    tel = metrics["teleop"]
    assert tel["moved_mm"] == pytest.approx(17.4, abs=1.0)
    assert tel["commanded_mm"] == pytest.approx(43.6, abs=1.0)
    assert all(row["ok"] for row in metrics["checks"].values())
    # what is reported and not checked: the servo's overshoot over 45 °/s (45.21 measured)
    assert 45.0 < metrics["whole_run"]["speed_limits"]["max_flipper_deg_s"] < 45.5
    assert metrics["checks"]["flipper_command_deg_s"]["value"] == pytest.approx(45.0, rel=1e-9)


# -- stale stream and deadman ---------------------------------------------------------------
def test_a_stale_stream_and_a_deadman_release_are_named(robot):
    """The controller's own reasons, kinematic: the stream stops at 1 s, then the deadman
    is released at 2 s with commands still coming."""
    c = cjik.InsertionConstraint(robot)
    tel = Teleop(robot, c, "qp", period=T)
    tel.reset(robot.q_home)
    q, history, steps = robot.q_home.copy(), LimitHistory(T), []
    for k in range(int(3.0 / T)):
        t = k * T
        if t <= 1.0 or t >= 1.5:
            tel.command([0.01, 0, 0, 0, 0, 0], t, deadman=t < 2.0)
        step = tel.update(q, t)
        history.add(t, step.limits)
        steps.append((t, step))
        q = q + step.qdot * T
    kinds = {t: {limit.kind for limit in s.limits} for t, s in steps}
    stale = [t for t, k in kinds.items() if "stale_command" in k]
    assert 1.1 - 1e-9 <= stale[0] <= 1.1 + T  # the first cycle past the 0.1 s timeout
    assert max(stale) < 1.5  # fresh again
    first = next(s for t, s in steps if t == stale[0])
    assert first.state is State.HALTING
    limit = next(x for x in first.limits if x.kind == "stale_command")
    assert limit.margin == pytest.approx(stale[0] - 1.0) and "since 1.000 s" in limit.text
    deadman = [t for t, k in kinds.items() if "deadman" in k]
    assert deadman[0] == pytest.approx(2.0) and deadman[-1] == pytest.approx(3.0 - T)
    assert all(not np.any(s.qdot) for t, s in steps if t >= 2.25)  # halted, and says why
    assert "deadman" in {lim.kind for lim in steps[-1][1].limits}
    entries = {e["kind"]: e for e in history.summary()}
    assert entries["deadman"]["first_s"] == pytest.approx(2.0) and entries["deadman"]["to_the_end"]
    assert entries["stale_command"]["total_s"] == pytest.approx(1.5 - stale[0], abs=1e-9)
    assert describe(entries["deadman"]).startswith("deadman: from 2.000 s for 0.975 s")


def test_the_insertion_depth_is_named(robot):
    """A push deeper along the link (sliding opening constraint, kinematic, 3 cm/s): the
    depth band stops it (measured: from 4.85 s, the opening 20.0 mm along the link, 0 mm
    from its limit, stopped from 4.875 s)."""
    c = cjik.OpeningConstraint(robot, "spherical_wrist_1_link")
    tel = Teleop(robot, c, "qp", period=T)
    tel.reset(robot.q_home)
    q, history = robot.q_home.copy(), LimitHistory(T)
    for k in range(int(5.5 / T)):
        tel.command([0, 0, -0.03, 0, 0, 0], k * T, frame="insertion")
        step = tel.update(q, k * T)
        history.add(k * T, step.limits)
        q = q + step.qdot * T
    depth = next(e for e in history.summary() if e["kind"] == "insertion_depth")
    assert depth["first_s"] == pytest.approx(4.85, abs=0.1) and depth["to_the_end"]
    assert depth["stopped_s"] == pytest.approx(4.875, abs=0.1) and depth["min_scale"] == 0.0
    assert depth["min_margin"] < 1e-4
    assert depth["closest"].startswith("the opening 20.0 mm along the inserted link, 0.0 mm")
    assert np.linalg.norm(step.qdot) < 1e-9 and step.limits[0].kind == "insertion_depth"


def test_the_cli_names_stale_and_deadman(operator_file, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["teleop", str(_task(tmp_path)), "--device", str(operator_file), "--headless",
            "--duration", "2.5", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr()
    assert "stale command: from 1.100 s, 2 times" in printed.out
    assert "deadman: from 2.000 s for 0.5 s (until the end of the run)" in printed.out
    assert "teleop t=1.100 s: halting — command stale" in printed.err
    assert "teleop t=2.000 s: deadman: deadman released" in printed.err
    metrics = _strict((out / "metrics.json").read_text())
    assert _limit(metrics, "deadman")["first_s"] == pytest.approx(2.0)


def test_the_terminal_line_is_redrawn_with_the_reasons():
    history = LimitHistory(T)
    limit = Limit("range_end", "joint_2", 0.05, 0.5, "joint_2 at 5.0 % of its range")
    history.add(0.5, [limit])
    loop = SimpleNamespace(history=history, duration=3.0, observer=None)
    stream = io.StringIO()
    from cjik.cli.teleop import LiveStatus

    step = SimpleNamespace(state=State.FOLLOWING, scale=0.5, limits=(limit,), message="")
    with LiveStatus(loop, stream, tty=True) as live:
        assert loop.observer is live
        live(0.5, step)
    assert stream.getvalue() == (
        "\r\x1b[Kt 0.50/3 s  following  scale 0.50  joint_2 at 5.0 % of its range [from 0.50 s]"
        "\r\x1b[K"
    )
    assert loop.observer is None


# -- the operator's checks ------------------------------------------------------------------
def test_an_opening_off_its_bar_exits_3_and_replays_the_same(operator_file, tmp_path, capsys):
    """The opening believed 0.3 mm off where it is: the controller holds the believed one,
    the true axis distance (measured 0.29 mm) misses the 0.1 mm bar; no supervisor stop (it
    sees the controller's view)."""
    task = _task(tmp_path, "\n[faults]\nopening_error = [0.0003, 0.0, 0.0]\n")
    record = tmp_path / "rec.json"
    argv = ["teleop", str(task), "--device", str(operator_file), "--headless", "--duration",
            "1", "--out", str(tmp_path / "a"), "--record", str(record),
            "--no-progress"]  # fmt: skip
    assert main(argv) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("cjik: checks failed: axis_distance_mm 0.29")
    assert err[-1].endswith("> 0.1") and len(err) == 1
    assert main([*argv, "--no-check"]) == 0
    capsys.readouterr()
    assert main(["replay", str(record), "--out", str(tmp_path / "b"), "--no-progress"]) == 3
    assert "checks failed: axis_distance_mm 0.29" in capsys.readouterr().err
    assert main(["replay", str(record), "--out", str(tmp_path / "b"), "--no-check"]) == 0


def test_a_supervisor_stop_fails_its_check(operator_file, tmp_path, capsys):
    """A 0.6 mm opening error: the supervisor stops the arm (the believed distance > 0.5 mm);
    the summary and the failed check name it."""
    task = _task(tmp_path, "\n[faults]\nopening_error = [0.0006, 0.0, 0.0]\n")
    argv = ["teleop", str(task), "--device", str(operator_file), "--headless", "--duration",
            "0.5", "--out", str(tmp_path / "a"), "--no-progress"]  # fmt: skip
    assert main(argv) == 3
    printed = capsys.readouterr()
    assert "supervisor stop: from 0.000 s" in printed.out
    assert "stopped by the supervisor: axis_distance" in printed.out
    assert "supervisor_stop 1 > 0 (axis_distance at 0 s)" in printed.err


# -- recordings -----------------------------------------------------------------------------
def _metrics(folder: Path):
    def drop(value):  # without wall-clock timings
        if isinstance(value, dict):
            return {k: drop(v) for k, v in value.items() if "solve_time" not in k}
        return value

    return drop(_strict((folder / "metrics.json").read_text()))


def test_recordings_replay_elsewhere(operator_file, tmp_path, capsys, monkeypatch):
    """A task file is named relative to the recording, a shipped task by its name: the
    recording and its task copied into another folder replay from any working directory."""
    made = tmp_path / "made"
    (made / "tasks").mkdir(parents=True)
    task = _task(made / "tasks")
    record = made / "recs" / "run.json"
    argv = ["teleop", str(task), "--device", str(operator_file), "--headless", "--duration",
            "1", "--record", str(record), "--out", str(made / "live"), "--json"]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    doc = _strict(record.read_text())
    assert doc["task"] == "../tasks/task.toml" and doc["version"] == 2

    moved = tmp_path / "elsewhere"
    shutil.copytree(made / "tasks", moved / "tasks")
    shutil.copytree(made / "recs", moved / "recs")
    shutil.rmtree(made / "tasks")  # the original is gone
    monkeypatch.chdir(tmp_path)
    assert main(["replay", "elsewhere/recs/run.json", "--out", "again", "--no-progress"]) == 0
    capsys.readouterr()
    assert _metrics(tmp_path / "again") == _metrics(made / "live")

    # a shipped task by its name; a version-1 recording with an absolute path still replays
    shipped = tmp_path / "shipped.json"
    assert main(["teleop", "paper_sine_x", "--mode", "kinematic", "--device", str(operator_file),
                 "--headless", "--duration", "0.5", "--record", str(shipped), "--out",
                 str(tmp_path / "s"), "--no-progress"]) == 0  # fmt: skip
    doc = _strict(shipped.read_text())
    assert doc["task"] == "paper_sine_x"
    old = tmp_path / "old.json"
    old.write_text(json.dumps({**doc, "version": 1, "task": str(moved / "tasks" / "task.toml")}))
    assert main(["replay", str(old), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    capsys.readouterr()
    old.write_text(json.dumps({**doc, "version": 1, "task": "/nowhere/tasks/task.toml"}))
    assert main(["replay", str(old)]) == 1
    err = capsys.readouterr().err.strip()
    assert "its task '/nowhere/tasks/task.toml' is not found" in err and "\n" not in err


# -- strict JSON, --video -------------------------------------------------------------------
def test_the_json_is_strict(operator_file, tmp_path, capsys):
    """A run shorter than 2 s has no after_2s samples (NaN figures): written as null."""
    out, record = tmp_path / "out", tmp_path / "rec.json"
    argv = ["teleop", str(_task(tmp_path)), "--device", str(operator_file), "--headless",
            "--duration", "0.5", "--out", str(out), "--record", str(record), "--json",
            "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    printed = _strict(capsys.readouterr().out)
    written = _strict((out / "metrics.json").read_text())
    assert printed == written and _nulls(written["after_2s"]) > 10
    assert _strict(record.read_text())["readings"]


def test_video_without_a_path_goes_to_out(offscreen_gl, operator_file, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["teleop", str(_task(tmp_path)), "--device", str(operator_file), "--headless",
            "--duration", "0.3", "--out", str(out), "--no-progress", "--video"]  # fmt: skip
    assert main(argv) == 0
    assert f"video: {out / 'teleop.mp4'}" in capsys.readouterr().out
    assert (out / "teleop.mp4").read_bytes()[4:8] == b"ftyp"


def test_a_video_path_must_be_an_mp4(operator_file, capsys):
    assert main(["teleop", "--device", str(operator_file), "--headless", "--video", "x"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("cjik: error: --video: 'x' is not an .mp4 path") and "\n" not in err
