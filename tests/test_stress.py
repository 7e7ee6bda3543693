"""``cjik stress`` (cjik.experiments.stress): grids, parallel runs, the table, and the Must-show row."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import textwrap

import psutil
import pytest

import cjik
from cjik.cli.main import main
from cjik.experiments import stress
from cjik.experiments.jsonio import json_ready
from cjik.experiments.stress import (
    COLUMNS,
    Calibration,
    SolverSpec,
    calibrations,
    load_grid,
    markdown,
    parse_solver,
    run_stress,
    sample_cases,
)
from cjik.experiments.taskfile import load_task
from cjik.sim.torques import SensorOptions

COMBINED = "noise 0.1 mrad + delay 1 + drops 5 %"
NOISE = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05)  # [N·m]: the shipped grid's torque sensors


def _grid(tmp_path, text, name="grid.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_shipped_grid():
    cases, solvers = load_grid("faults")
    names = [c.name for c in cases]
    assert len(names) == len(set(names)) >= 15
    combined = next(c for c in cases if c.name == COMBINED)
    assert combined.sim == {"noise": 1e-4, "delay": 1} and combined.faults.drop == 0.05
    stall = next(c for c in cases if c.name == "joint_3 stalls at 5 s").faults.stall
    assert stall is not None and stall.joint == "joint_3" and stall.time == 5.0
    assert solvers == ("cj", "cj-paper", "qp")
    # the faults that end on the rim, each without and with sensing (reaction "stop")
    sensed = [c for c in cases if c.sensing and c.reaction == "stop"]
    assert len(sensed) == 5
    for case in sensed:
        twin = next(c for c in cases if c.name == case.name.removesuffix(" + sensing"))
        assert not twin.sensing and twin.faults == case.faults and twin.sim == case.sim
        assert twin.supervisor == case.supervisor and case.reaction == "stop"
        assert case.sensors == SensorOptions(torque_noise=NOISE)
    unsupervised = {c.name.partition(",")[0] for c in cases if not c.supervisor}
    assert unsupervised == {"opening off 6 mm", "opening off 7 mm", "joint_3 stalls at 5 s"}
    # and the opening and height cases again, re-registered: the same faults and sensors
    rereg = [c for c in cases if c.reaction == "reregister"]
    assert [c.name for c in rereg] == [
        "opening off 6 mm, no supervisor + reregister",
        "opening off 7 mm, no supervisor + reregister",
        "flipper slip 50 % (unobserved) + reregister",
        "model: l_f +5 % + reregister",
    ]
    for case in rereg:
        twin = next(c for c in cases if c.name == case.name.replace("reregister", "sensing"))
        assert case.sensing and twin.faults == case.faults
        assert case.supervisor == twin.supervisor and case.sensors == twin.sensors


def test_sensing_supervisor_and_sensors_keys(tmp_path):
    path = _grid(
        tmp_path,
        """
        [sensors]
        torque_noise = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05]
        seed = 7
        [[case]]
        name = "felt"
        slip = 0.5
        sensing = true
        [[case]]
        name = "re-registered, no supervisor"
        sensing = true
        reaction = "reregister"
        supervisor = false
        [[case]]
        name = "blind"
        [grid]
        sensing = [false, true]
        """,
    )
    cases, _ = load_grid(path)
    felt, rereg, blind, off, on = cases
    sensors = SensorOptions(torque_noise=NOISE, seed=7)
    assert felt.sensing and felt.reaction == "stop" and felt.supervisor
    assert felt.sensors == sensors and felt.faults.slip == 0.5
    assert rereg.reaction == "reregister" and not rereg.supervisor and rereg.sensors == sensors
    assert not blind.sensing and blind.supervisor and blind.sensors is None  # not sensing
    assert (off.name, off.sensing, on.name, on.sensing) == (
        "sensing=False",
        False,
        "sensing=True",
        True,
    )
    assert on.settings == {"sensing": True} and rereg.settings["reaction"] == "reregister"
    # without [sensors] the sensing cases keep the task's
    plain, _ = load_grid(_grid(tmp_path, "[[case]]\nsensing = true\n", "plain.toml"))
    assert plain[0].sensing and plain[0].sensors is None


def test_one_calibration_per_solver_name():
    """A calibration per (solver name, sensors) of the sensing cases: solvers that differ
    only in options share one; a grid without sensing needs none."""
    cases, _ = load_grid("faults")
    solvers = [parse_solver("cj"), parse_solver("cj:on_limit=report"), parse_solver("qp")]
    needed = calibrations("t.toml", cases, solvers, duration=2.0, mode=None)
    assert [c.solver for c in needed] == ["cj", "qp"]
    assert needed[0] == Calibration("t.toml", "cj", SensorOptions(torque_noise=NOISE), 2.0, None)
    assert calibrations("t.toml", [c for c in cases if not c.sensing], solvers) == []


def test_grid_product_and_sampling(tmp_path):
    path = _grid(
        tmp_path,
        """
        [[case]]
        name = "base"
        [grid]
        noise = [0.0, 1e-4]
        delay = [0, 1, 2]
        """,
    )
    cases, solvers = load_grid(path)
    assert solvers == () and len(cases) == 7
    assert cases[0].name == "base" and cases[-1].name == "noise=0.0001, delay=2"
    assert cases[-1].sim == {"noise": 1e-4, "delay": 2}
    sample = sample_cases(cases, 3, seed=1)
    assert len(sample) == 3 and sample == sample_cases(cases, 3, seed=1)
    assert [c.name for c in sample] == [c.name for c in cases if c in sample]  # grid order


@pytest.mark.parametrize(
    "text, problem",
    [
        ("[[case]]\nname = 'a'\ndrop = 2\n", "case[0]: drop must be a probability"),
        ("[[case]]\nnoise = 'big'\n", "case[0].noise: must be a number or a list of numbers"),
        ("[[case]]\ncolour = 1\n", "case[0].colour: unknown key"),
        ("[[case]]\nname = 'a'\n[[case]]\nname = 'a'\n", "case name 'a' appears twice"),
        ("[grid]\ndelay = 1\n", "grid.delay: must be a non-empty list of values"),
        ("[grid]\ndelay = [-1]\n", "grid.delay: must be >= 0"),
        ("solvers = ['magic']\n[[case]]\n", "solvers: unknown solver 'magic'"),
        ("description = 'nothing'\n", "no cases"),
        ("case = 3\n", "case: must be an array of tables"),
        ("[[case]\n", "not a valid TOML file"),
        ("[[case]]\nsensing = 'yes'\n", "case[0].sensing: must be true or false, got string 'yes'"),
        (
            "[[case]]\nsensign = true\n",
            "case[0].sensign: unknown key 'sensign' — did you mean 'sensing'?",
        ),
        (
            "[[case]]\nsensing = true\nreaction = 'stpo'\n",
            "case[0].reaction: must be one of stop, reregister, none, got 'stpo' — did you mean 'stop'?",
        ),
        ("[[case]]\nreaction = 'stop'\n", "case[0].reaction: needs sensing = true"),
        ("[[case]]\nsupervisor = 0\n", "case[0].supervisor: must be true or false"),
        ("[[case]]\nsupervsior = false\n", "did you mean 'supervisor'?"),
        ("[grid]\nsensing = [true]\nreaction = ['halt']\n", "grid.reaction: must be one of"),
        (
            "[sensor]\ntorque_noise = 0.1\n[[case]]\n",
            "sensor: unknown key 'sensor' — did you mean 'sensors'?",
        ),
        ("[sensors]\ntorque_noise = -0.1\n[[case]]\n", "sensors.torque_noise: must be >= 0"),
        ("[sensors]\ntorque_nosie = 0.1\n[[case]]\n", "did you mean 'torque_noise'?"),
        ("sensors = 0.1\n[[case]]\n", "sensors: must be a table"),
    ],
)
def test_malformed_grids(tmp_path, text, problem):
    path = _grid(tmp_path, text)
    with pytest.raises(cjik.TaskFileError) as info:
        load_grid(path)
    assert "\n" not in str(info.value) and str(info.value).startswith(str(path))
    assert problem in str(info.value)


def test_parse_solver():
    spec = parse_solver("cj:on_limit=scale,drift_gain=5")
    assert spec.name == "cj" and spec.options == {"on_limit": "scale", "drift_gain": 5}
    assert spec.label == "cj (on_limit=scale, drift_gain=5)" and parse_solver("qp").label == "qp"
    with pytest.raises(cjik.CjikError, match="unknown solver 'magic'"):
        parse_solver("magic")
    with pytest.raises(cjik.CjikError, match="key=value"):
        parse_solver("cj:scale")


def test_the_qp_keeps_the_opening_under_noise_delay_and_drops():
    """Must show: the paper's task (physics, 40 s) with σ = 0.1 mrad, one period of delay
    and 5 % dropped cycles: the QP keeps the opening within 0.5 mm of the link axis with
    no contact and no limit exceeded (and with the supervisor on it never has to stop)."""
    cases, _ = load_grid("faults")
    chosen = [c for c in cases if c.name in ("none", COMBINED)]
    seen = []
    rows = run_stress(
        "paper_sine_x",
        chosen,
        [parse_solver("cj"), parse_solver("qp")],
        workers=2,
        on_result=lambda done, total, row: seen.append((done, total)),
    )
    assert sorted(seen) == [(i, 4) for i in range(1, 5)]
    assert [(r["case"], r["solver"]) for r in rows] == [
        ("none", "cj"), ("none", "qp"), (COMBINED, "cj"), (COMBINED, "qp"),
    ]  # fmt: skip
    qp = rows[3]
    assert qp["mode"] == "physics" and qp["duration_s"] == pytest.approx(40.0)
    assert qp["axis_distance_mm"] <= 0.5
    assert qp["contacts"] == 0 and qp["min_clearance_mm"] > 0
    assert qp["samples_over_limit"] == 0 and qp["speed_use_max"] <= 1.0 + 1e-9
    assert not qp["left_range"] and not qp["stopped"] and qp["verdict"] == "ok"
    assert qp["axis_distance_mm"] > rows[1]["axis_distance_mm"]  # the faults do show
    table = markdown(rows)
    assert table.count("\n") == 2 + len(rows)
    assert table.splitlines()[0].count("|") == len(COLUMNS) + 1


def test_cli_stress(tmp_path, capsys):
    grid = _grid(
        tmp_path,
        """
        [[case]]
        name = "none"
        [[case]]
        name = "opening off 5 mm"
        opening_error = [0.005, 0, 0]
        opening_frame = "plate"
        """,
    )
    out = tmp_path / "out"
    args = ["stress", "along_axis", "--grid", str(grid), "--duration", "0.5", "--mode",
            "kinematic", "--solvers", "cj:on_limit=scale,qp", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "[4/4]" in captured.err  # progress
    lines = captured.out.splitlines()
    assert lines[0].startswith("| fault | solver |") and len(lines) == 2 + 4 + 1
    assert "axis_distance @ 0 s" in captured.out and "safe stop" in captured.out
    data = json.loads((out / "stress.json").read_text())
    assert data["task"] == "along_axis" and data["supervisor"] is True
    assert [r["solver"] for r in data["rows"]] == ["cj (on_limit=scale)", "qp"] * 2
    assert (out / "stress.md").read_text().startswith("along_axis — kinematic, 0.5 s")


@pytest.mark.parametrize(
    "extra, match",
    [
        (["no_such_task"], "task file not found"),
        (["paper_sine_x", "--grid", "nowhere"], "stress grid not found"),
        (["paper_sine_x", "--solvers", "magic"], "unknown solver 'magic'"),
        (["paper_sine_x", "--workers", "0"], "--workers must be >= 1"),
        (["paper_sine_x", "--sample", "0"], "--sample must be >= 1"),
        (["paper_sine_x", "--duration", "-1"], "--duration: must be > 0 and finite"),
    ],
)
def test_cli_stress_errors_are_one_line(extra, match, capsys, tmp_path):
    assert main(["stress", *extra, "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cjik: error: ") and match in err


def test_a_case_the_loop_rejects_fails_before_anything_runs(tmp_path, capsys):
    grid = _grid(tmp_path, "[[case]]\nstall = { joint = 'joint_9' }\n")
    assert main(["stress", "paper_sine_x", "--grid", str(grid), "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "case 'case[0]': stall joint 'joint_9' is not a joint" in err


@pytest.mark.parametrize(
    "grid, flags, problem",
    [
        ("[[case]]\nname = 'felt'\nsensing = true\n", ["--mode", "kinematic"],
         "case 'felt': sensing needs the physics mode (torques), not 'kinematic'"),
        ("[sensors]\ntorque_noise = [0.1, 0.1]\n[[case]]\nname = 'felt'\nsensing = true\n", [],
         "case 'felt': sensors.torque_noise needs 1 or 7 values (one per joint), got 2"),
    ],
)  # fmt: skip
def test_a_sensing_case_the_loop_rejects_fails_before_any_calibration(
    tmp_path, capsys, grid, flags, problem
):
    path = _grid(tmp_path, grid)
    args = ["stress", "paper_sine_x", "--grid", str(path), *flags, "--out", str(tmp_path)]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and problem in err


#: paper_sine_x with a quicker path that goes the other way first: 5 cm along -x and back
#: in 6 s (the sine's 40 s take the link to the rim at 27.8 s; this one at 2.5 s)
_EARLY = {
    'name = "paper_sine_x"': 'name = "early_touch"',
    'type = "sine"': 'type = "bump"',
    "period = 40.0": "period = 6.0",
    "axis = [1.0, 0.0, 0.0]": "axis = [-1.0, 0.0, 0.0]",
}

_TOUCH = """
[sensors]
torque_noise = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05]
[[case]]
name = "off 7 mm"
opening_error = [0.007, 0.0, 0.0]
opening_frame = "plate"
supervisor = false
[[case]]
name = "off 7 mm + sensing"
opening_error = [0.007, 0.0, 0.0]
opening_frame = "plate"
supervisor = false
sensing = true
[[case]]
name = "off 7 mm + detect only"
opening_error = [0.007, 0.0, 0.0]
opening_frame = "plate"
supervisor = false
sensing = true
reaction = "none"
"""


def test_a_sensing_row_against_its_twin(tmp_path, monkeypatch):
    """The opening registered 7 mm off, no supervisor, on a path that reaches the rim at
    2.5 s: without sensing the link presses on it (130 N, 0.97 s); with sensing ("stop")
    the touch is detected within a physics step and left (12 N, 50 ms); detect-only
    ("none") sees it as well and changes nothing (130 N, 0.97 s). One calibration for
    the two sensing cases, in this process before the runs, passed to both."""
    text = load_task("paper_sine_x").path.read_text()
    for old, new in _EARLY.items():
        assert old in text
        text = text.replace(old, new)
    task = tmp_path / "early.toml"
    task.write_text(text)
    grid = _grid(tmp_path, _TOUCH)
    calls = []

    def counted(*args, **kwargs):
        calls.append(args[1])
        return calibrate(*args, **kwargs)

    calibrate = stress.calibrate_task
    monkeypatch.setattr(stress, "calibrate_task", counted)
    seen = []
    rows = run_stress(
        task,
        load_grid(grid)[0],
        [parse_solver("cj")],
        duration=3.5,
        workers=1,
        on_calibrated=lambda done, total, about: seen.append((done, total, about["solver"])),
    )
    assert calls == ["cj"] and seen == [(1, 1, "cj")]
    blind, felt, detect = rows
    assert blind["contacts"] and felt["contacts"] and detect["contacts"]
    assert not blind["sensing"] and felt["sensing"] and felt["reaction"] == "stop"
    assert detect["reaction"] == "none" and not felt["supervisor"]
    assert felt["calibration"] == detect["calibration"] and felt["calibration"]["seed"] == 1
    assert blind["calibration"] is None and math.isnan(blind["detection_delay_s"])
    assert 0.0 <= felt["detection_delay_s"] <= 0.01
    assert felt["sensing_metrics"]["false_detections"] == 0
    assert felt["peak_contact_force_n"] < 0.25 * blind["peak_contact_force_n"]  # 12 / 130 N
    assert felt["longest_contact_s"] < 0.25 * blind["longest_contact_s"]  # 0.05 / 0.97 s
    assert detect["sensing_metrics"]["detections"] >= 1
    for key in ("peak_contact_force_n", "longest_contact_s", "final_axis_distance_mm"):
        assert detect[key] == pytest.approx(blind[key], rel=1e-9)  # detect only: the same run
    names = [name for name, _ in COLUMNS]
    cells = [
        [c.strip() for c in line.strip("|").split("|")] for line in markdown(rows).splitlines()[2:]
    ]
    delays = [line[names.index("detection delay [ms]")] for line in cells]
    assert delays[0] == "–" and delays[1] == f"{1e3 * felt['detection_delay_s']:.3g}"
    assert {line[names.index("safe stop")] for line in cells} == {"off"}


def _row(**changes):
    """A table row as :func:`cjik.experiments.stress.row` gives it (a synthetic run)."""
    row = {
        "case": "c", "solver": "cj", "axis_distance_mm": 1.0,
        "believed_axis_distance_mm": 0.5, "tracking_error_mm": 0.2, "speed_use_max": 0.5,
        "samples_over_limit": 0, "left_range": False, "contacts": 30,
        "min_clearance_mm": -0.01, "stopped": False, "stop_rule": "", "stop_time_s": math.nan,
        "warnings": 0, "supervisor": True, "sensing": True, "peak_contact_force_n": 1.4392,
        "longest_contact_s": 0.03, "detection_delay_s": 0.003, "final_axis_distance_mm": 4.08,
        "sensing_metrics": {"detections": 1, "false_detections": 0}, "verdict": "CONTACT",
    }  # fmt: skip
    row.update(changes)
    return row


@pytest.mark.parametrize(
    "changes, cells",
    [
        ({}, ("1.44", "0.03", "3", "4.08", "–")),
        ({"sensing": False, "detection_delay_s": math.nan}, ("1.44", "0.03", "–", "4.08", "–")),
        ({"contacts": 0, "peak_contact_force_n": 0.0, "longest_contact_s": 0.0,
          "detection_delay_s": math.nan, "sensing_metrics": {"detections": 0, "false_detections": 0}},
         ("0", "0", "–", "4.08", "–")),
        ({"sensing_metrics": {"detections": 0, "false_detections": 0}, "detection_delay_s": math.nan},
         ("1.44", "0.03", "missed", "4.08", "–")),
        ({"sensing_metrics": {"detections": 3, "false_detections": 2}}, ("1.44", "0.03", "3 (2 false)", "4.08", "–")),
        ({"supervisor": False}, ("1.44", "0.03", "3", "4.08", "off")),
        ({"stopped": True, "stop_rule": "axis_distance", "stop_time_s": 28.9},
         ("1.44", "0.03", "3", "4.08", "axis_distance @ 28.9 s")),
    ],
)  # fmt: skip
def test_contact_columns(changes, cells):
    """Peak force [N], longest contact [s], detection delay [ms] ("–" without sensing or
    without contact, "missed", false detections), final true axis distance [mm]; the
    safe-stop column says "off" for a run without the supervisor."""
    names = [name for name, _ in COLUMNS]
    read = dict(COLUMNS)
    columns = ("peak contact force [N]", "longest contact [s]", "detection delay [ms]",
               "final axis dist. [mm]", "safe stop")  # fmt: skip
    assert set(columns) <= set(names) and names[-1] == "verdict"
    assert tuple(read[c](_row(**changes)) for c in columns) == cells


@contextlib.contextmanager
def _deadline(seconds: float):
    """TimeoutError in this (the main) thread once ``seconds`` of wall clock have passed."""

    def expire(signum, frame):
        raise TimeoutError(f"still running after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _comparable(rows):
    """The rows as strict JSON data (NaN as None, so equal runs compare equal), without
    wall-clock columns (none today: stop and contact times are simulated time)."""
    return [{k: v for k, v in r.items() if "wall" not in k} for r in json_ready(rows)]


def test_ray_backend_gives_the_process_pools_table():
    """The same grid on the process pool and on a local Ray instance (2 CPUs): the same
    rows in the same order, progress as runs finish, and Ray shut down afterwards with
    none of its processes left. Ray is in the dev extra: no skip when it is missing."""
    import ray

    cases, _ = load_grid("faults")
    chosen = [c for c in cases if c.name in ("none", COMBINED)]  # seeded noise and drops
    solvers = [parse_solver("cj"), parse_solver("qp")]
    grid = dict(duration=0.5, mode="kinematic", workers=2)
    pool = run_stress("along_axis", chosen, solvers, **grid)
    assert not ray.is_initialized()
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    seen = []
    try:
        with _deadline(120):
            distributed = run_stress(
                "along_axis",
                chosen,
                solvers,
                **grid,
                backend="ray",
                on_result=lambda done, total, row: seen.append((done, total)),
            )
    finally:
        ray.shutdown()  # no-op unless run_stress failed to
    assert not ray.is_initialized()  # run_stress started Ray, so it shut it down
    left = [p for p in psutil.Process().children(recursive=True) if p.pid not in before]
    _, alive = psutil.wait_procs(left, timeout=10)
    assert not alive, [p.name() for p in alive]
    assert sorted(seen) == [(i, 4) for i in range(1, 5)]
    assert [(r["case"], r["solver"]) for r in distributed] == [
        ("none", "cj"), ("none", "qp"), (COMBINED, "cj"), (COMBINED, "qp"),
    ]  # fmt: skip
    assert _comparable(distributed) == _comparable(pool)
    assert markdown(distributed) == markdown(pool)
    assert distributed[3]["axis_distance_mm"] > distributed[1]["axis_distance_mm"]  # faults on


def test_backend_options_are_checked():
    with pytest.raises(cjik.CjikError, match="backend must be one of process, ray"):
        run_stress("along_axis", [], [], backend="dask")
    with pytest.raises(cjik.CjikError, match="address is for backend 'ray' only"):
        run_stress("along_axis", [], [], address="auto")


def test_a_runs_error_is_the_same_with_both_backends():
    """A run that fails in its worker (an option the solver does not take) raises the
    run's own cjik error, one line, with the pool and with Ray."""
    errors = []
    for backend in ("process", "ray"):
        with pytest.raises(cjik.TaskFileError) as info, _deadline(120):
            run_stress(
                "along_axis",
                [load_grid("faults")[0][0]],
                [SolverSpec("cj", {"bogus": 1})],  # (parse_solver refuses it at once)
                duration=0.2,
                mode="kinematic",
                backend=backend,
            )
        errors.append(str(info.value))
    assert errors[0] == errors[1] and "\n" not in errors[0]
    assert "solver: solver 'cj': unknown option 'bogus' (valid: " in errors[0]
