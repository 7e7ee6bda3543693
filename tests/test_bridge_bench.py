"""cjik.experiments.bridge_bench: the bridge's cycle part by part, its latency and the step
beside it, over loopback DDS.

A short run only; no timing bars (the machines are noisy): the numbers must be finite,
positive and ordered, the parts must add up to the cycle, and the report must show them.
"""

from __future__ import annotations

import json
import math

import pytest

from cjik.cli.main import main
from cjik.exceptions import InvalidInputError
from cjik.experiments.bridge_bench import (  # [ros] extra
    BRIDGE_PARTS,
    TELEOP_PARTS,
    format_bridge_report,
    run_bridge_bench,
)

CYCLES = 40


@pytest.fixture(scope="module")
def report():
    return run_bridge_bench(CYCLES, rates=(40.0, 500.0))


def _ordered(s):
    return all(math.isfinite(s[q]) and s[q] >= 0 for q in ("p50", "p99", "max")) and (
        s["p50"] <= s["p99"] <= s["max"]
    )


def test_a_short_run_gives_ordered_positive_finite_numbers(report):
    assert report["cycles"] == CYCLES and [r["rate_hz"] for r in report["rates"]] == [40, 500]
    for r in report["rates"]:
        assert CYCLES - 2 <= r["measured"] <= CYCLES  # the first cycle only engages
        assert r["missed_cycles"] == 0
        for key in ("latency_ms", "cpu_us", "wall_us", "step_us", "step_alone_us", "update_us"):
            assert _ordered(r[key]) and r[key]["p50"] > 0, key
        assert set(r["bridge_parts_us"]) == set(BRIDGE_PARTS)
        assert set(r["update_parts_us"]) == set(TELEOP_PARTS)
        assert all(_ordered(s) for s in r["bridge_parts_us"].values())
        assert all(_ordered(s) for s in r["update_parts_us"].values())
        # the parts are inside the cycle: their medians add up to no more than its p99
        assert sum(s["p50"] for s in r["bridge_parts_us"].values()) <= r["wall_us"]["p99"]
        assert r["bridge_parts_us"]["Teleop.update"]["p50"] > r["step_us"]["p50"] / 2
        assert r["ratios"]["cpu_p50"] == pytest.approx(r["cpu_us"]["p50"] / r["step_us"]["p50"])
        assert r["ratios"]["update_p50"] == pytest.approx(
            r["update_us"]["p50"] / r["step_alone_us"]["p50"]
        )
        assert r["max_axis_distance_mm"] <= 0.01  # the loop is closed and keeps the constraint
        assert r["ee_moved_mm"] > 0
    json.dumps(report)  # --json


def test_the_report_shows_the_numbers(report):
    text = format_bridge_report(report)
    assert f"{CYCLES} cycles per rate" in text
    for r in report["rates"]:
        assert f"| {r['rate_hz']:g} Hz |" in text
        assert f"{r['cpu_us']['p50']:.1f} ({r['ratios']['cpu_p50']:.1f}×)" in text
        for part in BRIDGE_PARTS:
            assert f"| bridge: {part} | {r['bridge_parts_us'][part]['p50']:.1f} |" in text
        for part in TELEOP_PARTS:
            assert f"| Teleop.update alone: {part} |" in text


def test_the_cli_flag_runs_only_the_bridge_bench(capsys):
    assert main(["bench", "--bridge", "--cycles", "5", "--rate", "100", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["cycles"] == 5 and "rows" not in got and got["rates"][0]["rate_hz"] == 100
    with pytest.raises(InvalidInputError):
        run_bridge_bench(0)
    with pytest.raises(InvalidInputError):
        run_bridge_bench(5, rates=(0.0,))
    assert main(["bench", "--bridge", "--rate", "-3"]) != 0
