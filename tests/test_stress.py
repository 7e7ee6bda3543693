"""``cjik stress`` (cjik.experiments.stress): grids, parallel runs, the table, and the Must-show row."""

from __future__ import annotations

import contextlib
import json
import signal
import textwrap

import psutil
import pytest

import cjik
from cjik.cli.main import main
from cjik.experiments.jsonio import json_ready
from cjik.experiments.stress import (
    COLUMNS,
    SolverSpec,
    load_grid,
    markdown,
    parse_solver,
    run_stress,
    sample_cases,
)

COMBINED = "noise 0.1 mrad + delay 1 + drops 5 %"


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
