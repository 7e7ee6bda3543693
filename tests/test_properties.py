"""Property tests (hypothesis): the solvers' promises and the task-file loader's errors.

Random configurations (joint range ends included), commands, insertion points, axis
subsets, opening offsets, drift gains and step lengths (hence position and flipper
speed bounds) → every solver returns finite speeds and a clear status, and every solver
that keeps its bounds does; the QP meets the constraint whenever it can be met (decided
independently with an LP) and otherwise reaches the smallest residual the bounds allow
(decided independently with SciPy's bounded least squares). Saturated teleoperation
steps near the start posture (openings up to 2 mm off, commands up to 0.3 m/s and
1 rad/s) → no speed, range or 45 °/s flipper bound left over the step, no growth of the
opening error at q + θ̇T, and OK/LIMITED only where the promised decay was reached, all
measured here with Pinocchio. Randomly corrupted task files → only cjik's one-line errors.

CI profile: derandomised (a fixed seed per test), bounded examples, no deadline and
no example database, so the run is repeatable and takes seconds; the saturated steps
also run once with four times the examples.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, lsq_linear

import cjik
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import load_task
from cjik.limits import step_bounds
from cjik.solvers import Status

CI = settings(
    max_examples=300,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

ROBOT = cjik.load_robot("rosi_gen3")
BODIES = (
    "shoulder_link",
    "half_arm_1_link",
    "half_arm_2_link",
    "forearm_link",
    "spherical_wrist_1_link",
    "spherical_wrist_2_link",
    "bracelet_link",
)
AXES = ("x", "y", "z", "rx", "ry", "rz")
SOLVERS = (
    ("cj", {}),  # on_limit="scale", the discrete-time form
    ("cj", {"on_limit": "report"}),
    ("cj", {"on_limit": "clip"}),
    ("cj", {"discrete": False}),
    ("cj-paper", {}),
    ("qp", {}),
    ("qp", {"discrete": False}),
)
#: the solvers that keep their bounds (the literal laws do not)
KEEPS_BOUNDS = {0, 2, 3, 5, 6}
SANE_STATUSES = set(Status)


def _finite(lo: float, hi: float) -> tuple[float, float]:
    return (lo if math.isfinite(lo) else -math.pi, hi if math.isfinite(hi) else math.pi)


@st.composite
def configurations(draw: st.DrawFn) -> np.ndarray:
    """q inside the joint ranges, with the range ends themselves drawn often."""
    lower, upper = ROBOT.position_limits
    q = []
    for low, high in zip(lower, upper, strict=True):
        lo, hi = _finite(float(low), float(high))
        q.append(draw(st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi, allow_nan=False))))
    return np.array(q)


vectors6 = st.lists(st.floats(-0.3, 0.3, allow_nan=False), min_size=6, max_size=6).map(np.array)
offsets = st.lists(st.floats(-0.01, 0.01, allow_nan=False), min_size=3, max_size=3).map(np.array)
points = st.lists(st.floats(-0.15, 0.15, allow_nan=False), min_size=3, max_size=3)
axes_subsets = st.lists(st.sampled_from(AXES), min_size=1, max_size=6, unique=True).map(tuple)


@st.composite
def problems(draw: st.DrawFn) -> dict:
    """One solve: q, ū, dt, the insertion constraint (engaged off-centre) and a gain."""
    return {
        "q": draw(configurations()),
        "twist": draw(vectors6),
        "dt": draw(st.floats(1e-3, 0.1)),
        "body": draw(st.sampled_from(BODIES)),
        "point": draw(points),
        "axes": draw(axes_subsets),
        "offset": draw(offsets),
        "gain": draw(st.one_of(st.just(0.0), st.floats(0.0, 50.0))),
    }


def _constraint(p: dict) -> cjik.InsertionConstraint:
    c = cjik.InsertionConstraint(ROBOT, p["body"], p["point"], p["axes"])
    c.engage(p["q"], opening=c.pose(p["q"]).translation + p["offset"])
    return c


def _tol(bound: np.ndarray) -> np.ndarray:
    return 1e-9 * np.maximum(1.0, np.abs(bound))


def _feasible(A: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float):
    """Whether A x = b has a solution with lower + margin <= x <= upper - margin (an LP).

    The problem is scaled so that b is O(1) (x' = s x, s = 1/max(|b|, 1e-6)) and HiGHS's
    feasibility tolerance tightened to 1e-9: at its default 1e-7, an equality whose target is
    nanometres per second would be "met" by anything."""
    lo, hi = lower + margin, upper - margin
    if np.any(lo > hi):
        return False
    s = 1.0 / max(float(np.max(np.abs(b), initial=0.0)), 1e-6)
    result = linprog(
        np.zeros(A.shape[1]),
        A_eq=A,
        b_eq=b * s,
        bounds=list(zip(lo * s, hi * s, strict=True)),
        method="highs",
        options={"primal_feasibility_tolerance": 1e-9},
    )
    return result.status == 0


def _inside(qdot: np.ndarray, q: np.ndarray, dt: float) -> bool:
    lower, upper = step_bounds(ROBOT, q, dt)
    return bool(np.all(qdot <= upper + _tol(upper)) and np.all(qdot >= lower - _tol(lower)))


@CI
@given(p=problems(), which=st.sampled_from(range(len(SOLVERS))))
def test_every_solver_returns_finite_speeds_and_a_clear_status(p, which):
    name, options = SOLVERS[which]
    c = _constraint(p)
    solver = cjik.make_solver(name, ROBOT, c, drift_gain=p["gain"], **options)
    sol = solver.solve(p["q"], p["twist"], p["dt"])
    assert sol.qdot.shape == (ROBOT.nv,) and np.all(np.isfinite(sol.qdot))
    assert sol.status in SANE_STATUSES and sol.status is sol.conditions[0]
    assert np.isfinite(sol.constraint_residual)
    if sol.status is not Status.OK:
        assert sol.message, f"{name} {options}: status {sol.status} without a message"
    if which in KEEPS_BOUNDS:
        assert _inside(sol.qdot, p["q"], p["dt"]), sol.message
    # the reported residuals are the true ones, computed here with Pinocchio
    A = c.jacobian(p["q"])
    target = -p["gain"] * c.error(p["q"])
    assert np.allclose(sol.constraint_target, target, rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(A @ sol.qdot - target), initial=0.0) == pytest.approx(
        sol.constraint_residual, abs=1e-12
    )
    discrete = solver.discrete and p["gain"] > 0.0
    if discrete and not np.isnan(sol.discrete_residual):
        goal = (1.0 - min(p["gain"] * p["dt"], 1.0)) * c.error(p["q"])
        after = c.error(p["q"] + sol.qdot * p["dt"])
        assert np.max(np.abs(after - goal)) == pytest.approx(sol.discrete_residual, abs=1e-12)
    # OK and LIMITED mean the promise was kept (and OK: inside the bounds, twist tracked)
    tol = solver.constraint_tol * max(1.0, float(np.linalg.norm(p["twist"])))
    if sol.status in (Status.OK, Status.LIMITED):
        if discrete:
            assert sol.discrete_residual <= solver.discrete_tol
        else:
            assert sol.constraint_residual <= tol
    if sol.status is Status.OK:
        assert _inside(sol.qdot, p["q"], p["dt"])
        assert np.linalg.norm(sol.twist_error) <= 1e-6 * max(1.0, np.linalg.norm(p["twist"]))
    if sol.status in (Status.INFEASIBLE, Status.FAILED):
        assert not np.any(sol.qdot)  # the safe output


def _best_residual(A: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """min |A x − b|∞ over lower <= x <= upper, bounded least squares (SciPy, independent)."""
    result = lsq_linear(A, b, bounds=(lower, upper + 1e-300), tol=1e-13, lsmr_tol="auto")
    return float(np.max(np.abs(A @ result.x - b)))


@CI
@given(p=problems())
# found by a longer run: joints on their range ends, five rows, a 2 nm offset; DAQP calls it
# infeasible and reaches 1.5e-9 m/s (SciPy's lsq_linear 4.7e-8): the LP's default 1e-7
# tolerance had called it feasible
@example(
    p={"q": np.array([0.0, -np.pi, -2.2497, 2.0, -2.5796, -np.pi, -2.0996, -np.pi]),
       "twist": np.zeros(6), "dt": 0.0625, "body": "spherical_wrist_1_link",
       "point": [0.0, 0.0, 0.0], "axes": ("x", "y", "z", "rx", "ry"),
       "offset": np.array([0.0, 2e-09, 0.0]), "gain": 1.0}
)  # fmt: skip
def test_qp_meets_its_bounds_and_the_constraint_whenever_it_can(p):
    c = _constraint(p)
    solver = cjik.make_solver("qp", ROBOT, c, drift_gain=p["gain"], discrete=False)
    sol = solver.solve(p["q"], p["twist"], p["dt"])
    lower, upper = step_bounds(ROBOT, p["q"], p["dt"])
    assert _inside(sol.qdot, p["q"], p["dt"])

    A = c.jacobian(p["q"])
    b = -p["gain"] * c.error(p["q"])
    s = np.linalg.svd(A, compute_uv=False)
    assume(s[-1] > 1e-6 * max(1.0, s[0]))  # (A singular: SINGULAR with a zero output)
    tol = solver.constraint_tol * max(1.0, float(np.linalg.norm(p["twist"])))
    margin = 1e-7
    if _feasible(A, b, lower, upper, margin):  # feasible with room to spare
        assert sol.status in (Status.OK, Status.LIMITED, Status.SINGULAR), sol.message
        assert sol.constraint_residual <= tol
    elif not _feasible(A, b, lower, upper, -margin):  # infeasible even with the bounds widened
        assert sol.status is Status.CORRECTION_LIMITED, sol.message
        # the smallest residual the bounds allow, as an independent solver finds it
        best = _best_residual(A, b, lower, upper)
        assert sol.constraint_residual <= best * (1.0 + 1e-3) + 1e-9, (sol.message, best)
    else:
        assume(False)  # on the edge: either answer is right


@CI
@given(p=problems())
def test_cj_scaling_keeps_the_constraint_and_the_bounds(p):
    """on_limit="scale" shrinks only the part with A θ̇ = 0 (LIMITED: the constraint kept),
    or all of θ̇ when the drift correction alone leaves a bound (CORRECTION_LIMITED:
    A θ̇ = s b with s in [0, 1)); either way inside the bounds."""
    c = _constraint(p)
    scaled = cjik.make_solver("cj", ROBOT, c, drift_gain=p["gain"], discrete=False)
    sol = scaled.solve(p["q"], p["twist"], p["dt"])
    assume(sol.status in (Status.LIMITED, Status.CORRECTION_LIMITED))
    assert _inside(sol.qdot, p["q"], p["dt"])
    tol = scaled.constraint_tol * max(1.0, float(np.linalg.norm(p["twist"])))
    if sol.status is Status.LIMITED:
        assert sol.constraint_residual <= tol
    else:
        b, achieved = sol.constraint_target, sol.constraint_velocity
        s = float(achieved @ b / (b @ b)) if b @ b > 1e-200 else 0.0
        assert 0.0 <= s < 1.0 and np.allclose(achieved, s * b, atol=tol)


# -- saturated teleoperation steps ------------------------------------------------------------
@st.composite
def saturated(draw: st.DrawFn) -> dict:
    """A step near the start posture: the opening 0-2 mm off the link axis, an operator's
    command up to 0.3 m/s and 1 rad/s (bounds active on about half of them), 25 ms."""
    # ±0.3 rad on the arm's joints, ±3 cm on the flipper height (range ends included)
    spread = np.where(np.arange(ROBOT.nv) == ROBOT.flipper_index, 0.03, 0.3)
    q = ROBOT.q_home + spread * np.array(
        draw(st.lists(st.floats(-1.0, 1.0), min_size=ROBOT.nv, max_size=ROBOT.nv))
    )
    lo, hi = ROBOT.position_limits
    q = np.clip(q, lo, hi)
    direction = np.array(draw(st.lists(st.floats(-1, 1), min_size=2, max_size=2)))
    offset = draw(st.floats(0.0, 2e-3)) * direction / max(np.linalg.norm(direction), 1e-9)
    v = np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3)))
    w = np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3)))
    speed, rate = draw(st.floats(0.0, 0.3)), draw(st.floats(0.0, 1.0))
    twist = np.concatenate(
        [speed * v / max(np.linalg.norm(v), 1e-9), rate * w / max(np.linalg.norm(w), 1e-9)]
    )
    return {"q": q, "twist": twist, "offset": offset}


def _saturated_step(p: dict, name: str) -> None:
    dt, q = 0.025, p["q"]
    c = cjik.InsertionConstraint(ROBOT)
    oMr = c.pose(q)
    c.engage(q, opening=oMr.translation - oMr.rotation @ np.array([*p["offset"], 0.0]))
    solver = cjik.make_solver(name, ROBOT, c)
    sol = solver.solve(q, p["twist"], dt)
    # bounds: speed, range (q + θ̇T inside) and the flipper's 45 °/s over the step
    lower, upper = ROBOT.position_limits
    assert np.all(np.abs(sol.qdot) <= ROBOT.velocity_limits * (1 + 1e-12) + 1e-15)
    after = q + sol.qdot * dt
    assert np.all(after >= lower - 1e-12) and np.all(after <= upper + 1e-12)
    f, flipper = ROBOT.flipper_index, ROBOT.flipper
    alpha, alpha_next = (np.arccos(np.clip(h / flipper.length, -1, 1)) for h in (q[f], after[f]))
    assert abs(alpha_next - alpha) <= flipper.speed_limit * dt * (1 + 1e-9) + 1e-9
    # the opening error at q + θ̇T, measured here: never above |c(q)| (or the form's
    # steady-state accuracy discrete_tol / min(kT, 1) = 0.2 µm, if larger)
    before, error_after = c.error(q), c.error(after)
    ceiling = max(np.linalg.norm(before), solver.discrete_tol / min(solver.drift_gain * dt, 1))
    assert np.linalg.norm(error_after) <= ceiling * (1 + 1e-9) + 1e-12, sol.message
    assert np.linalg.norm(error_after) == pytest.approx(sol.predicted_error, abs=1e-12)
    # OK / LIMITED only where the promised decay was reached
    goal = (1.0 - min(solver.drift_gain * dt, 1.0)) * before
    reached = np.max(np.abs(error_after - goal)) <= solver.discrete_tol
    if sol.status in (Status.OK, Status.LIMITED):
        assert reached, sol.message
    else:
        assert sol.status in (Status.CORRECTION_LIMITED, Status.SINGULAR), sol.message


@settings(CI, max_examples=150)
@given(p=saturated(), name=st.sampled_from(["cj", "qp"]))
def test_saturated_steps_keep_every_bound_and_never_grow_the_opening_error(p, name):
    _saturated_step(p, name)


@settings(CI, max_examples=600)
@given(p=saturated(), name=st.sampled_from(["cj", "qp"]))
def test_saturated_steps_more_examples(p, name):
    """The same property with four times the examples (another fixed seed: the test name)."""
    _saturated_step(p, name)


@CI
@given(
    p=problems(),
    axes=st.lists(st.sampled_from(AXES), min_size=2, max_size=2, unique=True).map(tuple),
    which=st.sampled_from(["cj", "qp"]),
    discrete=st.booleans(),
)
def test_the_kernel_gives_the_readable_paths_numbers(p, axes, which, discrete):
    """Where the compiled kernel answers, it answers as the readable path."""
    p = {**p, "axes": axes}
    fast, slow = (
        cjik.make_solver(
            which, ROBOT, _constraint(p), drift_gain=p["gain"], discrete=discrete, fast=f
        )  # fmt: skip
        for f in (True, False)
    )
    assert fast._fast is not None
    a, b = fast.solve(p["q"], p["twist"], p["dt"]), slow.solve(p["q"], p["twist"], p["dt"])
    assert a.status is b.status, (a.message, b.message)
    assert a.message == b.message and a.active_bounds == b.active_bounds
    assert np.allclose(a.qdot, b.qdot, rtol=1e-8, atol=1e-11)
    assert np.allclose(a.constraint_target, b.constraint_target, rtol=1e-8, atol=1e-12)
    assert a.bound_violation == pytest.approx(b.bound_violation, abs=1e-12)
    assert a.discrete_residual == pytest.approx(b.discrete_residual, abs=1e-10, nan_ok=True)


# -- pinned cases (found by the properties above) ----------------------------------------
#: flipper at α = 0 (a zero-width height-speed bound) and a point on joint_2's axis
PINNED_QP = {
    "q": np.array([0.3, -np.pi, -2.2497, -np.pi, -2.5796, -np.pi, -2.0996, -np.pi]),
    "twist": np.zeros(6), "dt": 0.0625, "body": "half_arm_1_link", "point": [0.0, 0.0, 0.0],
    "axes": ("x", "y"), "offset": np.array([0.0, 0.0, 0.0078125]), "gain": 1.0,
}  # fmt: skip


#: flipper at h = 0, joint_2 and joint_4 at their lower ends (one-sided zero bounds), b = 0
PINNED_DAQP = {
    "q": np.array([0.0, -np.pi, -2.2497, -1.0, -2.5796, -np.pi, -2.0996, -np.pi]),
    "twist": np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.25]), "dt": 0.0625, "body": "half_arm_1_link",
    "point": [0.0, -0.125, 0.0], "axes": ("x",), "offset": np.zeros(3), "gain": 0.0,
}  # fmt: skip


def test_qp_does_not_call_a_feasible_problem_infeasible():
    p = PINNED_DAQP
    c = _constraint(p)
    lower, upper = step_bounds(ROBOT, p["q"], p["dt"])
    assert np.all(lower <= 0.0) and np.all(upper >= 0.0)  # θ̇ = 0 is feasible (b = 0)
    for backend in ("proxqp", "quadprog"):
        other = cjik.make_solver("qp", ROBOT, c, drift_gain=0.0, discrete=False, backend=backend)
        assert other.solve(p["q"], p["twist"], p["dt"]).status is Status.LIMITED
    solver = cjik.make_solver("qp", ROBOT, c, drift_gain=0.0, discrete=False)
    sol = solver.solve(p["q"], p["twist"], p["dt"])
    assert sol.status in (Status.OK, Status.LIMITED, Status.SINGULAR), sol.message


def test_qp_reaches_the_best_residual_of_an_infeasible_problem():
    """A point on joint_2's axis, the opening 7.8 mm off it: no θ̇ inside the bounds meets
    A θ̇ = b; the QP meets the smallest residual the bounds allow and says so."""
    c = _constraint(PINNED_QP)
    A, b = c.jacobian(PINNED_QP["q"]), -1.0 * c.error(PINNED_QP["q"])
    lower, upper = step_bounds(ROBOT, PINNED_QP["q"], PINNED_QP["dt"])
    assert not _feasible(A, b, lower, upper, -1e-7)  # the LP agrees: no θ̇ can do it
    solver = cjik.make_solver("qp", ROBOT, c, drift_gain=1.0, discrete=False)
    sol = solver.solve(PINNED_QP["q"], PINNED_QP["twist"], PINNED_QP["dt"])
    assert sol.status is Status.CORRECTION_LIMITED, sol.message
    assert sol.constraint_residual <= _best_residual(A, b, lower, upper) * (1 + 1e-3) + 1e-9
    assert sol.constraint_residual <= np.max(np.abs(b)) * (1 + 1e-12)  # never worse than rest
    assert _inside(sol.qdot, PINNED_QP["q"], PINNED_QP["dt"])


# -- corrupted task files ----------------------------------------------------------------------
SHIPPED = ("paper_sine_x", "speed_limit", "circle_yz", "along_axis", "faulty_sine_x")
TEXTS = {name: load_task(name).path.read_bytes() for name in SHIPPED}
BAD_VALUES = (
    '"x"', "''", "-1", "0", "1", "-0.0", "1e400", "-1e400", "nan", "inf", "-inf", "true",
    "[]", "[1, 2]", "[nan, 0, 0]", "{}", "{ a = 1 }", "99999999999999999999999",
    "-99999999999999999999999", "1e-300", "1e300", "2000000", "[\"a\", 1]", "1979-05-27",
    '"spherical_wrist_2_link"', '"joint_9"', '"opening"', '"nowhere.xml"',
)  # fmt: skip


@st.composite
def corrupted(draw: st.DrawFn) -> bytes:
    """A shipped task file with 1-3 random edits (values, lines, keys, bytes)."""
    data = bytearray(TEXTS[draw(st.sampled_from(SHIPPED))])
    for _ in range(draw(st.integers(1, 3))):
        lines = data.split(b"\n")
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(
            st.sampled_from(
                ("value", "value", "value", "drop", "dup", "key", "text", "cut", "byte")
            )
        )
        if op == "value" and b"=" in lines[i]:
            key = lines[i].split(b"=", 1)[0]
            lines[i] = key + b"= " + draw(st.sampled_from(BAD_VALUES)).encode()
        elif op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "key" and b"=" in lines[i]:
            lines[i] = b"x" + lines[i].lstrip()
        elif op == "text":
            lines.insert(i, draw(st.text(max_size=30)).encode("utf-8", "surrogatepass"))
        data = bytearray(b"\n".join(lines))
        if op == "cut":
            data = data[: draw(st.integers(0, len(data)))]
        elif op == "byte" and data:
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


FOLDER = Path(tempfile.mkdtemp(prefix="cjik_properties_"))


def _edit(name: str, old: str, new: str) -> bytes:
    text = TEXTS[name].decode()
    assert old in text
    return text.replace(old, new, 1).encode()


@settings(CI, max_examples=200)
@given(text=corrupted())
# found by this test (or by hand around it) and fixed in the loader; kept as regressions
@example(text=_edit("faulty_sine_x", "seed = 0", "seed = -1"))  # numpy's ValueError
@example(text=_edit("paper_sine_x", "amplitude = 0.05", "amplitude = " + "9" * 400))  # float()
@example(text=_edit("paper_sine_x", 'mode = "physics"', 'mode = "physics"\ndelay = ' + "9" * 20))
@example(text=TEXTS["paper_sine_x"] + b"\n[scene]\nhole_sides = 2000000\n")  # hangs MuJoCo
@example(text=TEXTS["paper_sine_x"] + b"\n[scene]\nrollers = 2000000\n")
@example(text=TEXTS["paper_sine_x"] + b"\n[scene]\nrail_half_length = 1e300\n")  # 2 lines
@example(text=b"name = '\xff'\n")  # not UTF-8: tomllib's UnicodeDecodeError
def test_corrupted_task_files_give_one_line_cjik_errors(text):
    path = FOLDER / "task.toml"
    path.write_bytes(text)
    try:
        task = load_task(path)
        loop = build_loop(task, mode="kinematic", duration=0.05)  # a few steps, not a full run
        loop.run()
    except cjik.TaskFileError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith(f"{path}: ")
    except cjik.CjikError as exc:  # raised by a run, after the file was accepted
        assert "\n" not in str(exc)
