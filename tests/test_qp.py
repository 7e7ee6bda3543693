"""The QP solver: agreement with the analytic law, exact bounds, every backend, statuses, misuse."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from conftest import assert_promise
from scipy.optimize import lsq_linear
from test_cj import mujoco_lateral_speed

import cjik
import cjik.solvers.qp as qp_module
from cjik.constraints.insertion import null_space
from cjik.limits import step_bounds
from cjik.solvers import QPSolver, Status
from cjik.solvers.backends import DEFAULT_BACKEND, KNOWN_BACKENDS

DT = 0.025
TWIST_SCALE = np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.2])  # [m/s, rad/s]
BACKENDS = cjik.available_backends()


def assert_within_bounds(
    robot: cjik.Robot, q: np.ndarray, qdot: np.ndarray, dt: float = DT
) -> None:
    """θ̇ inside the step bounds computed here from the robot, with no tolerance at all."""
    lower, upper = step_bounds(robot, q, dt)
    assert np.all(qdot <= upper) and np.all(qdot >= lower), (qdot, lower, upper)


def engage_displaced(c: cjik.InsertionConstraint, q: np.ndarray, offset: np.ndarray) -> None:
    """Engage at q with the opening's centre moved by ``offset`` (2,) across the link [m]."""
    oMr = c.pose(q)
    c.engage(q, opening=oMr.translation - oMr.rotation @ np.array([offset[0], offset[1], 0.0]))


def cond_Jr(robot: cjik.Robot, c: cjik.InsertionConstraint, q: np.ndarray) -> float:
    """cond(J_r) with J_r = J_e Z, Z an orthonormal basis of null(A): the singular values of
    the CJ solver's J_r = [J_e1 N_A, J_e2] (also J_e times an orthonormal basis of null(A))."""
    s = np.linalg.svd(robot.ee_jacobian(q) @ null_space(c.jacobian(q)), compute_uv=False)
    return float(s[0] / s[-1])


@dataclass
class Case:
    q: np.ndarray
    twist: np.ndarray
    offset: np.ndarray
    cj: cjik.Solution
    qp: cjik.Solution


@pytest.fixture(scope="module")
def inactive_cases() -> tuple[list[Case], int]:
    """500 random configurations; commands scaled so that the CJ output uses at most half of
    every bound; half of them with a displaced opening (drift target b ≠ 0). Kept: the
    configurations with cond(J_r) < 100, solved by "cj" and "qp" (default options)."""
    robot = cjik.load_robot("rosi_gen3")
    rng = np.random.default_rng(31)
    c = cjik.InsertionConstraint(robot)
    law = cjik.make_solver("cj", robot, c, on_limit="report")  # the unbounded law's speeds
    cj = cjik.make_solver("cj", robot, c)
    qp = cjik.make_solver("qp", robot, c, fast=False)  # DAQP on every step, no closed form
    cases, total = [], 500
    for i in range(total):
        q = robot.random_configuration(rng, margin=0.05)
        twist = rng.normal(size=6) * TWIST_SCALE
        offset = rng.normal(size=2) * 2e-4 if i % 2 else np.zeros(2)
        engage_displaced(c, q, offset)
        if cond_Jr(robot, c, q) >= 100.0:
            continue
        lower, upper = step_bounds(robot, q, DT)
        first = law.solve(q, twist, DT)
        use = float(np.max(np.maximum(first.qdot / upper, first.qdot / lower)))
        if use > 0.5:
            twist = twist * 0.5 / use
        cases.append(Case(q, twist, offset, cj.solve(q, twist, DT), qp.solve(q, twist, DT)))
    return cases, total


def test_qp_equals_cj_where_no_bound_is_active(inactive_cases, robot):
    """8 DOF, r = 2: with no bound active the QP's optimum is the analytic law's (eq. 18, 20)."""
    cases, total = inactive_cases
    assert total == 500 and len(cases) > 100  # about a third of random postures have cond < 100
    worst = 0.0
    for case in cases:
        assert case.cj.status is Status.OK, case.cj.message
        assert case.qp.status is Status.OK and case.qp.active_bounds == (), case.qp.message
        rel = np.linalg.norm(case.qp.qdot - case.cj.qdot) / np.linalg.norm(case.cj.qdot)
        worst = max(worst, rel)
        assert_promise(case.qp)
        assert_within_bounds(robot, case.q, case.qp.qdot)
    assert worst <= 1e-5


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_gives_the_same_speeds(backend, inactive_cases, robot):
    cases, _ = inactive_cases
    c = cjik.InsertionConstraint(robot)
    solver = cjik.make_solver("qp", robot, c, backend=backend, direct=False)
    for case in cases:
        engage_displaced(c, case.q, case.offset)
        sol = solver.solve(case.q, case.twist, DT)
        assert sol.status is Status.OK, sol.message
        ref = case.qp.qdot
        assert np.linalg.norm(sol.qdot - ref) <= 1e-5 * np.linalg.norm(ref)
        assert_promise(sol)
        assert_within_bounds(robot, case.q, sol.qdot)


def test_direct_daqp_equals_qpsolvers_daqp(robot, rng):
    """The lean path (warm-started daqp.Model) gives the qpsolvers path's θ̇, bounds or not."""
    c = cjik.InsertionConstraint(robot)
    direct = cjik.make_solver("qp", robot, c)
    generic = cjik.make_solver("qp", robot, c, backend="daqp", direct=False)
    assert direct.direct and not generic.direct
    limited = 0
    for i in range(200):
        q = robot.random_configuration(rng, margin=0.02)
        twist = rng.normal(size=6) * TWIST_SCALE * (0.2 if i % 2 else 5.0)
        engage_displaced(c, q, rng.normal(size=2) * 2e-4)
        a, b = direct.solve(q, twist, DT), generic.solve(q, twist, DT)
        assert a.status is b.status and a.active_bounds == b.active_bounds
        assert np.max(np.abs(a.qdot - b.qdot)) <= 1e-10 * max(1.0, np.max(np.abs(b.qdot)))
        assert_within_bounds(robot, q, a.qdot)
        limited += a.status is Status.LIMITED
    assert limited > 80


@pytest.mark.parametrize("backend", BACKENDS)
def test_bounds_active_constraint_kept_cj_exceeds_clip_breaks(backend, robot, rng):
    """Large commands: QP on its bounds with the equality exact; CJ leaves the bounds; clipping
    CJ joint by joint breaks the constraint (DESIGN trap 5)."""
    n, worst_qp, clip_residuals, cj_exceeds = 40, 0.0, [], 0
    for i in range(n):
        q = robot.random_configuration(rng, margin=0.05)
        twist = rng.normal(size=6) * TWIST_SCALE * 10.0
        drift = 0.0 if i % 2 else 10.0  # drift_gain 0: A θ̇ = 0, checked against MuJoCo
        c = cjik.InsertionConstraint(robot)
        engage_displaced(c, q, np.zeros(2) if i % 2 else rng.normal(size=2) * 2e-4)
        qp = cjik.make_solver("qp", robot, c, backend=backend, direct=False, drift_gain=drift)
        sol = qp.solve(q, twist, DT)
        lower, upper = step_bounds(robot, q, DT)
        # on a bound; near a singularity of J_r it says both (SINGULAR first)
        assert Status.LIMITED in sol.conditions and sol.active_bounds, sol.message
        assert sol.status in (Status.LIMITED, Status.SINGULAR), sol.message
        for name in sol.active_bounds:
            j = robot.joint_index(name)
            gap = min(abs(sol.qdot[j] - upper[j]), abs(sol.qdot[j] - lower[j]))
            assert gap <= 1e-9 * max(
                1.0, abs(lower[j]), abs(upper[j])
            )  # as cjik.limits.active_bounds
        assert_within_bounds(robot, q, sol.qdot)
        assert sol.bound_violation == 0.0
        if drift == 0.0:  # the velocity level (k = 0): A θ̇ = 0, checked against MuJoCo
            residual = np.max(np.abs(c.jacobian(q) @ sol.qdot - sol.constraint_target))
            assert residual <= 1e-9 and sol.constraint_residual <= 1e-9
            lateral = np.max(np.abs(mujoco_lateral_speed(robot, c, q, sol.qdot)))
            assert lateral <= 1e-9
            worst_qp = max(worst_qp, residual)
        else:  # the discrete-time form: c(q + θ̇T) = g, checked here by Pinocchio
            goal = (1.0 - min(drift * DT, 1.0)) * c.error(q)
            assert np.max(np.abs(c.error(q + sol.qdot * DT) - goal)) <= 5e-8
            assert_promise(sol)
        assert np.linalg.norm(sol.twist_error) > 1e-3 * np.linalg.norm(twist)  # tracking traded

        report = cjik.make_solver("cj", robot, c, drift_gain=drift, on_limit="report").solve(
            q, twist, DT
        )
        if report.status is not Status.SINGULAR:  # J_r regular: the exact law leaves the bounds
            assert report.status is Status.LIMITS_EXCEEDED and report.bound_violation > 0.0
            cj_exceeds += 1
        clipped = cjik.make_solver("cj", robot, c, drift_gain=drift, on_limit="clip").solve(
            q, twist, DT
        )
        assert_within_bounds(robot, q, clipped.qdot)
        assert clipped.status is Status.CONSTRAINT_VIOLATED, clipped.message
        clip_residuals.append(clipped.constraint_residual)
        if drift == 0.0:
            assert np.max(np.abs(mujoco_lateral_speed(robot, c, q, clipped.qdot))) > 1e-6
    assert worst_qp <= 1e-9 and cj_exceeds > n // 2
    assert min(clip_residuals) > 1e-6 and np.median(clip_residuals) > 1e-3  # m/s at F_r


def test_range_end_and_flipper_bound(robot):
    """joint_2 at its upper end may only go back; the flipper near α = 0 barely moves (eq. 5)."""
    c = cjik.InsertionConstraint(robot)
    qp = cjik.make_solver("qp", robot, c)
    i2 = robot.joint_index("joint_2")
    q = robot.q_home.copy()
    q[i2] = robot.position_limits[1][i2]
    push = robot.ee_jacobian(q)[:, i2] * 0.5  # the twist joint_2 alone would make at 0.5 rad/s
    sol = qp.solve(q, push, DT)
    assert sol.status is Status.LIMITED and "joint_2" in sol.active_bounds
    assert sol.qdot[i2] <= 0.0 and q[i2] + sol.qdot[i2] * DT <= robot.position_limits[1][i2]
    assert_promise(sol)
    assert_within_bounds(robot, q, sol.qdot)

    f, lf, rate = robot.flipper_index, robot.flipper.length, np.radians(45.0)
    alpha = np.radians(5.0)
    q = robot.q_home.copy()
    q[f] = lf * np.cos(alpha)
    c.reset()
    sol = qp.solve(q, [0.0, 0.0, -0.5, 0.0, 0.0, 0.0], DT)  # far faster than the arm can
    # up (α shrinks) / down (α grows) at 45 °/s over the step: l_f (cos(α ∓ α̇T) − cos α) / T
    up = lf * (np.cos(alpha - rate * DT) - np.cos(alpha)) / DT
    down = lf * (np.cos(alpha + rate * DT) - np.cos(alpha)) / DT
    assert "flipper_height" in sol.active_bounds
    assert sol.qdot[f] == pytest.approx(up if sol.qdot[f] > 0 else down, rel=1e-12)
    alpha_next = np.arccos((q[f] + sol.qdot[f] * DT) / lf)
    assert abs(alpha_next - alpha) / DT == pytest.approx(rate, rel=1e-9)  # 45 °/s over the step
    assert_within_bounds(robot, q, sol.qdot)

    q[f] = lf  # α = 0: the flippers can leave it (no absorbing state), only downwards
    c.reset()
    lower, upper = step_bounds(robot, q, DT)
    assert upper[f] == 0.0 and lower[f] == pytest.approx(lf * (np.cos(rate * DT) - 1.0) / DT)
    for _ in range(20):  # a command whose exact solution lowers the chassis (ḣ < 0 here)
        sol = qp.solve(q, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], DT)
        assert_within_bounds(robot, q, sol.qdot)
        assert_promise(sol)
        q = q + sol.qdot * DT
    assert q[f] < lf - 1e-3  # it left α = 0 (the instantaneous bound l_f sin α α̇_max froze it)
    alpha = np.arccos(q[f] / lf)
    assert 0.0 < alpha <= 20 * rate * DT + 1e-12


def test_weights_trade_tracking_between_axes(robot):
    """On a bound, heavier rotation weights buy rotation tracking with position tracking."""
    c = cjik.InsertionConstraint(robot)
    twist = np.array([0.12, -0.08, 0.06, 0.2, -0.3, 0.4])  # CJ leaves the bounds by ~1 rad/s
    plain = cjik.make_solver("qp", robot, c).solve(robot.q_home, twist, DT)
    rot = cjik.make_solver("qp", robot, c, weights=[1, 1, 1, 100, 100, 100]).solve(
        robot.q_home, twist, DT
    )
    assert plain.status is Status.LIMITED and rot.status is Status.LIMITED
    assert np.linalg.norm(rot.twist_error[3:]) < 0.02 * np.linalg.norm(plain.twist_error[3:])
    assert np.linalg.norm(rot.twist_error[:3]) > np.linalg.norm(plain.twist_error[:3])
    for sol in (plain, rot):
        assert_promise(sol)
        assert_within_bounds(robot, robot.q_home, sol.qdot)


def test_zero_twist_gives_zero_speed_and_timings(robot):
    c = cjik.InsertionConstraint(robot)
    sol = cjik.make_solver("qp", robot, c).solve(robot.q_home, np.zeros(6), DT)
    assert sol.ok and np.allclose(sol.qdot, 0.0, atol=1e-14) and sol.active_bounds == ()
    assert {"kinematics", "build", "solve"} <= set(sol.timings) and sol.solve_time > 0.0
    assert sol.rank == 6 and sol.sigma_min > 0.0  # of J_r (6×6), as the analytic law's
    assert sol.constraint_rank == 2 and sol.constraint_sigma_min > 0.0  # of A


def test_drift_feedback_decays(robot):
    """Opening displaced from F_r, ū = 0: the QP closes the offset as e^(−k t), like CJ."""
    k, dt = 4.0, 0.001
    c = cjik.InsertionConstraint(robot)
    q = robot.q_home.copy()
    c0 = np.array([0.002, -0.001])
    engage_displaced(c, q, c0)
    solver = cjik.make_solver("qp", robot, c, drift_gain=k)
    for _ in range(500):
        sol = solver.solve(q, np.zeros(6), dt)
        assert_within_bounds(robot, q, sol.qdot, dt)
        q = q + sol.qdot * dt
    assert np.linalg.norm(c.error(q)) == pytest.approx(
        np.linalg.norm(c0) * np.exp(-k * 0.5), rel=0.01
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_unreachable_correction_is_the_best_the_bounds_allow(backend, robot, rng):
    """A 5 cm offset with k = 200 asks 10 m/s across the link: bounds and equality conflict.
    The QP reduces the opening error as far as the bounds allow (never increases it), says
    so, and stays inside the bounds."""
    c = cjik.InsertionConstraint(robot)
    solver = cjik.make_solver(
        "qp", robot, c, backend=backend, direct=backend == "daqp", drift_gain=200.0
    )
    for _ in range(5):
        q = robot.random_configuration(rng, margin=0.05)
        engage_displaced(c, q, [0.05, 0.0])
        sol = solver.solve(q, rng.normal(size=6) * TWIST_SCALE, DT)
        assert sol.status is Status.CORRECTION_LIMITED, sol.message
        assert "predicted |c(q⁺)|" in sol.message
        assert_within_bounds(robot, q, sol.qdot)
        before, after = np.linalg.norm(c.error(q)), np.linalg.norm(c.error(q + sol.qdot * DT))
        assert after == pytest.approx(sol.predicted_error, abs=1e-12)
        assert after < before - 1e-3  # millimetres closed in one step, not nothing
        # the best inside the bounds: the bounded least squares of an independent solver
        lower, upper = step_bounds(robot, q, DT)
        J_c, goal = c.error_jacobian(q), (1.0 - min(200.0 * DT, 1.0)) * c.error(q)
        best = lsq_linear(J_c * DT, goal - c.error(q), bounds=(lower, upper), tol=1e-12)
        assert after <= np.linalg.norm(c.error(q + best.x * DT)) + 1e-4
    # the same solver recovers at the next feasible step (no stale warm start)
    engage_displaced(c, q, np.zeros(2))
    sol = solver.solve(q, np.zeros(6), DT)
    assert sol.ok and np.allclose(sol.qdot, 0.0, atol=1e-12)


@pytest.mark.parametrize("direct", [True, False])
def test_singular_A_gives_safe_zero(direct, robot):
    c = cjik.InsertionConstraint(robot, "shoulder_link", [0.0, 0.0, 0.0], axes="xyz")
    q = np.zeros(robot.nv)
    q[0] = 0.15
    sol = cjik.make_solver("qp", robot, c, direct=direct).solve(q, [0.01, 0, 0, 0, 0, 0], DT)
    assert sol.status is Status.SINGULAR and np.all(sol.qdot == 0.0)
    assert "singular" in sol.message and sol.rank < 3


@pytest.mark.parametrize(
    "backend, settings",
    [("daqp", {"iter_limit": 1}), ("osqp", {"max_iter": 1}), ("proxqp", {"max_iter": 1})],
)
def test_backend_failure_gives_zero(backend, settings, robot, monkeypatch):
    """A failed backend: the bounded least squares finds the problem feasible and DAQP at
    cjik's settings solves it; if nothing can, the status is FAILED with a safe zero."""
    c = cjik.InsertionConstraint(robot)  # (velocity level: one QP per step)
    solver = cjik.make_solver("qp", robot, c, backend=backend, settings=settings, discrete=False)
    twist = [0.5, -0.2, 0.1, 0.0, 0.3, 0.0]
    rescued = solver.solve(robot.q_home, twist, DT)
    assert rescued.status in (Status.OK, Status.LIMITED), rescued.message
    assert "solved by daqp" in rescued.message
    assert_within_bounds(robot, robot.q_home, rescued.qdot)
    monkeypatch.setattr(qp_module, "bounded_least_squares", lambda *a: None)
    c.reset()
    sol = solver.solve(robot.q_home, twist, DT)
    assert sol.status is Status.FAILED and np.all(sol.qdot == 0.0), sol.message
    assert backend in sol.message


@pytest.mark.parametrize("backend", ["proxqp", "osqp"])
def test_loose_backend_result_is_corrected(backend, robot, rng):
    """At eps_abs 1e-5 ProxQP/OSQP leave bound excess and equality residuals well above 1e-9;
    the solver clips and restores the equality, and never returns speeds beyond the bounds."""
    c = cjik.InsertionConstraint(robot)
    solver = cjik.make_solver("qp", robot, c, backend=backend, settings={"eps_abs": 1e-5})
    corrected = 0
    for _ in range(20):
        q = robot.random_configuration(rng, margin=0.05)
        c.reset()
        sol = solver.solve(q, rng.normal(size=6) * TWIST_SCALE * 5.0, DT)
        # the loose optimum moves between the iterates of the discrete-time form, which may
        # then stop short of 50 nm: it says so and never lets the opening error grow
        assert sol.status in (
            Status.LIMITED,
            Status.OK,
            Status.SINGULAR,
            Status.CORRECTION_LIMITED,
        ), sol.message
        if sol.status is Status.CORRECTION_LIMITED:
            assert sol.predicted_error <= 5e-8 / 0.25 + 1e-15
        else:
            assert_promise(sol)
        assert sol.bound_violation == 0.0
        assert_within_bounds(robot, q, sol.qdot)
        corrected += "corrected" in sol.message
    assert corrected >= 10


def test_available_backends():
    names = cjik.available_backends()
    assert names[0] == DEFAULT_BACKEND == "daqp"
    for name in ("daqp", "quadprog", "proxqp", "osqp"):  # all are dependencies of cjik
        assert name in names
    known = [n for n in names if n in KNOWN_BACKENDS]
    assert known == [n for n in KNOWN_BACKENDS if n in names]  # tuned ones first, in order
    assert names[: len(known)] == tuple(known)


def test_registry_and_options(robot, constraint):
    assert "qp" in cjik.available_solvers()
    solver = cjik.make_solver("qp", robot, constraint, backend="osqp", weights=[2, 2, 2, 1, 1, 1])
    assert isinstance(solver, QPSolver) and solver.backend == "osqp" and not solver.direct
    assert solver.settings["eps_abs"] == KNOWN_BACKENDS["osqp"].settings["eps_abs"]
    assert (
        cjik.make_solver(
            "qp", robot, constraint, settings={"eps_abs": 1e-8}, backend="osqp"
        ).settings["eps_abs"]
        == 1e-8
    )


@pytest.mark.parametrize(
    "options, error, match",
    [
        (
            {"backend": "no_such_qp"},
            cjik.BackendNotFound,
            r"unknown QP backend 'no_such_qp'.*daqp.*pip install",
        ),
        ({"backend": 3}, cjik.BackendNotFound, "unknown QP backend 3"),
        ({"weights": [1, 1, 1, 1, 1]}, cjik.InvalidInputError, r"weights must have shape \(6,\)"),
        ({"weights": [1, 1, 1, 1, 1, -1]}, cjik.InvalidInputError, "weights must be > 0"),
        ({"weights": [1, 1, 1, 1, 1, np.nan]}, cjik.InvalidInputError, "weights has non-finite"),
        ({"damping": -1e-3}, cjik.InvalidInputError, "damping must be finite and >= 0"),
        ({"settings": [1, 2]}, cjik.InvalidInputError, "settings must be a mapping"),
        ({"settings": {"no_such_setting": 1}}, cjik.InvalidInputError, "unknown DAQP settings"),
        (
            {"backend": "osqp", "settings": {"no_such_setting": 1}},
            cjik.InvalidInputError,
            "'osqp' rejects the settings",
        ),
        ({"drift_gain": -1.0}, cjik.InvalidInputError, "drift_gain"),
        ({"no_such_option": 1}, cjik.InvalidInputError, "solver 'qp'.*no_such_option"),
    ],
)
def test_misuse_raises_cjik_errors(options, error, match, robot, constraint):
    with pytest.raises(error, match=match):
        cjik.make_solver("qp", robot, constraint, **options)


@pytest.mark.parametrize(
    "q, twist, dt, match",
    [
        (np.full(8, np.nan), np.zeros(6), DT, "q has non-finite"),
        (np.zeros(7), np.zeros(6), DT, r"q must have shape \(8,\)"),
        (None, [0, 0, np.inf, 0, 0, 0], DT, "twist has non-finite"),
        (None, np.zeros(5), DT, r"twist must have shape \(6,\)"),
        (None, np.zeros(6), 0.0, "dt must be"),
    ],
)
def test_bad_input_raises(q, twist, dt, match, robot, constraint):
    solver = cjik.make_solver("qp", robot, constraint)
    with pytest.raises(cjik.InvalidInputError, match=match):
        solver.solve(robot.q_home if q is None else q, twist, dt)


def test_unknown_solver_lists_qp(robot, constraint):
    with pytest.raises(cjik.SolverNotFound, match="unknown solver 'qpp'.*qp"):
        cjik.make_solver("qpp", robot, constraint)


# -- acceleration bounds (the previous step's speeds: solve(..., previous=)) ----------------------
def _kortex_case(rng, robot, speed):
    """A posture near home, an opening a little off the axis, and a previous command of
    about ``speed`` × v_max that kept the link in the opening (A θ̇⁻ = 0), inside the speed
    and range bounds at q (where they are not, they win over the acceleration bound)."""
    q = robot.q_home + rng.normal(size=robot.nv) * np.where(
        np.arange(robot.nv) == robot.flipper_index, 0.01, 0.1
    )
    lo, hi = robot.position_limits
    q = np.clip(q, lo + 0.05, hi - 0.05)
    c = cjik.InsertionConstraint(robot)
    engage_displaced(c, q, rng.normal(size=2) * 2e-5)
    previous = rng.uniform(-1, 1, robot.nv) * robot.velocity_limits * speed
    A = c.jacobian(q)
    previous -= np.linalg.lstsq(A, A @ previous, rcond=None)[0]
    return q, c, np.clip(previous, *step_bounds(robot, q, DT))  # (a speed it could have)


@pytest.mark.parametrize("name", ["qp", "cj"])
def test_steps_keep_the_acceleration_bounds(name, rng):
    """With the ros2_kortex profile and a previous speed, θ̇ is inside [θ̇⁻ − aT, θ̇⁻ + aT] ∩
    the speed and range bounds — zero outside them on most steps — the opening is never
    worse than standing on (promise met where the bounds allow it); without a previous speed
    the acceleration part is absent; with the "urdf" profile previous changes nothing."""
    kortex = cjik.load_robot("rosi_gen3", limits="ros2_kortex")
    urdf = cjik.load_robot("rosi_gen3")
    a, v = kortex.acceleration_limits, kortex.velocity_limits
    moving = promised = 0
    for _ in range(60):
        q, c, previous = _kortex_case(rng, kortex, rng.choice([0.1, 0.5, 1.0]))
        solver = cjik.make_solver(name, kortex, c, fast=False)
        twist = rng.normal(size=6) * TWIST_SCALE * rng.choice([0.3, 3.0])
        sol = solver.solve(q, twist, DT, previous=previous)
        lower, upper = step_bounds(kortex, q, DT, previous)
        assert np.all(sol.qdot <= upper + 1e-15) and np.all(sol.qdot >= lower - 1e-15)
        assert np.all(np.abs(sol.qdot - previous) <= a * DT * (1 + 1e-12) + 1e-15)
        assert np.all(np.abs(sol.qdot) <= v * (1 + 1e-12))
        assert sol.bound_violation <= 1e-15 and sol.status is not Status.LIMITS_EXCEEDED
        moving += not (np.all(lower <= 0) and np.all(upper >= 0))
        if sol.status in (Status.OK, Status.LIMITED):
            assert_promise(sol)
            promised += 1
        free = solver.solve(q, twist, DT)  # no previous speed: the bounds of before
        lo0, hi0 = step_bounds(kortex, q, DT)
        assert np.all(free.qdot <= hi0 + 1e-15) and np.all(free.qdot >= lo0 - 1e-15)
        plain = cjik.make_solver(name, urdf, cjik.InsertionConstraint(urdf, opening=c.opening))
        plain.constraint.engage(q, opening=c.opening)
        assert np.array_equal(
            plain.solve(q, twist, DT, previous=previous).qdot, plain.solve(q, twist, DT).qdot
        )
    assert moving >= 40 and promised >= 40, (moving, promised)


@pytest.mark.parametrize("name", ["qp", "cj"])
def test_bad_previous_speeds_are_refused(name, robot, constraint):
    solver = cjik.make_solver(name, robot, constraint)
    solver.solve(robot.q_home, np.zeros(6), DT)
    for bad, match in (
        (np.zeros(7), r"previous must have shape \(8,\)"),
        (np.full(8, np.nan), "previous has non-finite entries"),
        (["a"] * 8, "previous must be numeric"),
    ):
        with pytest.raises(cjik.InvalidInputError, match=match):
            solver.solve(robot.q_home, np.zeros(6), DT, previous=bad)
        with pytest.raises(cjik.InvalidInputError, match=match):
            step_bounds(robot, robot.q_home, DT, bad)
    sol = solver.solve(robot.q_home, np.zeros(6), DT, previous=None)
    assert np.array_equal(sol.qdot, solver.solve(robot.q_home, np.zeros(6), DT).qdot)
