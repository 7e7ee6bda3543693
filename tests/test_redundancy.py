"""The 10-DOF platform: secondary objectives in the redundancy, and the r = 4 constraint."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.analysis.jacobians import task_space
from cjik.control.objectives import JointLimitAvoidance, Manipulability, PreferredPosture
from cjik.experiments.build import build_loop
from cjik.solvers import Status

#: a start posture from which the 8-DOF law uses up most of the flipper's range on the
#: paper's sine (a documented alternative to the shipped `home`)
TIGHT_START = np.array([0.2121, -1.1439, -0.326, -0.6284, -1.4736, -0.2087, 0.8433, 0.9657])


@pytest.fixture(scope="module")
def robot10() -> cjik.Robot:
    return cjik.load_robot("rosi_gen3_10dof")


def test_secondary_objective_does_not_disturb_task_or_constraint(robot10, rng):
    """CJ: the objective moves in null(J_r) only: same twist, same constraint velocity."""
    c = cjik.InsertionConstraint(robot10)
    plain = cjik.make_solver("cj", robot10, c, discrete=False)
    jla = cjik.make_solver("cj", robot10, c, secondary=JointLimitAvoidance(0.05), discrete=False)
    ok = moved = 0
    for _ in range(60):
        q = robot10.random_configuration(rng, margin=0.1)
        c.reset()
        twist = rng.normal(size=6) * 0.01
        a, b = plain.solve(q, twist, 0.025), jla.solve(q, twist, 0.025)
        if a.status is not Status.OK or b.status is not Status.OK:
            continue
        ok += 1
        assert np.allclose(b.twist_error, 0, atol=1e-9)
        assert np.allclose(b.constraint_velocity, a.constraint_velocity, atol=1e-12)
        moved += np.linalg.norm(b.qdot - a.qdot) > 1e-6
    assert ok >= 10 and moved == ok


def test_secondary_objective_improves_its_measure(robot10):
    """Self-motion towards a preferred posture: its distance falls, the EE and opening stay."""
    q = robot10.q_home.copy()
    c = cjik.InsertionConstraint(robot10)
    target = q.copy()
    target[1:3] = [0.05, -0.05]  # a preferred roll and pitch
    target[3] += 0.2
    solver = cjik.make_solver("cj", robot10, c, secondary=PreferredPosture(target, 1.0))
    pose0 = robot10.ee_pose(q)
    distance = [np.linalg.norm(q - target)]
    law = cjik.PoseLaw(2.0, 2.0)  # hold the pose: self-motion only
    for _ in range(200):
        q = q + solver.solve(q, law(robot10.ee_pose(q), pose0), 0.025).qdot * 0.025
        distance.append(np.linalg.norm(q - target))
    # the self-motion manifold is 2-D: the target is not on it, but the distance falls
    assert np.all(np.diff(distance) <= 1e-12) and distance[-1] < 0.85 * distance[0]
    assert np.allclose(robot10.ee_pose(q).homogeneous, pose0.homogeneous, atol=1e-5)
    assert c.axis_distance(q) < 1e-9


def test_manipulability_gradient_climbs(robot10):
    from cjik.analysis.jacobians import constrained_jacobian

    c = cjik.InsertionConstraint(robot10)
    c.engage(robot10.q_home)
    objective = Manipulability(lambda x: constrained_jacobian(robot10, c, x), gain=0.05)
    solver = cjik.make_solver("cj", robot10, c, secondary=objective)
    q = robot10.q_home.copy()
    before = objective.measure(q)
    for _ in range(20):
        q = q + solver.solve(q, np.zeros(6), 0.025).qdot * 0.025
    assert objective.measure(q) > before


def _paper_sine_margin(robot, q0, solver_name, **options):
    """Kinematic 40 Hz loop of the paper's sine; the smallest joint margin (fraction of range)."""
    c = cjik.InsertionConstraint(robot)
    solver = cjik.make_solver(solver_name, robot, c, **options)
    q, law, T0 = np.array(q0, float), cjik.PoseLaw(2.0, 2.0), robot.ee_pose(q0)
    lo, hi = robot.position_limits
    ranged = np.isfinite(lo)
    worst, dt = 1.0, 1 / 40
    for k in range(1601):
        t = k * dt
        target = pin.SE3(T0.rotation, T0.translation + [0.05 * np.sin(np.pi * t / 20), 0, 0])
        v = [0.05 * np.pi / 20 * np.cos(np.pi * t / 20), 0, 0]
        sol = solver.solve(q, law(robot.ee_pose(q), target, v), dt)
        assert sol.status in (Status.OK, Status.LIMITS_EXCEEDED), sol.message
        q = q + sol.qdot * dt
        margin = np.minimum(q - lo, hi - q)[ranged] / (hi - lo)[ranged]
        worst = min(worst, float(margin.min()))
        assert c.axis_distance(q) < 1e-6  # discrete form: 50 nm per-step tolerance
    return worst


@pytest.mark.parametrize("name", ["cj", "qp"])
def test_redundancy_keeps_joints_away_from_limits(robot, robot10, name):
    """Paper's task from TIGHT_START: 8 DOF use the flipper range to < 10 %; 10 DOF keep >= 10 %."""
    eight = _paper_sine_margin(robot, TIGHT_START, name)
    ten = _paper_sine_margin(
        robot10, np.insert(TIGHT_START, 1, [0.0, 0.0]), name, secondary=JointLimitAvoidance(1.0)
    )
    assert eight < 0.10
    assert ten >= 0.10


def test_r4_on_the_wrist_loses_the_lateral_translations(robot10):
    c = cjik.InsertionConstraint(robot10, axes=("x", "y", "rx", "ry"))
    ts = task_space(robot10, c, robot10.q_home)
    assert ts.rank == 4 and np.isinf(ts.condition)
    lost = ts.lost_directions
    assert lost.shape == (6, 2)
    # the lost twists are (almost) pure translations across the link's axis
    axis = c.pose(robot10.q_home).rotation[:, 2]
    assert np.linalg.norm(lost[:3], axis=0).min() > 0.95
    assert np.abs(axis @ lost[:3]).max() < 0.35


def test_r4_earlier_in_the_chain_with_position_and_pointing(robot10, rng):
    """r = 4 on half_arm_2_link: J_r keeps rank 6; the 5-D task position+pointing is tracked
    exactly and the roll about the tool axis is left free."""
    c = cjik.InsertionConstraint(
        robot10, "half_arm_2_link", [0, 0, -0.1], axes=("x", "y", "rx", "ry")
    )
    assert task_space(robot10, c, robot10.q_home).rank == 6
    for name in ("cj", "qp"):
        c.reset()
        solver = cjik.make_solver(name, robot10, c, task="position+pointing")
        twist = np.array([0.01, -0.01, 0.005, 0.0, 0.05, 0.02])
        sol = solver.solve(robot10.q_home, twist, 0.025)
        assert sol.status is Status.OK, sol.message
        R = robot10.ee_pose(robot10.q_home).rotation
        err = sol.twist_error
        assert np.allclose(err[:3], 0, atol=1e-8)
        assert np.allclose(R[:, :2].T @ err[3:], 0, atol=1e-8)  # pointing rates tracked
        assert sol.constraint_residual < 1e-9


def test_bad_task_and_secondary(robot, constraint):
    with pytest.raises(cjik.InvalidInputError, match="unknown task"):
        cjik.make_solver("cj", robot, constraint, task="everything")
    with pytest.raises(cjik.InvalidInputError, match="full row rank"):
        cjik.make_solver("cj", robot, constraint, task=np.zeros((2, 6)))
    with pytest.raises(cjik.InvalidInputError, match="secondary"):
        cjik.make_solver("cj", robot, constraint, secondary="joint limits")


def test_10dof_task_file_keeps_joints_from_their_limits():
    """The shipped 10-DOF task (kinematic, 40 s): secondary objective from the task file."""
    from cjik.experiments.metrics import compute
    from cjik.experiments.taskfile import load_task

    task = load_task("paper_sine_x_10dof")
    assert task.secondary == (("joint_limits", 1.0),)
    loop = build_loop(task, "cj", mode="kinematic")
    assert loop.solver.secondary and loop.robot.nv == 10
    log = loop.run()
    lo, hi = loop.robot.position_limits
    ranged = np.isfinite(lo)
    margin = np.minimum(log.q - lo, hi - log.q)[:, ranged] / (hi - lo)[ranged]
    assert margin.min() >= 0.10
    metrics, _ = compute(log)
    assert metrics["whole_run"]["axis_distance_mm"]["max"] < 0.01
