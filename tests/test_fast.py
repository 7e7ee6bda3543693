"""The fast paths give the readable solvers' numbers; the bench reports accuracy beside speed."""

from __future__ import annotations

import numpy as np
import pytest

import cjik
from cjik.bench import DT, format_report, run_bench, workload
from cjik.solvers.base import LazySolution


@pytest.fixture(scope="module")
def sequence():
    robot = cjik.load_robot("rosi_gen3")
    qs, twists, _, opening = workload(robot, 120)
    return robot, qs, twists, opening


@pytest.mark.parametrize("name", ["cj", "qp"])
@pytest.mark.parametrize("discrete", [True, False])
def test_fast_path_equals_readable_path(name, discrete, sequence, rng):
    robot, qs, twists, opening = sequence
    fast = cjik.make_solver(
        name, robot, cjik.InsertionConstraint(robot, opening=opening), discrete=discrete
    )
    slow = cjik.make_solver(
        name, robot, cjik.InsertionConstraint(robot, opening=opening), discrete=discrete, fast=False
    )
    assert fast._fast is not None and slow._fast is None
    used = 0
    for k in range(len(qs)):
        # the paper's sequence, and every 3rd step a larger command (bounds, fallbacks)
        twist = twists[k] * (40.0 if k % 3 == 0 else 1.0)
        a, b = fast.solve(qs[k], twist, DT), slow.solve(qs[k], twist, DT)
        used += isinstance(a, LazySolution)
        assert a.status is b.status
        assert np.allclose(a.qdot, b.qdot, rtol=1e-8, atol=1e-11)
        assert np.allclose(a.twist_error, b.twist_error, atol=1e-9)
        assert np.allclose(a.constraint_velocity, b.constraint_velocity, atol=1e-12)
        assert a.constraint_residual <= 1e-12 and b.constraint_residual <= 1e-12
        assert a.sigma_min == pytest.approx(b.sigma_min, rel=1e-7)
        assert a.rank == b.rank
        if discrete:
            assert a.discrete_residual == pytest.approx(b.discrete_residual, abs=1e-9, nan_ok=True)
    assert used > len(qs) // 2  # the fast path did the work


def test_fast_path_hands_bad_input_to_the_readable_path(robot):
    solver = cjik.make_solver("cj", robot, cjik.InsertionConstraint(robot))
    solver.solve(robot.q_home, np.zeros(6), DT)  # engage
    for q in (np.full(8, np.nan), np.r_[robot.q_home[:7], np.inf]):
        with pytest.raises(cjik.InvalidInputError, match="non-finite"):
            solver.solve(q, np.zeros(6), DT)
    with pytest.raises(cjik.InvalidInputError, match="twist"):
        solver.solve(robot.q_home, [np.nan] * 6, DT)


def test_bench_reports_accuracy_of_every_entry():
    report = run_bench(steps=12, batch=100)
    names = [r["name"] for r in report["rows"]]
    assert any(n.startswith("mink") for n in names) and "cj (velocity level)" in names
    for row in report["rows"]:
        assert row["failed_steps"] == 0, row["name"]
        assert row["constraint_residual"] <= 1e-9, row["name"]
        assert row["bound_violation"] <= 1e-9, row["name"]
        assert row["median_us"] > 0
    assert report["batch"]["per_configuration_us"] > 0
    assert "× faster than mink" in format_report(report)
