"""The constrained-Jacobian solver: exactness, the paper's leak for m < 6, drift, limits."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import mj_model, random_configurations

import cjik
from cjik.solvers import Status


def mujoco_lateral_speed(robot, constraint, q, qdot):
    """Lateral speed of F_r in F_r axes from MuJoCo's own point Jacobian (mj_jac)."""
    m = mj_model(robot)
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    bid = m.body(constraint.body).id
    R_body = d.xmat[bid].reshape(3, 3)
    R_r = R_body @ constraint.rotation
    point = d.xpos[bid] + R_body @ constraint.point
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, None, point, bid)
    v = R_r.T @ (jacp @ qdot)
    return v[:2]


@pytest.mark.parametrize("name", ["cj", "cj-paper"])
def test_lateral_speed_zero_and_twist_exact(name, robot, rng):
    """500 random configurations and commands, drift_gain = 0, the paper's default split."""
    c = cjik.InsertionConstraint(robot)
    solver = cjik.make_solver(name, robot, c, drift_gain=0.0, on_limit="report")  # the law
    checked_twist = 0
    for q in random_configurations(robot, rng, 500):
        c.reset()
        twist = rng.normal(size=6) * np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.2])
        sol = solver.solve(q, twist, 0.025)
        if sol.status is Status.SINGULAR and sol.rank < 0:
            continue  # A itself singular: zero output
        scale = np.linalg.norm(twist)
        lateral = mujoco_lateral_speed(robot, c, q, sol.qdot)
        assert np.max(np.abs(lateral)) <= 1e-9 * scale
        assert np.all(np.isfinite(sol.qdot))
        if sol.sigma_min > 1e-2:  # well conditioned: cond(J_r) below about 200
            assert np.max(np.abs(sol.twist_error)) <= 1e-9 * scale
            checked_twist += 1
    assert checked_twist > 200


def test_paper_variant_leaks_for_m_below_6(robot, rng):
    """Insertion point on forearm_link: m = 5, J_0a is 6×5; eq. 12 is not exact (trap 1)."""
    c = cjik.InsertionConstraint(robot, "forearm_link", [0.0, -0.15, 0.0])
    assert c.m == 5
    paper = cjik.make_solver("cj-paper", robot, c, drift_gain=0.0)
    exact = cjik.make_solver("cj", robot, c, drift_gain=0.0)
    leaks = []
    for q in random_configurations(robot, rng, 50):
        twist = rng.normal(size=6) * 0.05
        sp, se = paper.solve(q, twist, 0.025), exact.solve(q, twist, 0.025)
        lat_paper = np.linalg.norm(mujoco_lateral_speed(robot, c, q, sp.qdot))
        lat_exact = np.linalg.norm(mujoco_lateral_speed(robot, c, q, se.qdot))
        assert lat_exact <= 1e-9 * np.linalg.norm(twist)
        leaks.append(lat_paper / np.linalg.norm(twist))
        if lat_paper > 1e-6:
            assert sp.status is Status.CONSTRAINT_VIOLATED
    assert np.median(leaks) > 1e-3  # a real leak, not round-off


def test_variants_agree_when_m_is_6(robot, rng):
    c = cjik.InsertionConstraint(robot)
    a = cjik.make_solver("cj", robot, c, drift_gain=0.0, on_limit="report")
    b = cjik.make_solver("cj-paper", robot, c, drift_gain=0.0)
    for q in random_configurations(robot, rng, 30):
        twist = rng.normal(size=6) * 0.05
        sa, sb = a.solve(q, twist, 0.025), b.solve(q, twist, 0.025)
        if min(sa.sigma_min, sb.sigma_min) > 1e-2:
            assert np.allclose(sa.qdot, sb.qdot, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", ["cj", "cj-paper"])
def test_drift_feedback_decays_exponentially(name, robot):
    """Opening displaced from F_r; with ū = 0 the offset decays as e^(-k t) (kinematic loop)."""
    k, dt = 4.0, 0.001
    c = cjik.InsertionConstraint(robot)
    q = robot.q_home.copy()
    oMr = c.pose(q)
    c0 = np.array([0.002, -0.001])
    c.engage(q, opening=oMr.translation - oMr.rotation @ np.array([c0[0], c0[1], 0.0]))
    solver = cjik.make_solver(name, robot, c, drift_gain=k)
    for step in range(1, 501):
        sol = solver.solve(q, np.zeros(6), dt)
        q = q + sol.qdot * dt
        if step % 100 == 0:
            t = step * dt
            # forward Euler of ċ = -k c, to first order in the small offset
            expected = c0 * (1 - k * dt) ** step
            assert np.allclose(c.error(q), expected, atol=1e-2 * np.linalg.norm(c0))
            assert np.linalg.norm(c.error(q)) == pytest.approx(
                np.linalg.norm(c0) * np.exp(-k * t), rel=0.01
            )


def test_limits_report_scale_clip(robot):
    c = cjik.InsertionConstraint(robot)
    q = robot.q_home
    fast = np.array([2.0, -1.0, 0.5, 0.0, 0.0, 0.0])  # far beyond what the joints can do
    assert cjik.make_solver("cj", robot, c).on_limit == "scale"  # the default keeps the bounds
    assert cjik.make_solver("cj-paper", robot, c).on_limit == "report"  # the literal law
    rep = cjik.make_solver("cj", robot, c, on_limit="report", discrete=False).solve(q, fast, 0.025)
    assert rep.status is Status.LIMITS_EXCEEDED and rep.bound_violation > 0.1
    assert "leaves" in rep.message
    c.reset()
    sc = cjik.make_solver("cj", robot, c, on_limit="scale", discrete=False).solve(q, fast, 0.025)
    assert sc.status is Status.LIMITED
    assert sc.bound_violation <= 1e-12 and sc.constraint_residual <= 1e-12
    # with no drift target, scaling keeps the direction of the motion
    assert np.allclose(sc.qdot / np.linalg.norm(sc.qdot), rep.qdot / np.linalg.norm(rep.qdot))
    c.reset()
    sd = cjik.make_solver("cj", robot, c).solve(q, fast, 0.025)
    assert sd.status is Status.LIMITED and sd.bound_violation <= 1e-12
    assert sd.discrete_residual <= 5e-8  # the position-level promise, met inside the bounds
    c.reset()
    cl = cjik.make_solver("cj", robot, c, on_limit="clip").solve(q, fast, 0.025)
    assert cl.bound_violation <= 1e-12
    assert cl.status is Status.CONSTRAINT_VIOLATED and cl.constraint_residual > 1e-4


def test_zero_twist_gives_zero_speed(robot):
    c = cjik.InsertionConstraint(robot)
    sol = cjik.make_solver("cj", robot, c).solve(robot.q_home, np.zeros(6), 0.025)
    assert sol.ok and np.allclose(sol.qdot, 0, atol=1e-14)


def test_singular_A_gives_safe_zero(robot):
    """At the stretched-up posture the wrist's lateral motion is degenerate for some points."""
    c = cjik.InsertionConstraint(robot, "shoulder_link", [0.0, 0.0, 0.0], axes="xyz")
    q = np.zeros(robot.nv)
    q[0] = 0.15
    sol = cjik.make_solver("cj", robot, c).solve(q, [0.01, 0, 0, 0, 0, 0], 0.025)
    assert sol.status is Status.SINGULAR and np.all(sol.qdot == 0)
    assert "singular" in sol.message


def test_near_singular_J_r_is_damped_not_nan(robot):
    c = cjik.InsertionConstraint(robot)
    q = np.zeros(robot.nv)
    q[0] = 0.15
    q[2] = 1e-7  # arm stretched straight up: J_r loses rank
    sol = cjik.make_solver("cj", robot, c).solve(q, [0.01, 0.01, 0, 0, 0, 0.1], 0.025)
    assert np.all(np.isfinite(sol.qdot))
    assert sol.status in (Status.SINGULAR, Status.LIMITS_EXCEEDED)


def test_register_own_solver(robot):
    class Frozen(cjik.Solver):
        def _solve(self, step):
            return self._zero(Status.OK, "never moves")

    cjik.register_solver("frozen-test", lambda r, c, **kw: Frozen(r, c, **kw), overwrite=True)
    assert "frozen-test" in cjik.available_solvers()
    sol = cjik.make_solver("frozen-test", robot, cjik.InsertionConstraint(robot)).solve(
        robot.q_home, np.zeros(6), 0.01
    )
    assert np.all(sol.qdot == 0) and sol.message == "never moves"
