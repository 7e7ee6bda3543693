"""cjik.integrations.mink: the insertion constraint in mink.solve_ik, posed as cjik's QP, gives its θ̇."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

import cjik
import cjik.integrations.mink as cm
from cjik.constraints.opening import OpeningConstraint
from cjik.limits import step_bounds
from cjik.solvers import Status
from cjik.testing import numerical_jacobian

DT = 0.025
K = 10.0  # drift_gain [1/s]; mink gain = K * DT
LAMBDA = 1e-10  # cjik's damping λ = mink's damping after the Δq = θ̇ dt scaling
TWIST_SCALE = np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.2])
EXACT = {"daqp": {"primal_tol": 1e-12}, "quadprog": {}}


@pytest.fixture(scope="module")
def mj_model(robot) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(robot.mjcf_path))


def engage_displaced(c, q, offset):
    oMr = c.pose(q)
    c.engage(q, opening=oMr.translation - oMr.rotation @ np.array([offset[0], offset[1], 0.0]))


def mink_qdot(model, robot, c, q, twist, solver, limits=None, weights=None, **settings):
    """θ̇ from mink.solve_ik posed as cjik's QP (see cjik.integrations.mink's module docstring)."""
    configuration = mink.Configuration(model, q)
    insertion = cm.InsertionTask.from_drift_gain(c, K, DT)
    tasks = [
        cm.TwistTask(robot, weights).set_twist(twist, DT),
        insertion,
    ]  # soft copy: zero on A Δq = −αc
    return mink.solve_ik(
        configuration,
        tasks,
        DT,
        solver,
        damping=LAMBDA,
        limits=[cm.StepBoundsLimit(robot)] if limits is None else limits,
        constraints=[insertion],
        **settings,
    )


def sample(robot, rng, i):
    """Configurations at the range ends, inside, and with the flipper near α = 0; small and
    large commands; half with a displaced opening."""
    q = robot.random_configuration(rng, margin=0.0 if i % 3 == 0 else 0.05)
    if i % 4 == 0:
        q[robot.flipper_index] = robot.flipper.length * np.cos(np.radians(rng.uniform(2.0, 20.0)))
    twist = rng.normal(size=6) * TWIST_SCALE * (0.2 if i % 2 else 5.0)
    offset = rng.normal(size=2) * 5e-4 if i % 5 < 2 else np.zeros(2)
    return q, twist, offset


@pytest.mark.parametrize("solver", list(EXACT))
def test_mink_gives_cjik_qp_speeds(solver, robot, mj_model, rng):
    """mink solves the velocity-level problem (A θ̇ = −k c, no discrete-time correction):
    cjik's QP with ``discrete=False`` is the same problem. Measured over these 120 samples:
    worst gap 1.2e-11 relative to max(1, |θ̇|) with daqp and with quadprog (median ~1e-14);
    the bar is 1e-10.
    """
    c = cjik.InsertionConstraint(robot)
    weights = np.array([1.0, 2.0, 0.5, 0.1, 0.3, 1.5])  # mink cost = √w
    plain = cjik.make_solver("qp", robot, c, drift_gain=K, damping=LAMBDA, discrete=False)
    weighted = cjik.make_solver(
        "qp", robot, c, drift_gain=K, damping=LAMBDA, discrete=False, weights=weights
    )
    limited = flipper_limited = 0
    worst = 0.0  # max |v − θ̇| / max(1, |θ̇|) over the samples
    for i in range(120):
        q, twist, offset = sample(robot, rng, i)
        engage_displaced(c, q, offset)
        w = weights if i % 7 < 3 else None
        sol = (plain if w is None else weighted).solve(q, twist, DT)
        assert sol.status in (Status.OK, Status.LIMITED, Status.SINGULAR), sol.message
        v = mink_qdot(mj_model, robot, c, q, twist, solver, weights=w, **EXACT[solver])
        gap = np.max(np.abs(v - sol.qdot)) / max(1.0, np.max(np.abs(sol.qdot)))
        worst = max(worst, gap)
        assert gap <= 1e-10, (i, gap)
        lower, upper = step_bounds(robot, q, DT)
        assert np.all(v <= upper + 1e-12) and np.all(v >= lower - 1e-12)  # mink: no clipping
        assert np.all(sol.qdot <= upper) and np.all(sol.qdot >= lower)
        limited += sol.status is Status.LIMITED
        flipper_limited += "flipper_height" in sol.active_bounds
    print(f"mink [{solver}] vs cjik qp (discrete=False): worst relative gap {worst:.2e}")
    assert limited > 40 and flipper_limited > 5


def test_mink_native_limits_plus_flipper_limit_equal_step_bounds(robot, mj_model, rng):
    """mink's VelocityLimit + ConfigurationLimit (gain 1) + FlipperSpeedLimit: cjik's bounds."""
    arm = {
        n: robot.velocity_limits[i]
        for i, n in enumerate(robot.joint_names)
        if i != robot.flipper_index
    }
    native = [
        mink.VelocityLimit(mj_model, arm),
        mink.ConfigurationLimit(mj_model, gain=1.0),
        cm.FlipperSpeedLimit(robot),
    ]
    c = cjik.InsertionConstraint(robot)
    for i in range(40):
        q, twist, offset = sample(robot, rng, i)
        q = np.clip(q, *(np.nan_to_num(x, posinf=10, neginf=-10) for x in robot.position_limits))
        engage_displaced(c, q, offset)
        ours = mink_qdot(mj_model, robot, c, q, twist, "daqp", primal_tol=1e-12)
        theirs = mink_qdot(mj_model, robot, c, q, twist, "daqp", limits=native, primal_tol=1e-12)
        assert np.max(np.abs(ours - theirs)) <= 1e-9 * max(1.0, np.max(np.abs(ours)))


def test_insertion_task_error_jacobian_and_gain(robot, mj_model, rng):
    c = cjik.InsertionConstraint(robot)
    task = cm.InsertionTask.from_drift_gain(c, K, DT)
    assert task.gain == pytest.approx(K * DT)
    for _ in range(10):
        q = robot.random_configuration(rng, margin=0.05)
        c.reset()
        configuration = mink.Configuration(mj_model, q)
        J = task.compute_jacobian(configuration)  # engages at q: F_r at the opening
        assert np.allclose(task.compute_error(configuration), 0.0, atol=1e-15)
        assert np.allclose(J, c.jacobian(q), atol=1e-15)
        assert np.allclose(J, numerical_jacobian(c.error, q), atol=1e-7)  # A = ∂c/∂q while p_r = o
        engage_displaced(c, q, rng.normal(size=2) * 1e-3)
        assert np.allclose(task.compute_error(configuration), c.error(q), atol=1e-15)
        v = mink_qdot(mj_model, robot, c, q, np.zeros(6), "daqp", primal_tol=1e-12)
        assert np.allclose(c.jacobian(q) @ v, -K * c.error(q), atol=1e-9)  # A θ̇ = −k c


def test_opening_constraint_in_mink(robot, mj_model):
    """The sliding point's exact Jacobian goes through; an opening off the link raises."""
    q = robot.q_home
    c = OpeningConstraint(robot)
    oMr = c.pose(q)
    c.engage(q, opening=oMr.translation + oMr.rotation @ np.array([0.003, -0.002, 0.04]))
    task = cm.InsertionTask(c, gain=K * DT)
    configuration = mink.Configuration(mj_model, q)
    assert np.allclose(
        task.compute_jacobian(configuration), numerical_jacobian(c.error, q), atol=1e-7
    )
    c.engage(q, opening=robot.forward(q).oMf[c.frame_id].act(np.array([0.0, 0.0, -0.2])))
    with pytest.raises(cjik.SolverError, match="beyond the end"):
        task.compute_error(configuration)


def test_scene_with_extra_joint(robot, mj_model, rng):
    """The tasks find the robot's joints by name in a bigger model; other dofs stay at rest."""
    spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    body = spec.worldbody.add_body(name="door", pos=[2.0, 0.0, 0.5])
    body.add_joint(name="door_hinge", type=mujoco.mjtJoint.mjJNT_HINGE)
    body.add_geom(size=[0.05, 0.0, 0.0])
    scene = spec.compile()
    assert scene.nv == robot.nv + 1
    c = cjik.InsertionConstraint(robot)
    q, twist, offset = sample(robot, rng, 1)
    engage_displaced(c, q, offset)
    plain = mink_qdot(mj_model, robot, c, q, twist, "daqp", primal_tol=1e-12)
    qs = np.zeros(scene.nq)
    qs[: robot.nq] = q
    qs[-1] = 0.3
    v = mink_qdot(scene, robot, c, qs, twist, "daqp", primal_tol=1e-12)
    assert np.allclose(v[: robot.nv], plain, atol=1e-12) and abs(v[-1]) <= 1e-12


def test_misuse(robot, mj_model):
    c = cjik.InsertionConstraint(robot)
    with pytest.raises(
        cjik.InvalidInputError, match=r"gain = drift_gain \* dt must be in \[0, 1\]"
    ):
        cm.InsertionTask.from_drift_gain(c, 100.0, DT)
    with pytest.raises(cjik.InvalidInputError, match="gain"):
        cm.InsertionTask(c, gain=-0.1)
    with pytest.raises(cjik.InvalidInputError, match="InsertionConstraint"):
        cm.InsertionTask("hole")
    with pytest.raises(cjik.InvalidInputError, match="weights must be > 0"):
        cm.TwistTask(robot, weights=[1, 1, 1, 0, 1, 1])
    with pytest.raises(cjik.InvalidInputError, match="set_twist"):
        cm.TwistTask(robot).compute_error(mink.Configuration(mj_model))
    with pytest.raises(cjik.InvalidInputError, match="twist has non-finite"):
        cm.TwistTask(robot).set_twist([np.nan, 0, 0, 0, 0, 0], DT)
    other = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint name='j' type='hinge'/><geom size='0.1'/></body>"
        "</worldbody></mujoco>"
    )
    with pytest.raises(cjik.InvalidInputError, match="lacks the robot's joints"):
        cm.InsertionTask(c).compute_jacobian(mink.Configuration(other))


def test_no_shadowing():
    """cjik/mink.py imports the third-party mink, not itself."""
    assert cm.mink is mink and mink.__name__ == "mink" and cm.__name__ == "cjik.integrations.mink"
    assert issubclass(cm.InsertionTask, mink.Task) and issubclass(cm.StepBoundsLimit, mink.Limit)
