"""One answer on every machine: the QP's step is unique and continuous on the redundant
10-DOF platform, the same step gives the same θ̇ whatever came before, the compiled step and
the readable path agree, and no input gives a NaN or a foreign exception."""

from __future__ import annotations

import numpy as np
import pytest

import cjik
from cjik.exceptions import InvalidInputError
from cjik.limits import step_bounds
from cjik.solvers import kernel

DT = 0.025


def test_kernel_and_readable_agree_on_random_redundant_steps():
    """The differential check (cjik.experiments.differential) on the 10-DOF platform, r = 2:
    postures near range ends, twists from 1e-6 to saturating, dt from 1/100 to 1/10 s."""
    if not kernel.available():
        pytest.skip(kernel.status())
    from cjik.experiments.differential import check

    report = check("rosi_gen3_10dof", "qp", steps=1500, seed=3)
    assert report.qdot_differs == 0 and report.worst_qdot <= 1e-9, report
    assert report.status_differs == 0 and report.active_differs == 0, report
    assert report.beyond_bound_kernel == 0 and report.beyond_bound_readable == 0, report
    assert report.not_repeatable == 0, report
    assert report.kernel_answered >= 50  # (the kernel's own closed form is exercised)
    assert report.statuses["limited"] >= 500 and report.statuses["ok"] >= 50, report.statuses


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("robot_name", ["rosi_gen3", "rosi_gen3_10dof"])
def test_the_same_step_gives_the_same_speeds_whatever_came_before(robot_name, fast, rng):
    robot = cjik.load_robot(robot_name)
    c = cjik.InsertionConstraint(robot)
    c.engage(robot.q_home)
    solver = cjik.make_solver("qp", robot, c, fast=fast)
    q = robot.q_home + rng.normal(size=robot.nv) * 0.05
    twist = np.array([0.3, -0.2, 0.1, 0.2, 0.1, -0.3])  # saturating: bounds active
    first = solver.solve(q, twist, DT).qdot.copy()
    for _ in range(25):  # other steps in between: other active sets
        solver.solve(q + rng.normal(size=robot.nv) * 0.05, rng.normal(size=6) * 0.3, DT)
    again = solver.solve(q, twist, DT)
    assert again.active_bounds
    assert np.array_equal(first, again.qdot)


def _independent_redundant_qp(robot, c, q, twist, dt, solver):
    """The QP's problem built here from its statement (cjik.solvers.qp), solved by quadprog
    (a Goldfarb-Idnani dual active set: another algorithm than DAQP's and the kernel's)."""
    qpsolvers = pytest.importorskip("qpsolvers")
    J, A = robot.ee_jacobian(q), c.jacobian(q)
    b = -solver.drift_gain * c.error(q)
    _, s, Vt = np.linalg.svd(A)
    Z = Vt[len(s) :].T
    _, sj, Vbt = np.linalg.svd(J @ Z)
    N = Z @ Vbt[6:].T  # J N = 0, A N = 0
    mu = solver.self_motion_weight * sj[0] ** 2
    M = np.vstack([J, A])
    P = M.T @ M + solver.damping * np.eye(robot.nv) + mu * N @ N.T
    f = -(M.T @ np.concatenate([twist, b]))
    lower, upper = step_bounds(robot, q, dt)
    x = qpsolvers.solve_qp(P, f, None, None, A, b, lower, upper, solver="quadprog")
    return x, P, f, (lower, upper), A


def test_bounded_redundant_steps_are_the_stated_rules_optimum(rng):
    """Saturating commands on the 10-DOF platform (velocity level): θ̇ equals an independent
    solution of the self-motion rule's QP, its objective is not beaten, and it is inside the
    bounds with the equality held."""
    robot = cjik.load_robot("rosi_gen3_10dof")
    checked = 0
    for _ in range(40):
        q = robot.q_home + rng.normal(size=robot.nv) * 0.1
        c = cjik.InsertionConstraint(robot)
        c.engage(q)
        solver = cjik.make_solver("qp", robot, c, discrete=False)
        solver.solve(q, np.zeros(6), DT)
        twist = rng.normal(size=6) * rng.uniform(0.1, 1.0)
        sol = solver.solve(q, twist, DT)
        if not sol.active_bounds or sol.status is not cjik.Status.LIMITED:
            continue
        x, P, f, (lower, upper), A = _independent_redundant_qp(robot, c, q, twist, DT, solver)
        assert x is not None
        ours, theirs = (0.5 * v @ P @ v + f @ v for v in (sol.qdot, x))
        assert np.max(np.abs(sol.qdot - x)) <= 1e-9, sol.qdot - x
        assert ours <= theirs + 1e-12 * max(1.0, abs(theirs))
        # KKT: the gradient Pθ̇ + f is Aᵀ's on the free speeds, and pushes against the bound
        # on the fixed ones (multipliers of the right sign)
        v = sol.qdot
        g = P @ v + f
        at_lo, at_hi = np.isclose(v, lower, atol=1e-12), np.isclose(v, upper, atol=1e-12)
        free = ~(at_lo | at_hi)
        nu = np.linalg.lstsq(A[:, free].T, -g[free], rcond=None)[0]
        z = g + A.T @ nu
        tol = 1e-9 * max(1.0, float(np.max(np.abs(g))))
        assert np.max(np.abs(z[free])) <= tol
        assert np.all(z[at_lo] >= -tol) and np.all(z[at_hi] <= tol)
        assert np.all(sol.qdot >= lower) and np.all(sol.qdot <= upper)
        checked += 1
    assert checked >= 15


def _smooth_loop(robot_name: str, speed: float, swing: float, steps: int = 400) -> float:
    """The largest step-to-step change of θ̇ over a kinematic closed loop of a smooth command
    (a circle in the y–z plane at ``speed`` [m/s] with a swing about x of ``swing`` [rad/s]),
    from home."""
    robot = cjik.load_robot(robot_name)
    c = cjik.InsertionConstraint(robot)
    q = robot.q_home.copy()
    c.engage(q)
    solver = cjik.make_solver("qp", robot, c)
    previous, worst = None, 0.0
    for k in range(steps):
        w = 2 * np.pi * k * DT / 8.0
        twist = np.array([0, speed * np.cos(w), speed * np.sin(w), swing * np.sin(w), 0, 0])
        qdot = solver.solve(q, twist, DT).qdot
        if previous is not None:
            worst = max(worst, float(np.max(np.abs(qdot - previous))))
        previous = qdot
        q = q + qdot * DT
    return worst


@pytest.mark.parametrize(
    "speed, swing",
    [(0.01, 0.02), (0.03, 0.05)],  # no bound reached; bounds and a near-singular stretch
)
def test_redundant_platform_moves_as_smoothly_as_the_shipped_robot(speed, swing):
    """The self-motions follow the command: no jumps beyond twice the 8-DOF robot's (measured:
    0.0160 against 0.0162 rad/s, and 1.394 against 1.394 where both meet bounds)."""
    eight = _smooth_loop("rosi_gen3", speed, swing)
    ten = _smooth_loop("rosi_gen3_10dof", speed, swing)
    assert ten <= 2.0 * eight, (ten, eight)


@pytest.mark.parametrize("name", ["cj", "qp"])
@pytest.mark.parametrize("discrete", [True, False])
@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize(
    "twist, dt, match",
    [
        (np.full(6, 1e300), DT, "twist"),
        (np.r_[1e7, np.zeros(5)], DT, "twist"),
        (np.zeros(6), "0.025", "dt"),
        (np.zeros(6), True, "dt"),
        (np.zeros(6), np.True_, "dt"),
        (np.zeros(6), 1e-300, "dt"),
        (np.zeros(6), 1e300, "dt"),
        (np.zeros(6), 0.025 + 0j, "dt"),
        (["0", "0", "0", "0", "0", "0"], DT, "twist"),
        ([True] * 6, DT, "twist"),
        (np.zeros(6, dtype=complex), DT, "twist"),
    ],
)
def test_inputs_that_are_no_physical_command_are_refused(
    name, discrete, fast, twist, dt, match, robot, constraint
):
    solver = cjik.make_solver(name, robot, constraint, discrete=discrete, fast=fast)
    solver.solve(robot.q_home, np.zeros(6), DT)  # (engaged: the kernel's own call is tried)
    with pytest.raises(InvalidInputError, match=match):
        solver.solve(robot.q_home, twist, dt)


@pytest.mark.parametrize(
    "robot_name, solver", [("rosi_gen3", "qp"), ("rosi_gen3", "cj"), ("rosi_gen3_10dof", "cj")]
)
def test_kernel_and_readable_agree_with_acceleration_bounds(robot_name, solver):
    """The differential check with the ros2_kortex profile and a previous speed on every step
    (one that held the constraint, up to the speed limits): zero outside the bounds on most
    steps; the kernel and the readable path agree wherever the kernel answers."""
    if not kernel.available():
        pytest.skip(kernel.status())
    from cjik.experiments.differential import check

    report = check(robot_name, solver, steps=600, seed=5, limits="ros2_kortex")
    assert report.accelerating >= 400, report
    assert report.qdot_differs == 0 and report.worst_qdot <= 1e-9, report
    assert report.status_differs == 0 and report.active_differs == 0, report
    assert report.not_repeatable == 0, report
    # (openings up to 3 mm off the axis: most steps cannot meet the drift correction inside
    # [θ̇⁻ − aT, θ̇⁻ + aT], and the kernel hands those, relaxed, to the readable path)
    assert report.kernel_answered >= 30, report


def _accelerating_loop(robot_name: str, speed: float, swing: float, steps: int = 400):
    """_smooth_loop with the ros2_kortex profile and the previous command passed on:
    (largest change of θ̇ between steps / (a_max T), largest |θ̇| of an arm joint, largest
    axis distance [m])."""
    robot = cjik.load_robot(robot_name, limits="ros2_kortex")
    c = cjik.InsertionConstraint(robot)
    q = robot.q_home.copy()
    c.engage(q)
    solver = cjik.make_solver("qp", robot, c)
    a, arm = robot.acceleration_limits, [robot.joint_index(f"joint_{k}") for k in range(1, 8)]
    previous, change, fastest, distance = np.zeros(robot.nv), 0.0, 0.0, 0.0
    for k in range(steps):
        w = 2 * np.pi * k * DT / 8.0
        twist = np.array([0, speed * np.cos(w), speed * np.sin(w), swing * np.sin(w), 0, 0])
        qdot = solver.solve(q, twist, DT, previous=previous).qdot
        change = max(change, float(np.max(np.abs(qdot - previous) / (a * DT))))
        fastest = max(fastest, float(np.max(np.abs(qdot[arm]))))
        previous, q = qdot, q + qdot * DT
        distance = max(distance, c.axis_distance(q))
    return change, fastest, distance


@pytest.mark.parametrize("robot_name", ["rosi_gen3", "rosi_gen3_10dof"])
@pytest.mark.parametrize("speed, swing", [(0.03, 0.05), (0.1, 0.3)])
def test_with_acceleration_bounds_no_step_jumps(robot_name, speed, swing):
    """The loops where consecutive steps jumped by up to 2.4 rad/s (the "urdf" profile): with
    the ros2_kortex profile no change exceeds a_max T, no arm joint 0.8727 rad/s, and the
    opening stays held (measured: 0.2 µm at most)."""
    change, fastest, distance = _accelerating_loop(robot_name, speed, swing)
    assert change <= 1.0 + 1e-9 and fastest <= 0.8727 * (1 + 1e-12)
    assert distance <= 1e-6, distance
