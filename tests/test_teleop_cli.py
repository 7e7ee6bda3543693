"""``cjik teleop --headless`` from a device file, ``--record`` and ``cjik replay``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cjik.cli.main import main
from cjik.teleop.devices import write_device_csv


def _without_timings(value):
    """The metrics less their wall-clock entries (solve times)."""
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if "solve_time" not in k}
    return value


@pytest.fixture(scope="module")
def operator_file(tmp_path_factory):
    """1 s along x at 1 cm/s, a 0.4 s gap (a silent device: the arm halts), 0.6 s of a turn
    about z with the deadman, then the deadman released."""
    rows = [[t, 0.01, 0, 0, 0, 0, 0, 1] for t in np.linspace(0.0, 0.98, 50)]
    rows += [[t, 0, 0, 0, 0, 0, 0.05, 1] for t in np.linspace(1.4, 1.98, 30)]
    rows += [[2.0, 0, 0, 0, 0, 0, 0, 0]]
    return write_device_csv(tmp_path_factory.mktemp("op") / "operator.csv", np.array(rows))


def test_headless_teleop_records_and_replays_the_same_run(operator_file, tmp_path, capsys):
    live, again, other = tmp_path / "live", tmp_path / "again", tmp_path / "cj"
    record = tmp_path / "run.json"
    argv = ["teleop", "paper_sine_x", "--device", str(operator_file), "--headless",
            "--duration", "2.5", "--record", str(record), "--out", str(live), "--json"]  # fmt: skip
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["teleop"]["readings"] > 40 and printed["teleop"]["rejected_commands"] == []
    metrics = json.loads((live / "metrics.json").read_text())
    whole = metrics["whole_run"]
    assert (
        whole["axis_distance_mm"]["max"] <= 0.02 and whole["contacts"]["samples_with_contact"] == 0
    )
    assert (live / "trajectory.npz").is_file() and (live / "fig6_position_error.png").is_file()
    states = np.load(live / "trajectory.npz")["controller_state"].tolist()
    assert {"following", "halting", "idle"} <= set(states)

    assert main(["replay", str(record), "--out", str(again), "--json"]) == 0
    capsys.readouterr()
    replayed = json.loads((again / "metrics.json").read_text())
    assert _without_timings(replayed) == _without_timings(metrics)  # figure for figure

    assert main(["replay", str(record), "--solver", "cj", "--out", str(other)]) == 0
    compared = json.loads((other / "metrics.json").read_text())
    assert compared["whole_run"]["axis_distance_mm"]["max"] <= 0.02


def test_the_same_metric_keys_as_cjik_run(operator_file, tmp_path, capsys):
    assert main(["run", "paper_sine_x", "--duration", "0.5", "--out", str(tmp_path / "r"),
                 "--no-progress", "--no-check"]) == 0  # fmt: skip
    assert main(["teleop", "--device", str(operator_file), "--headless", "--duration", "0.5",
                 "--out", str(tmp_path / "t")]) == 0  # fmt: skip
    capsys.readouterr()

    def keys(value, prefix=""):
        if not isinstance(value, dict):
            return {prefix}
        return set().union(*(keys(v, f"{prefix}.{k}") for k, v in value.items()))

    run = json.loads((tmp_path / "r" / "metrics.json").read_text())
    teleop = json.loads((tmp_path / "t" / "metrics.json").read_text())

    def outside(found, *tops):  # the keys outside the given top-level entries
        return {k for k in found if not k.startswith(tuple(f".{t}." for t in tops))}

    # the same figures; the checks are the operator's, and teleop says what slowed the arm
    assert outside(keys(run), "checks") == outside(keys(teleop), "checks", "teleop")
    assert set(teleop["checks"]) == {
        "axis_distance_mm", "contacts", "speed_limits_use", "flipper_command_deg_s",
        "supervisor_stop",
    }  # fmt: skip
    assert {"limits", "states", "commanded_mm", "moved_mm"} <= set(teleop["teleop"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["teleop", "--device", "nowhere.csv", "--headless"], "--device: 'nowhere.csv' is neither"),
        (["teleop", "--device", "keyboard", "--headless"], "browser console"),
        (["teleop", "--device", "mouse", "--headless"], "needs the viewer"),
        (["teleop", "--device", "keyboard", "--solver", "foo"], "--solver: unknown solver 'foo'"),
        (["replay", "missing.json"], "not a cjik teleop recording"),
    ],
)
def test_bad_arguments_give_one_line(argv, message, capsys):
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("cjik: error: ") and message in err and "\n" not in err
