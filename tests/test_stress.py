"""``cjik stress`` (cjik.experiments.stress): grids, parallel runs, the table, and the Must-show row."""

from __future__ import annotations

import json
import textwrap

import pytest

import cjik
from cjik.cli.main import main
from cjik.experiments.stress import (
    COLUMNS,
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
    assert solvers == ("cj", "cj:on_limit=scale", "qp")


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
        (["paper_sine_x", "--duration", "-1"], "--duration must be > 0"),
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
