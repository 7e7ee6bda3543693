"""The compiled step kernel gives the readable path's numbers; it hands back what it cannot
certify; it is kept in step with its solver; without it, the readable path runs."""

from __future__ import annotations

import pickle
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

import cjik
from cjik.experiments.bench import DT, format_report, run_bench, workload
from cjik.limits import HeightReading, step_bounds
from cjik.solvers import Status, kernel
from cjik.solvers.kernel import KernelSolution

pytestmark = pytest.mark.skipif(not kernel.available(), reason=kernel.status())


#: θ̇ of the kernel and of the readable path agree to ROUNDOFF · ε · cond(J_r) · max(1, ‖θ̇‖):
#: both solve the same problem by backward-stable factorisations (the readable QP made exact
#: on DAQP's active set by the null-space method), so their difference is round-off amplified
#: by J_r's condition (measured: at most 42 ε cond(J_r) ‖θ̇‖ over the cases below)
ROUNDOFF = 100.0


def _qdot_tol(a, b) -> float:
    """The θ̇ tolerance of a step from its conditioning (a handed-back step is the readable
    path's own answer, computed the same way: equal to round-off)."""
    scale = max(1.0, float(np.linalg.norm(b.qdot)))
    if not isinstance(a, KernelSolution):
        return 4 * np.finfo(float).eps * scale
    B = a._record[a._layout.B].reshape((6, a._layout.n - a._layout.r), order="F")
    s = np.linalg.svd(B, compute_uv=False)
    return ROUNDOFF * np.finfo(float).eps * float(s[0] / s[-1]) * scale


def _same(a, b, qdot_tol=None, loose=1.0):
    """Every number of a Solution as the readable path gives it (``qdot_tol``: default from
    the step's conditioning, :func:`_qdot_tol`; ``loose`` scales the tolerances of the
    numbers that follow from θ̇)."""
    assert a.status is b.status and a.conditions == b.conditions, (a.message, b.message)
    assert a.message == b.message
    assert a.active_bounds == b.active_bounds
    tol = _qdot_tol(a, b) if qdot_tol is None else qdot_tol
    assert np.allclose(a.qdot, b.qdot, rtol=0.0, atol=tol), (np.max(np.abs(a.qdot - b.qdot)), tol)
    assert np.allclose(a.twist_error, b.twist_error, atol=1e-9 * loose)
    assert np.allclose(a.constraint_velocity, b.constraint_velocity, atol=1e-11 * loose)
    assert np.allclose(a.constraint_target, b.constraint_target, rtol=1e-12, atol=1e-15)
    assert a.constraint_residual == pytest.approx(b.constraint_residual, abs=1e-11 * loose)
    assert a.bound_violation == pytest.approx(b.bound_violation, abs=1e-15)
    assert a.discrete_residual == pytest.approx(b.discrete_residual, abs=1e-10 * loose, nan_ok=True)
    assert a.predicted_error == pytest.approx(b.predicted_error, abs=1e-10 * loose, nan_ok=True)
    assert a.sigma_min == pytest.approx(b.sigma_min, rel=1e-9 * loose)
    assert a.constraint_sigma_min == pytest.approx(b.constraint_sigma_min, rel=1e-9 * loose)
    assert a.rank == b.rank and a.constraint_rank == b.constraint_rank


@pytest.fixture(scope="module")
def sequence():
    robot = cjik.load_robot("rosi_gen3")
    qs, twists, _, opening = workload(robot, 160)
    return robot, qs, twists, opening


def _pair(name, robot, opening, **options):
    made = [
        cjik.make_solver(name, robot, cjik.InsertionConstraint(robot, opening=opening), fast=f, **options)
        for f in (True, False)
    ]  # fmt: skip
    assert isinstance(made[0]._fast, kernel.CompiledStep) and made[1]._fast is None
    return made


@pytest.mark.parametrize("name", ["cj", "qp"])
@pytest.mark.parametrize("discrete", [True, False])
def test_kernel_gives_the_readable_numbers_on_the_papers_task(name, discrete, sequence):
    """The paper's 40 Hz sine, every 3rd command 40× larger (bounds active): step by step."""
    robot, qs, twists, opening = sequence
    fast, slow = _pair(name, robot, opening, discrete=discrete)
    statuses = set()
    for k in range(len(qs)):
        twist = twists[k] * (40.0 if k % 3 == 0 else 1.0)
        a, b = fast.solve(qs[k], twist, DT), slow.solve(qs[k], twist, DT)
        assert isinstance(a, KernelSolution), fast._fast.handbacks
        _same(a, b)
        statuses.add(a.status)
        if discrete and a.status in (Status.OK, Status.LIMITED):
            assert a.discrete_residual <= 5e-8  # c(q + θ̇T) = g to 50 nm
    assert Status.LIMITED in statuses and Status.OK in statuses
    assert not fast._fast.handbacks


CASES = {  # constraint settings, each a code path of the kernel
    "xy": {},
    "yx": {"axes": ("y", "x")},  # position rows out of order
    "xz, forearm": {"body": "forearm_link", "axes": "xz"},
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
    "10-DOF, xy (redundant)": {"robot": "rosi_gen3_10dof"},
}


def _loop(robot, name, options, solver_options, rng, steps=40):
    """A kinematic loop driven by the readable solver, random twists (one in 7 large, one in
    5 saturating), the opening a little off the link axis."""
    q = robot.q_home + rng.normal(size=robot.nv) * 0.1
    lo, hi = robot.position_limits
    q = np.clip(q, lo + 1e-3, hi - 1e-3)
    opening = cjik.InsertionConstraint(robot, **options).pose(q).translation
    opening = opening + rng.normal(size=3) * 1e-3
    made = [
        cjik.make_solver(name, robot, cjik.InsertionConstraint(robot, **options, opening=opening),
                         fast=fast, **solver_options)
        for fast in (True, False)
    ]  # fmt: skip
    for k in range(steps):
        twist = rng.normal(size=6) * (0.3 if k % 7 == 0 else 0.03) * (10.0 if k % 5 == 0 else 1.0)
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
def test_kernel_gives_the_readable_numbers_beyond_the_paper(case, name, solver_options, rng):
    """Other constraints, configurations, weights, damping and the 10-DOF platform.

    On the redundant 10-DOF platform (n − r = 8 > 6) the self-motions follow the QP's own
    rule (cjik.solvers.qp): the kernel answers the steps with no bound active, the readable
    path the others; both to the same tolerances as on the 8-DOF robot."""
    options = dict(CASES[case])
    robot = cjik.load_robot(options.pop("robot", "rosi_gen3"))
    redundant = robot.nv - len(options.get("axes", "xy")) > 6 and name == "qp"
    used, handed, bounded = 0, Counter(), 0
    for _ in range(3):
        for q, twist, (fast, slow) in _loop(robot, name, options, solver_options, rng):
            before = Counter(fast._fast.handbacks)
            a, b = fast.solve(q, twist, DT), slow.solve(q, twist, DT)
            _same(a, b)  # (handed back: the readable path's own answer)
            if isinstance(a, KernelSolution):
                used += 1
                continue
            why = set(fast._fast.handbacks - before)
            if kernel.HANDBACK_REASONS[9] in why:
                # a redundant QP with a bound active on one of its linearisations: the
                # readable path's self-motion rule
                assert redundant, b.message
                bounded += 1
                continue
            if why == {kernel.HANDBACK_REASONS[2]} and b.active_bounds == ():
                # J_r not certified regular: 1/‖L⁻¹‖_F ≥ 2·threshold fails, so σ_min(J_r)
                # < 2√6 · threshold (the bound is within √6 of σ_min)
                assert b.sigma_min < 2 * np.sqrt(6) * fast.singular_threshold, b.message
            handed.update(why)
    assert used >= 90 - bounded and (not redundant or used >= 10), handed


def _reference_qp(J, u, A, b, lam, weights=None):
    """The QP's equality-constrained optimum by an independent route: an SVD of A for the
    null space, then the Tikhonov solution on it by an SVD of B (no normal equations)."""
    sw = np.ones(6) if weights is None else np.sqrt(weights)
    U, s, Vt = np.linalg.svd(A)
    xp = Vt[: len(s)].T @ ((U.T @ b) / s)
    Z = Vt[len(s) :].T
    B = sw[:, None] * (J @ Z)
    d = sw * (u - J @ xp)
    Ub, sb, Vbt = np.linalg.svd(B, full_matrices=False)
    y = Vbt.T @ ((sb / (sb**2 + lam)) * (Ub.T @ d))
    return xp + Z @ y


def test_kernel_qp_on_the_redundant_platform_is_exact(rng):
    """10 joints, r = 2: the kernel's unbounded QP step and the readable path's (DAQP, made
    exact on its active set) equal an independent SVD solution to 1e-12 (measured: 5e-14
    and 6e-15)."""
    robot = cjik.load_robot("rosi_gen3_10dof")
    worst_kernel = worst_daqp = 0.0
    checked = 0
    for _ in range(80):
        q = robot.q_home + rng.normal(size=robot.nv) * 0.05
        c = cjik.InsertionConstraint(robot)
        c.engage(q)
        fast = cjik.make_solver("qp", robot, c, discrete=False)
        slow = cjik.make_solver("qp", robot, cjik.InsertionConstraint(robot, opening=c.opening),
                                discrete=False, fast=False)  # fmt: skip
        twist = rng.normal(size=6) * 0.03
        slow.constraint.engage(q)
        fast.solve(q, np.zeros(6), DT)  # (the first solve engages: the readable path)
        a, b = fast.solve(q, twist, DT), slow.solve(q, twist, DT)
        if not (isinstance(a, KernelSolution) and a.status is Status.OK):
            continue
        J, A = robot.ee_jacobian(q), c.jacobian(q)
        x = _reference_qp(J, twist, A, -fast.drift_gain * c.error(q), fast.damping)
        worst_kernel = max(worst_kernel, float(np.max(np.abs(a.qdot - x))))
        worst_daqp = max(worst_daqp, float(np.max(np.abs(b.qdot - x))))
        checked += 1
    assert checked >= 30
    assert worst_kernel <= 1e-12
    assert worst_daqp <= 1e-12


def _kkt(solution, J, u, A, b, lower, upper, lam, tol=1e-9):
    """An independent optimality check of a bounded QP step: feasible, and multipliers of the
    speeds on a bound (least squares of the stationarity condition) of the right sign."""
    x = solution.qdot
    assert np.all(x >= lower - 1e-15) and np.all(x <= upper + 1e-15)
    assert np.max(np.abs(A @ x - b)) <= 1e-10
    g = J.T @ (J @ x - u) + lam * x
    at_lower = np.isclose(x, lower, rtol=0, atol=1e-12)
    at_upper = np.isclose(x, upper, rtol=0, atol=1e-12) & ~at_lower
    fixed = at_lower | at_upper
    # g + Aᵀν − μ_l + μ_u = 0: ν from the free rows, then μ on the fixed ones
    nu = np.linalg.lstsq(A[:, ~fixed].T, -g[~fixed], rcond=None)[0]
    z = g + A.T @ nu
    assert np.max(np.abs(z[~fixed])) <= tol * max(1.0, np.max(np.abs(g)))
    assert np.all(z[at_lower & (lower < upper)] >= -tol) and np.all(z[at_upper] <= tol)
    return int(fixed.sum())


def test_bounded_qp_steps_are_verified_optima(robot, rng):
    """Saturating commands at random postures: every LIMITED step the kernel answers passes
    an independent KKT check, and equals the readable path (DAQP)."""
    active = 0
    for _ in range(60):
        q = robot.q_home + rng.normal(size=robot.nv) * 0.2
        lo, hi = robot.position_limits
        q = np.clip(q, lo, hi)
        c = cjik.InsertionConstraint(robot)
        c.engage(q)
        fast = cjik.make_solver("qp", robot, c, discrete=False)
        slow = cjik.make_solver("qp", robot, cjik.InsertionConstraint(robot, opening=c.opening),
                                discrete=False, fast=False)  # fmt: skip
        slow.constraint.engage(q)
        fast.solve(q, np.zeros(6), DT)
        twist = rng.normal(size=6) * rng.uniform(0.3, 3.0)
        a, b = fast.solve(q, twist, DT), slow.solve(q, twist, DT)
        _same(a, b)
        if isinstance(a, KernelSolution) and a.status is Status.LIMITED:
            lower, upper = step_bounds(robot, q, DT)
            target = -fast.drift_gain * c.error(q)
            active += _kkt(a, robot.ee_jacobian(q), twist, c.jacobian(q), target, lower, upper,
                           fast.damping)  # fmt: skip
    assert active >= 40


@pytest.mark.parametrize("name", ["cj", "qp"])
def test_kernel_on_saturated_random_problems(name, rng):
    """Random postures near the start, openings up to 2 cm off the axis, commands up to 3 m/s:
    where the kernel answers it answers as the readable path, statuses of every kind."""
    robot = cjik.load_robot("rosi_gen3")
    statuses: dict = {}
    answered = 0
    for _ in range(150):
        spread = np.where(np.arange(robot.nv) == robot.flipper_index, 0.03, 0.3)
        lo, hi = robot.position_limits
        q = np.clip(robot.q_home + spread * rng.uniform(-1, 1, robot.nv), lo, hi)
        offset = rng.choice([2e-3, 2e-2]) * rng.uniform() * np.r_[rng.normal(size=2), 0.0]
        c = cjik.InsertionConstraint(robot)
        oMr = c.pose(q)
        opening = oMr.translation - oMr.rotation @ offset
        fast, slow = _pair(name, robot, opening)
        fast.constraint.engage(q, opening=opening)
        slow.constraint.engage(q, opening=opening)
        twist = rng.normal(size=6) * rng.choice([0.01, 0.1, 1.0, 3.0])
        a, b = fast.solve(q, twist, DT), slow.solve(q, twist, DT)
        _same(a, b)
        answered += isinstance(a, KernelSolution)
        statuses[a.status] = statuses.get(a.status, 0) + 1
    assert answered >= 120, fast._fast.handbacks
    assert {Status.OK, Status.LIMITED, Status.CORRECTION_LIMITED} <= set(statuses), statuses


def test_kernel_follows_its_solvers_options_and_opening(robot, sequence):
    _, qs, twists, opening = sequence
    fast, slow = _pair("qp", robot, opening)
    for solver in (fast, slow):
        solver.drift_gain = 3.0
        solver.damping = 1e-6
        solver.discrete_iterations = 2
    for k in range(10):
        _same(fast.solve(qs[k], twists[k], DT), slow.solve(qs[k], twists[k], DT))
    moved = np.asarray(opening) + np.array([1e-3, -5e-4, 0.0])
    for solver in (fast, slow):
        solver.constraint.engage(qs[10], opening=moved)
    a, b = fast.solve(qs[10], twists[10], DT), slow.solve(qs[10], twists[10], DT)
    assert isinstance(a, KernelSolution)
    _same(a, b)
    assert np.linalg.norm(a.constraint_target) > 1e-3  # the new, larger offset is corrected
    with pytest.raises(ValueError):  # the opening changes only by being replaced
        fast.constraint.opening[0] = 0.0


def test_kernel_hands_bad_input_to_the_readable_path(robot):
    solver = cjik.make_solver("cj", robot, cjik.InsertionConstraint(robot))
    solver.solve(robot.q_home, np.zeros(6), DT)  # engage
    assert isinstance(solver.solve(list(robot.q_home), [0.0] * 6, DT), KernelSolution)
    for q in (np.full(8, np.nan), np.r_[robot.q_home[:7], np.inf]):
        with pytest.raises(cjik.InvalidInputError, match="non-finite"):
            solver.solve(q, np.zeros(6), DT)
    with pytest.raises(cjik.InvalidInputError, match="twist"):
        solver.solve(robot.q_home, [np.nan] * 6, DT)
    with pytest.raises(cjik.InvalidInputError):
        solver.solve(robot.q_home[:7], np.zeros(6), DT)
    with pytest.raises(cjik.InvalidInputError, match="dt"):
        solver.solve(robot.q_home, np.zeros(6), float("nan"))
    assert solver._fast.handbacks["input (bad, non-finite, or the constraint not engaged)"] >= 5
    # vectors the kernel cannot read in place are converted once: the same step
    q, twist = robot.q_home + 0.01, np.r_[0.01, 0.0, 0.0, 0.0, 0.0, 0.02]
    reference = solver.solve(q, twist, DT).qdot.copy()
    for q_other, twist_other in (
        (np.repeat(q, 2)[::2], np.repeat(twist, 2)[::2]),  # strided views
        (q.astype(">f8"), twist.astype(">f8")),  # byte-swapped
        (tuple(q), list(twist)),
    ):
        step = solver.solve(q_other, twist_other, DT)
        assert isinstance(step, KernelSolution) and np.array_equal(step.qdot, reference)
    with pytest.raises(cjik.InvalidInputError):
        solver.solve(q[None, :], twist, DT)  # (1, 8): the readable path names the shape
    assert np.array_equal(solver.solve(q=q, twist=twist, dt=DT).qdot, reference)  # (keywords)
    for args in ((None, twist, DT), (q, None, DT), (q, twist, None), (q, twist, "fast")):
        with pytest.raises(cjik.InvalidInputError):
            solver.solve(*args)


def test_a_dropped_solver_and_its_compiled_step_are_collected(robot):
    """The kernel holds its wrapper's fallback (a cycle through C++): the cyclic GC sees it."""
    import gc
    import weakref

    solver = cjik.make_solver("qp", robot, cjik.InsertionConstraint(robot))
    solver.solve(robot.q_home, np.zeros(6), DT)
    assert isinstance(solver.solve(robot.q_home, np.zeros(6), DT), KernelSolution)
    step = weakref.ref(solver._fast)
    del solver
    gc.collect()
    assert step() is None


def test_kernel_conditions_are_those_of_its_notes():
    """The wrapper's status from the flags alone (the message written when read) matches the
    conditions of the full notes, for every combination of flags."""
    from cjik.solvers.base import conditions_and_message

    lay = kernel._Layout(8, 2, tuple("abcdefgh"))
    record = np.full(lay.size, 0.5)
    for flags in range(0, 256, 2):  # (bit 0 is HANDBACK)
        notes = kernel._notes(flags, record, lay)
        assert kernel._conditions(flags) == conditions_and_message(notes)[0], flags


def test_kernel_solutions_and_solvers_pickle(robot, sequence):
    _, qs, twists, opening = sequence
    solver, _ = _pair("cj", robot, opening)
    a = solver.solve(qs[3], twists[3], DT)
    b = pickle.loads(pickle.dumps(a))
    assert type(b) is cjik.Solution and np.array_equal(a.qdot, b.qdot) and a.message == b.message
    assert b.sigma_min == a.sigma_min
    copy = pickle.loads(pickle.dumps(solver))
    assert np.array_equal(
        copy.solve(qs[4], twists[4], DT).qdot, solver.solve(qs[4], twists[4], DT).qdot
    )


def test_without_the_extension_the_readable_path_runs_and_says_why():
    """An interpreter where the compiled module cannot be imported: one warning, the same
    numbers from the readable path."""
    code = (
        "import sys, warnings\n"
        "sys.modules['cjik._step'] = None\n"  # import of cjik._step fails
        "import numpy as np, cjik\n"
        "from cjik.solvers import kernel\n"
        "print(kernel.status())\n"
        "robot = cjik.load_robot()\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    solvers = [cjik.make_solver(n, robot, cjik.InsertionConstraint(robot)) for n in ('cj', 'qp', 'cj')]\n"
        "print(len([x for x in w if 'readable Python path' in str(x.message)]))\n"
        "print(all(s._fast is None for s in solvers))\n"
        "print(solvers[0].solve(robot.q_home, np.r_[0.01, 0, 0, 0, 0, 0], 0.025).status.value)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    assert "the compiled step kernel cannot be imported" in lines[0]
    assert lines[1:4] == ["1", "True", "ok"]


def test_bench_reports_accuracy_and_the_kernels_share_of_every_entry():
    report = run_bench(steps=12, batch=100)
    rows = {r["name"]: r for r in report["rows"]}
    assert any(n.startswith("mink") for n in rows) and "cj (velocity level)" in rows
    for row in report["rows"]:
        assert row["failed_steps"] == 0, row["name"]
        # velocity level: |A θ̇ + k c| [m/s]; discrete-time form: |c(q⁺) − g| ≤ discrete_tol [m]
        limit = 5e-8 if row["promise"] == "discrete" else 1e-9
        assert row["constraint_residual"] <= limit, row["name"]
        assert row["bound_violation"] <= 1e-9, row["name"]
        assert row["median_us"] > 0 and row["cold_median_us"] > 0, row["name"]
    for name in ("cj", "qp", "qp, ū × 40: on a bound"):  # the kernel answered every step
        assert rows[name]["kernel_share"] == 1.0, name
    assert rows["qp (readable path)"]["kernel_share"] is None
    batch = report["batch"]
    assert set(batch["paths_us"]) == {"kernel", "kernel_one_thread", "numpy"}
    text = format_report(report)
    assert "× faster than mink" in text and "kernel answered" in text and "available" in text


# -- acceleration bounds: the previous step's speeds ---------------------------------------------
def _accelerating_loop(robot, name, solver_options, rng, steps=60):
    """A kinematic loop driven by the readable solver with the previous command passed on
    (the ros2_kortex profile's acceleration bounds), random twists (one in 5 saturating,
    reversed every 15 steps: the arm has to brake), the opening a little off the axis."""
    q = robot.q_home + rng.normal(size=robot.nv) * 0.05
    lo, hi = robot.position_limits
    q = np.clip(q, lo + 1e-3, hi - 1e-3)
    opening = cjik.InsertionConstraint(robot).pose(q).translation + rng.normal(size=3) * 2e-4
    made = [
        cjik.make_solver(name, robot, cjik.InsertionConstraint(robot, opening=opening),
                         fast=fast, **solver_options)
        for fast in (True, False)
    ]  # fmt: skip
    previous = np.zeros(robot.nv)
    direction = rng.normal(size=6)
    for k in range(steps):
        if k % 15 == 0:
            direction = -direction + 0.3 * rng.normal(size=6)
        twist = direction * (0.3 if k % 5 == 0 else 0.05) + rng.normal(size=6) * 0.01
        yield q, twist, previous, made
        qdot = made[1].solve(q, twist, DT, previous=previous).qdot
        q, previous = q + qdot * DT, qdot


@pytest.mark.parametrize("robot_name", ["rosi_gen3", "rosi_gen3_10dof"])
@pytest.mark.parametrize(
    "name, solver_options",
    [("cj", {}), ("cj", {"discrete": False}), ("qp", {}), ("qp", {"discrete": False})],
)
def test_kernel_gives_the_readable_numbers_with_acceleration_bounds(
    robot_name, name, solver_options, rng
):
    """The ros2_kortex profile, previous speeds from the loop: every step of the kernel is the
    readable path's (θ̇ to round-off, statuses, messages, active bounds), on steps whose
    bounds leave zero out (the arm too fast to stop in one step) most of the time."""
    robot = cjik.load_robot(robot_name, limits="ros2_kortex")
    used, moving, steps = 0, 0, 0
    for _ in range(3):
        for q, twist, previous, (fast, slow) in _accelerating_loop(
            robot, name, solver_options, rng
        ):
            a, b = fast.solve(q, twist, DT, previous), slow.solve(q, twist, DT, previous)
            _same(a, b)
            lower, upper = step_bounds(robot, q, DT, previous)
            assert np.all(a.qdot <= upper + 1e-15) and np.all(a.qdot >= lower - 1e-15)
            used += isinstance(a, KernelSolution)
            moving += bool(np.any(lower > 0.0) or np.any(upper < 0.0))
            steps += 1
    assert moving >= steps // 2, (moving, steps)
    if name == "qp" and robot.nv - 2 > 6:  # a bound active on every step: the readable QP's rule
        assert set(fast._fast.handbacks) <= {kernel.HANDBACK_REASONS[9], kernel.HANDBACK_REASONS[2]}
    else:
        assert used >= steps * 2 // 3, (used, steps, fast._fast.handbacks)


def test_kernel_reads_previous_speeds_like_q(rng):
    robot = cjik.load_robot("rosi_gen3", limits="ros2_kortex")
    solver = cjik.make_solver("qp", robot, cjik.InsertionConstraint(robot))
    solver.solve(robot.q_home, np.zeros(6), DT)  # engage
    q, twist = robot.q_home + 0.01, np.r_[0.05, 0.0, 0.0, 0.0, 0.0, 0.1]
    previous = solver.solve(q, twist, DT, np.zeros(8)).qdot * 3.0
    reference = solver.solve(q, twist, DT, previous)
    assert isinstance(reference, KernelSolution)
    for other in (np.repeat(previous, 2)[::2], previous.astype(">f8"), list(previous)):
        step = solver.solve(q, twist, DT, previous=other)
        assert isinstance(step, KernelSolution) and np.array_equal(step.qdot, reference.qdot)
    assert np.array_equal(solver.solve(q=q, twist=twist, dt=DT, previous=previous).qdot,
                          reference.qdot)  # fmt: skip
    assert not np.array_equal(solver.solve(q, twist, DT).qdot, reference.qdot)
    assert np.array_equal(solver.solve(q, twist, DT, None).qdot, solver.solve(q, twist, DT).qdot)
    for bad in (np.full(8, np.nan), np.zeros(7), "fast"):
        with pytest.raises(cjik.InvalidInputError, match="previous"):
            solver.solve(q, twist, DT, previous=bad)
    with pytest.raises(TypeError):
        solver.solve(q, twist, DT, previous, None)  # (five arguments)


@pytest.mark.parametrize("name", ["cj", "qp"])
def test_kernel_bounds_a_height_read_with_a_gain_as_the_readable_path(name, sequence):
    """A height read with a gain (a contact re-registration's fit): the kernel's flipper
    bounds are the readable path's (cjik.limits.HeightReading), set after the compiled step
    was made, and back; the flippers 3 mm from their upper end and the paper's commands
    20× larger, so that the mapped bound is the one that binds."""
    robot, qs, twists, opening = sequence
    i = robot.flipper_index
    _, hi_h = robot.flipper.height_range
    fast, slow = _pair(name, robot, opening)
    reading = HeightReading(0.5, float(qs[0][i]) - 0.03)
    fast.height_reading = slow.height_reading = reading
    on_bound = 0
    for k in range(len(qs)):
        q = qs[k].copy()
        q[i] = reading.origin + reading.gain * (hi_h - 0.003 - reading.origin)  # h_c read
        a, b = fast.solve(q, twists[k] * 20.0, DT), slow.solve(q, twists[k] * 20.0, DT)
        assert isinstance(a, KernelSolution), fast._fast.handbacks
        _same(a, b)
        lower, upper = step_bounds(robot, q, DT, reading=reading)
        assert np.all(a.qdot <= upper + 1e-15) and np.all(a.qdot >= lower - 1e-15)
        plain = step_bounds(robot, q, DT)
        assert upper[i] < plain[1][i]  # (3 mm from the end: tighter than h_c's own)
        on_bound += bool(a.qdot[i] >= upper[i] - 1e-9 or a.qdot[i] <= lower[i] + 1e-9)
    assert on_bound >= len(qs) // 2, on_bound
    mapped = a.qdot
    fast.height_reading = slow.height_reading = None  # and back: the plain bounds again
    a, b = fast.solve(q, twists[-1] * 20.0, DT), slow.solve(q, twists[-1] * 20.0, DT)
    _same(a, b)
    assert np.max(np.abs(a.qdot - mapped)) > 1e-3
    with pytest.raises(cjik.InvalidInputError, match="height_reading"):
        fast.height_reading = (0.5, 0.1)
