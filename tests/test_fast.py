"""The fast paths give the readable solvers' numbers; the bench reports accuracy beside speed."""

from __future__ import annotations

import numpy as np
import pytest

import cjik
from cjik.experiments.bench import DT, format_report, run_bench, workload
from cjik.solvers import Status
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
        assert a.status is b.status and a.message == b.message
        assert a.active_bounds == b.active_bounds
        assert np.allclose(a.qdot, b.qdot, rtol=1e-8, atol=1e-11)
        assert np.allclose(a.twist_error, b.twist_error, atol=1e-9)
        assert np.allclose(a.constraint_velocity, b.constraint_velocity, atol=1e-12)
        assert a.constraint_residual == pytest.approx(b.constraint_residual, abs=1e-12)
        assert a.sigma_min == pytest.approx(b.sigma_min, rel=1e-7)
        assert a.rank == b.rank and a.conditions == b.conditions
        if discrete:  # the position-level promise, c(q + θ̇T) = g to 50 nm, when OK
            assert a.discrete_residual == pytest.approx(b.discrete_residual, abs=1e-9, nan_ok=True)
            if a.status in (Status.OK, Status.LIMITED):
                assert a.discrete_residual <= 5e-8
        elif a.status in (Status.OK, Status.LIMITED):  # velocity level: A θ̇ = −k c exactly
            assert a.constraint_residual <= 1e-12
    assert used > len(qs) // 2  # the fast path did the work


CASES = {  # constraint settings the fast paths cover (n = 6 + r), each a code path
    "xy": {},
    "yx": {"axes": ("y", "x")},  # position rows out of order
    "xz, forearm": {"body": "forearm_link", "axes": "xz"},  # not a prefix of F_r's axes
    "x+rz": {"axes": ("x", "rz")},  # a rotation row: log3 and J_log3 in the Newton step
    "y+rx, upper arm": {"body": "half_arm_2_link", "point": [0.0, 0.0, -0.1], "axes": ("y", "rx")},
    "custom H": {"H": [[1.0, 0.2, 0.0, 0.0, 0.05, 0.0], [0.0, 1.0, 0.1, -0.05, 0.0, 0.0]]},
    "rotated F_r, forearm": {
        "body": "forearm_link",
        "point": [0.0, -0.1, -0.1],
        "rotation": [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
    },
    "10-DOF, r = 4": {
        "robot": "rosi_gen3_10dof",
        "body": "half_arm_2_link",
        "point": [0.0, 0.0, -0.1],
        "axes": ("x", "y", "rx", "ry"),
    },
}


def _loop(robot, name, options, solver_options, rng, steps=40):
    """A kinematic loop driven by the readable solver, with random twists (some large)."""
    q = robot.q_home + rng.normal(size=robot.nv) * 0.1
    opening_c = cjik.InsertionConstraint(robot, **options)
    opening = opening_c.pose(q).translation + rng.normal(size=3) * 1e-3  # a small offset
    made = [
        cjik.make_solver(
            name,
            robot,
            cjik.InsertionConstraint(robot, **options, opening=opening),
            fast=fast,
            **solver_options,
        )
        for fast in (True, False)
    ]
    for k in range(steps):
        twist = rng.normal(size=6) * (0.3 if k % 7 == 0 else 0.03)
        yield q, twist, made
        q = q + made[1].solve(q, twist, DT).qdot * DT


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize(
    "name, solver_options",
    [
        ("cj", {}),
        ("cj", {"discrete": False}),
        ("qp", {}),
        ("qp", {"weights": [1.0, 2.0, 0.5, 0.3, 0.3, 1.0], "damping": 3e-10}),
        ("qp", {"damping": 0.0, "discrete": False}),
    ],
)
def test_fast_path_equals_readable_path_beyond_the_paper(case, name, solver_options, rng):
    """Other constraints, configurations, weights and damping: the same numbers."""
    options = dict(CASES[case])
    robot = cjik.load_robot(options.pop("robot", "rosi_gen3"))
    used = handed = 0
    for trial in range(3):
        for q, twist, (fast, slow) in _loop(robot, name, options, solver_options, rng):
            a, b = fast.solve(q, twist, DT), slow.solve(q, twist, DT)
            used += isinstance(a, LazySolution)
            assert a.status is b.status, (case, trial, a.message, b.message)
            assert np.allclose(a.qdot, b.qdot, rtol=1e-8, atol=1e-11)
            assert np.allclose(a.twist_error, b.twist_error, atol=1e-9)
            assert np.allclose(a.constraint_velocity, b.constraint_velocity, atol=1e-11)
            assert a.sigma_min == pytest.approx(b.sigma_min, rel=1e-7)
            assert a.rank == b.rank
            assert a.discrete_residual == pytest.approx(b.discrete_residual, abs=1e-9, nan_ok=True)
            assert a.bound_violation == pytest.approx(b.bound_violation)
            assert a.active_bounds == b.active_bounds and a.message == b.message
            if isinstance(a, LazySolution):  # a fast path answered: a clean step
                assert b.bound_violation == 0.0 and a.status is Status.OK and not b.active_bounds
            else:
                handed += b.status is not Status.OK
    assert used >= 20  # the fast path covered a good part of the 120 steps
    assert handed > 0  # ... and handed the steps on a bound to the readable path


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
        # velocity level: |A θ̇ + k c| [m/s]; discrete-time form: |c(q⁺) − g| ≤ discrete_tol [m]
        limit = 5e-8 if row["promise"] == "discrete" else 1e-9
        assert row["constraint_residual"] <= limit, row["name"]
        assert row["bound_violation"] <= 1e-9, row["name"]
        assert row["median_us"] > 0
    for row in report["rows"]:  # both passes timed every entry
        assert row["cold_median_us"] > 0 and np.isfinite(row["cold_x_mink"]), row["name"]
    assert report["cold_baseline"].startswith("mink") and report["block"] >= 1
    assert report["batch"]["per_configuration_us"] > 0
    text = format_report(report)
    assert "× faster than mink" in text and "cold median µs" in text
