"""The command line (cjik.cli): run, compare, output files, one-line errors."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest

import cjik
from cjik.cli.compare import BUILTIN_SOLVERS
from cjik.cli.main import main
from cjik.experiments.plots import FIGURES


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """``cjik run paper_sine_x`` for 3 s: exit status, stdout and the output folder."""
    out = tmp_path_factory.mktemp("run")
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        status = main(
            ["run", "paper_sine_x", "--duration", "3", "--out", str(out), "--no-progress"]
        )
    return status, buffer.getvalue(), out


def test_run_writes_metrics_trajectory_and_figures(short_run, robot):
    status, stdout, out = short_run
    assert status == 0
    assert (out / "metrics.json").is_file() and (out / "trajectory.npz").is_file()
    for name in FIGURES:
        assert (out / name).stat().st_size > 1000
    assert f"figures: {out}/" in stdout
    assert "position error" in stdout and "after 2 s" in stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["task"] == "paper_sine_x" and m["solver"] == "cj" and m["rate_hz"] == 40.0
    assert set(m) >= {"after_2s", "whole_run", "checks", "paper"}
    with np.load(out / "trajectory.npz", allow_pickle=False) as npz:
        n = npz["t"].shape[0]
        assert n == 121
        for key in ("q", "qdot", "qdot_cmd"):
            assert npz[key].shape == (n, robot.nv)
        assert tuple(npz["joint_names"]) == robot.joint_names
        for key in (
            "scene",
            "ee_site",
            "insertion_body",
            "insertion_point",
            "opening_centre",
            "p_des",
            "R_des",
        ):
            assert key in npz.files


def test_metrics_recomputed_with_mujoco_alone(short_run):
    """Everything needed is in trajectory.npz: recompute two metrics with MuJoCo and numpy only."""
    _, _, out = short_run
    m = json.loads((out / "metrics.json").read_text())
    with np.load(out / "trajectory.npz", allow_pickle=False) as npz:
        model = mujoco.MjModel.from_xml_string(str(npz["scene"]))
        data = mujoco.MjData(model)
        site = model.site(str(npz["ee_site"])).id
        body = model.body(str(npz["insertion_body"])).id
        errors, distances = [], []
        for q, p_des in zip(npz["q"], npz["p_des"], strict=True):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            errors.append(np.max(np.abs(p_des - data.site_xpos[site])))
            R = data.xmat[body].reshape(3, 3)
            p_r = data.xpos[body] + R @ npz["insertion_point"]
            distances.append(np.linalg.norm((R.T @ (npz["opening_centre"] - p_r))[:2]))
    assert 1e3 * max(errors) == pytest.approx(
        m["whole_run"]["position_error_mm"]["max_abs"], rel=1e-9
    )
    assert 1e3 * max(distances) == pytest.approx(
        m["whole_run"]["axis_distance_mm"]["max"], rel=1e-9
    )


def test_run_json(tmp_path, capsys):
    status = main(
        [
            "run",
            "along_axis",
            "--duration",
            "0.5",
            "--mode",
            "kinematic",
            "--solver",
            "cj-paper",
            "--out",
            str(tmp_path),
            "--json",
            "--no-progress",
        ]
    )
    assert status == 0
    m = json.loads(capsys.readouterr().out)
    assert m["solver"] == "cj-paper" and m["mode"] == "kinematic"
    assert m["checks"]["position_error_mm"]["ok"] is None  # shorter than 2 s: nothing to judge


@pytest.mark.parametrize(
    "args, match",
    [
        (["run", "no_such_task"], "task file not found"),
        (["run", "paper_sine_x", "--solver", "magic"], "unknown solver 'magic'"),
        (["compare", "no_such_task"], "task file not found"),
    ],
)
def test_errors_are_one_line(args, match, capsys, tmp_path):
    assert main([*args, "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cjik: error: ") and match in err
    assert "Traceback" not in err


def test_malformed_file_from_the_console_script(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[trajectory]\ntype = 'sine'\namplitude = 'big'\nperiod = 4\n")
    proc = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "run", str(bad)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=False,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip() == (
        f"cjik: error: {bad}: trajectory.amplitude: must be a number, got string 'big'"
    )
    assert proc.stdout == ""


def test_usage_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main([])
    assert info.value.code == 2
    with pytest.raises(SystemExit):
        main(["run"])
    capsys.readouterr()


def test_compare_speed_limit(tmp_path, capsys):
    """The QP keeps every limit and the constraint; the CJ's violation is reported in numbers."""
    assert "qp" in cjik.available_solvers(), "the QP solver is not registered"
    # the tracking figures of the paper cannot hold with the speeds at their limits: status 3
    assert main(["compare", "speed_limit", "--out", str(tmp_path), "--no-progress"]) == 3
    captured = capsys.readouterr()
    table = captured.out
    assert captured.err.count("\n") == 1
    assert captured.err.startswith("cjik: checks failed: cj: position_error_mm ")
    assert "; cj-paper: " in captured.err and "speed_limits_use " in captured.err
    for name in BUILTIN_SOLVERS:
        assert name in table.splitlines()[1]  # one column per solver
    assert "speed-limit use max [%]" in table and "samples over a speed limit" in table
    results = json.loads((tmp_path / "compare.json").read_text())
    assert set(results) == set(BUILTIN_SOLVERS)
    assert (tmp_path / "compare.png").is_file() and (tmp_path / "qp" / "trajectory.npz").is_file()

    for name in ("qp", "cj"):  # both keep every bound and the opening
        run = results[name]["whole_run"]
        assert run["speed_limits"]["max_use"] <= 1.0 + 1e-9, name
        assert run["speed_limits"]["samples_over_limit"] == 0, name
        assert run["range_margin"]["min"] > 0, name
        assert run["axis_distance_mm"]["max"] <= 0.1, name
        assert run["solver"]["max_discrete_residual"] <= 5e-8, name  # c(q + θ̇T) = g
        assert run["contacts"]["samples_with_contact"] == 0, name
        assert run["solver"]["statuses"].get("limited", 0) > 0, name  # bounds really active

    paper = results["cj-paper"]["whole_run"]
    assert paper["speed_limits"]["max_use"] > 1.2  # commands beyond the limits ...
    assert paper["speed_limits"]["samples_over_limit"] > 10
    assert paper["solver"]["statuses"]["limits_exceeded"] > 10  # ... reported by the solver ...
    assert paper["axis_distance_mm"]["max"] > 1.0  # ... and, clipped by the drives, off the opening
    for value in (
        f"{100 * paper['speed_limits']['max_use']:.4g}",
        f"{paper['axis_distance_mm']['max']:.4g}",
    ):
        assert value in table


def test_run_writes_a_video(offscreen_gl, tmp_path, capsys):
    video = tmp_path / "run.mp4"
    argv = ["run", "paper_sine_x", "--duration", "0.3", "--mode", "kinematic", "--out",
            str(tmp_path), "--no-progress", "--no-check", "--video", str(video)]  # fmt: skip
    assert main(argv) == 0
    assert f"video: {video}" in capsys.readouterr().out
    head = video.read_bytes()[:12]
    assert head[4:8] == b"ftyp" and video.stat().st_size > 2000  # an MP4 with frames in it
