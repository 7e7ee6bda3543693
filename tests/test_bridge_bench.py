"""cjik.experiments.bridge_bench: the bridge's latency and CPU time over loopback DDS.

A short run only; no timing bars (the machines are noisy): the numbers must be finite,
positive and ordered, and the report must show them.
"""

from __future__ import annotations

import json
import math

import pytest

from cjik.cli.main import main
from cjik.exceptions import InvalidInputError
from cjik.experiments.bridge_bench import format_bridge_report, run_bridge_bench  # [ros] extra

CYCLES = 40


@pytest.fixture(scope="module")
def report():
    return run_bridge_bench(CYCLES)


def test_a_short_run_gives_ordered_positive_finite_numbers(report):
    assert report["cycles"] == CYCLES
    assert CYCLES - 2 <= report["measured"] <= CYCLES  # the first cycle only engages
    assert report["missed_cycles"] == 0
    for key in ("latency_ms", "cpu_ms", "wall_ms"):
        s = report[key]
        assert all(math.isfinite(s[q]) and s[q] > 0 for q in ("p50", "p99", "max")), key
        assert s["p50"] <= s["p99"] <= s["max"], key
    assert report["max_axis_distance_mm"] <= 0.01  # the loop is closed and keeps the constraint
    assert report["ee_moved_mm"] > 0
    json.dumps(report)  # --json


def test_the_report_shows_the_numbers(report):
    text = format_bridge_report(report)
    assert f"{CYCLES} cycles" in text
    for key in ("latency_ms", "cpu_ms"):
        for q in ("p50", "p99", "max"):
            assert f"{report[key][q]:.3f}" in text
    assert "latency" in text and "CPU" in text
    for word in ("p50", "p99", "max"):
        assert word in text


def test_the_cli_flag_runs_only_the_bridge_bench(capsys):
    assert main(["bench", "--bridge", "--cycles", "5", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["cycles"] == 5 and "rows" not in got
    with pytest.raises(InvalidInputError):
        run_bridge_bench(0)
