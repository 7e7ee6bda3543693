"""Contact sensing from joint torques: the momentum observer, the contact detector and the
lateral force at the opening (cjik.sensing), and the simulated Gen3 torque sensors
(cjik.sim.torques) — on an arm integrated with Pinocchio and in the shipped MuJoCo scene.

Tolerances are the measured values with a small margin (the measured value in each
comment); the observer runs at Δt = 1 ms with K_O = 50/s unless said otherwise.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.constraints.clearance import Clearance
from cjik.exceptions import InvalidInputError, ModelError, UnknownNameError
from cjik.experiments.build import build_loop
from cjik.sensing import (
    ContactDetector,
    ContactSensing,
    LateralForceEstimator,
    MomentumObserver,
    Thresholds,
    arm_joints,
    calibrate,
    measured_joints,
    plane_point,
    plate_frame,
)
from cjik.sim.disturbances import Disturbance
from cjik.sim.faults import Faults
from cjik.sim.scene import plate_axes
from cjik.sim.torques import (
    TorqueLog,
    TorqueSensors,
    contact_joint_torques,
    joint_torques,
    robot_bodies,
)

K_O = 50.0  # [1/s]
DT = 1e-3  # [s]: the physics step, the Gen3's 1 kHz
SIGMA = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05)  # [N·m] joints 1-4, 5-7
BODY = "spherical_wrist_1_link"
ARM = tuple(f"joint_{i}" for i in range(1, 8))


def observe(robot, q, qdot, tau, gain=K_O, rule="trapezoid"):
    """r_k for k = 1 … N−1 (the observer reset at sample 0)."""
    obs = MomentumObserver(robot, gain, DT, rule=rule)
    obs.reset(q[0], qdot[0])
    return np.array([obs.update(q[k], qdot[k], tau[k]) for k in range(1, len(q))])


def first_order(external, gain=K_O):
    """The discrete first-order response to the external torque held over each interval
    (row k: over (t_{k−1}, t_k]), rows 1 … N−1: the residual's exact target."""
    a = np.exp(-np.asarray(gain) * DT)
    out, state = [], np.zeros(external.shape[1])
    for row in external[1:]:
        state = a * state + (1.0 - a) * row
        out.append(state)
    return np.array(out)


# -- an arm integrated in continuous time (Pinocchio, RK4) ------------------------------------
def simulate(robot, duration, force=None, t_force=0.0, point=None, moving=True):
    """The full chain (flipper and chassis joints included) under a PD on sinusoids plus
    gravity, τ held over each 1 ms sample, RK4 in 4 substeps; the links alone (no armature).

    ``force``: a world force [N] at ``point`` of BODY from ``t_force`` on, τ_ext = J_pᵀ f
    held over each sample. Returns t, q, q̇, τ (the arm's), τ_ext (the arm's), per sample.
    """
    model = robot.model.copy()
    model.armature[:] = 0.0
    data = model.createData()
    q0 = robot.q_home.copy()
    nv = robot.nv
    rng = np.random.default_rng(3)
    amp = (0.3 if moving else 0.0) * rng.uniform(0.5, 1.0, nv)
    amp[robot.joint_names.index("flipper_height")] *= 0.05  # [m]
    omega = rng.uniform(0.8, 2.5, nv)
    M0 = np.diag(pin.crba(model, data, q0)).copy()
    kp, kd = M0 * 30.0**2, 2 * 0.7 * 30.0 * M0
    frame = robot.body_frame_id(BODY)
    arm = [robot.joint_index(n) for n in ARM]

    def external(q):
        if force is None:
            return np.zeros(nv)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        lever = data.oMf[frame].rotation @ point
        return (J[:3] - pin.skew(lever) @ J[3:]).T @ force

    def acc(q, v, tau):
        return pin.aba(model, data, q, v, tau)

    n = int(round(duration / DT)) + 1
    q, v = q0.copy(), np.zeros(nv)
    out = {k: np.zeros((n, nv)) for k in ("q", "v", "tau", "ext")}
    out["q"][0] = q
    for k in range(1, n):
        t = (k - 1) * DT
        qd, vd = q0 + amp * np.sin(omega * t), amp * omega * np.cos(omega * t)
        tau = pin.computeGeneralizedGravity(model, data, q) + kp * (qd - q) + kd * (vd - v)
        ext = external(q) if t >= t_force - 1e-12 else np.zeros(nv)
        h = DT / 4
        for _ in range(4):
            total = tau + ext
            k1q, k1v = v, acc(q, v, total)
            k2q, k2v = v + h / 2 * k1v, acc(q + h / 2 * k1q, v + h / 2 * k1v, total)
            k3q, k3v = v + h / 2 * k2v, acc(q + h / 2 * k2q, v + h / 2 * k2v, total)
            k4q, k4v = v + h * k3v, acc(q + h * k3q, v + h * k3v, total)
            q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        out["q"][k], out["v"][k], out["tau"][k], out["ext"][k] = q, v, tau, ext
    t = np.arange(n) * DT
    return t, out["q"], out["v"], out["tau"][:, arm], out["ext"][:, arm]


def test_arm_joints_and_subsets():
    robot = cjik.load_robot("rosi_gen3")
    assert arm_joints(robot) == ARM
    assert arm_joints(cjik.load_robot("rosi_gen3_10dof")) == ARM  # not the chassis joints
    names, index = measured_joints(robot, [7, "joint_2"])
    assert names == ("joint_7", "joint_2") and index.tolist() == [7, 2]
    with pytest.raises(UnknownNameError, match="joint_8"):
        measured_joints(robot, ["joint_8"])
    with pytest.raises(InvalidInputError, match="repeated"):
        measured_joints(robot, ["joint_2", 2])
    with pytest.raises(InvalidInputError):
        measured_joints(robot, [8])
    with pytest.raises(InvalidInputError):
        measured_joints(robot, [])


@pytest.mark.parametrize(
    ("name", "trapezoid", "euler"),
    [("rosi_gen3", 1.5e-5, 3e-3), ("rosi_gen3_10dof", 6e-5, 1e-2)],
)
def test_residual_vanishes_in_free_motion(name, trapezoid, euler):
    """Every joint moving (flipper and chassis too, their torques unmeasured): |r| ≤ 1.2e-5
    N·m with the trapezoid and 2.4e-3 N·m with the Euler rule on 8 DOF (torques up to
    16 N·m, speeds up to 1.0 rad/s), 4.9e-5 and 7.8e-3 N·m on 10 DOF (19 N·m, 1.4 rad/s)."""
    robot = cjik.load_robot(name)
    t, q, qdot, tau, ext = simulate(robot, 1.5)
    assert np.abs(qdot).max() > 0.5 and np.abs(tau).max() > 5.0  # a real motion
    r = observe(robot, q, qdot, tau)
    assert np.abs(r).max() < trapezoid
    r_euler = observe(robot, q, qdot, tau, rule="euler")
    assert np.abs(r_euler).max() < euler


def test_external_torque_first_order_response_and_force():
    """A force in the plate's plane at the opening's material point from t_a = 0.3 s: r
    follows τ_ext = J_pᵀ f with the first-order response of K_O (per joint: 25 … 91/s),
    and the force estimate recovers f."""
    robot = cjik.load_robot("rosi_gen3")
    constraint = cjik.InsertionConstraint(robot)  # F_r: the opening's centre at q_home
    point = constraint.point
    normal = constraint.pose(robot.q_home).rotation[:, 2]
    axes = plate_axes(normal)
    f = axes[:, :2] @ [3.0, -2.0]  # [N]
    gains = 1000.0 / np.array([40.0, 30.0, 25.0, 20.0, 16.0, 14.0, 11.0])  # 1/K: whole ms
    t_a = 0.3
    t, q, qdot, tau, ext = simulate(robot, 0.7, force=f, t_force=t_a, point=point, moving=False)
    r = observe(robot, q, qdot, tau, gain=gains)
    # against the response of the held external torque (exact up to integration): 4.1e-7
    assert np.abs(r - first_order(ext, gains)).max() < 6e-7
    # against K_O's exponential of the external torque: 4.1e-4 N·m for |τ_ext| ≤ 1.3 N·m
    # (the held arm yields a little under the push: τ_ext drifts by 1.9e-3 N·m)
    after = t[1:] - t_a  # the force acts over (t_a, t_a + Δt] first
    response = 1 - np.exp(-np.outer(np.clip(after, 0, None), gains))
    assert np.abs(ext).max() > 1.0
    assert np.abs(r - response * ext[1:]).max() < 5e-4
    # one time constant after the step, each joint is at 1 − 1/e of its τ_ext
    for i, gain in enumerate(gains):
        k = int(round((t_a + 1 / gain) / DT))
        if abs(ext[k, i]) > 0.1:
            assert r[k - 1, i] / ext[k, i] == pytest.approx(1 - math.exp(-1), abs=3e-4)  # 1.6e-4
    # the force, 10 time constants of the slowest joint after the step: 1.2e-4 N off (what
    # e^{-10} leaves of the slowest joint's response), 1.8e-5 rad of direction, both fits
    k = len(t) - 1
    for axial in (True, False):
        estimate = LateralForceEstimator(robot, BODY, point, normal, axial=axial).estimate(
            q[k], r[k - 1]
        )
        assert np.allclose(estimate.components, [3.0, -2.0], rtol=0, atol=2e-4)
        assert estimate.magnitude == pytest.approx(math.hypot(3.0, 2.0), abs=2e-4)
        assert estimate.direction == pytest.approx(math.atan2(-2.0, 3.0), abs=5e-5)
        assert abs(estimate.axial) < 1e-4 and estimate.damping == 0.0
        assert np.allclose(estimate.force, f, rtol=0, atol=2e-4)


def test_the_fast_residual_follows_a_touch_within_its_own_lag():
    """r_E (K_E = 800/s) on the same push: the held external torque's first-order response
    with K_E, so 5 ms after the step it is at 1 − e^{−4} = 98 % of τ_ext, where r (K_O =
    50/s) is at 1 − e^{−0.25} = 22 %; before the step both stay at the free-motion zero."""
    robot = cjik.load_robot("rosi_gen3")
    constraint = cjik.InsertionConstraint(robot)
    normal = constraint.pose(robot.q_home).rotation[:, 2]
    f = plate_axes(normal)[:, :2] @ [3.0, -2.0]
    t_a = 0.3
    t, q, qdot, tau, ext = simulate(robot, 0.4, force=f, t_force=t_a, point=constraint.point,
                                    moving=False)  # fmt: skip
    obs = MomentumObserver(robot, K_O, DT, estimate_gain=800.0)
    obs.reset(q[0], qdot[0])
    slow, fast = [], []
    for k in range(1, len(q)):
        slow.append(obs.update(q[k], qdot[k], tau[k]))
        fast.append(obs.fast_residual)
    slow, fast = np.array(slow), np.array(fast)
    assert np.abs(fast - first_order(ext, 800.0)).max() < 2e-6  # 1.2e-6: up to integration
    k = int(round((t_a + 0.005) / DT))  # row k − 1 is sample k
    big = np.abs(ext[k]) > 0.1
    assert np.allclose(fast[k - 1][big] / ext[k][big], 1 - math.exp(-4.0), atol=2e-5)  # 5e-6
    assert np.allclose(slow[k - 1][big] / ext[k][big], 1 - math.exp(-0.25), atol=2e-5)  # 2e-6
    with pytest.raises(InvalidInputError):
        MomentumObserver(robot, K_O, DT, estimate_gain=0.0)


# -- the MuJoCo scene: the paper's task ---------------------------------------------------------
@pytest.fixture(scope="module")
def paper_task():
    return cjik.load_task("paper_sine_x")


@pytest.fixture(scope="module")
def scene_model(paper_task):
    return build_loop(paper_task, duration=0.1).scene.model


@pytest.fixture(scope="module")
def free_run(paper_task, scene_model):
    """The paper's task (40 s, physics), sensors with the Gen3-like noise (seed 1)."""
    log = TorqueLog(TorqueSensors(scene_model, noise=SIGMA, seed=1))
    loop = build_loop(paper_task, faults=Faults(extra=(log,)))
    loop.run()
    return loop, log.record()


class Recorder(Disturbance):
    """Beside the torque log: MuJoCo's constraint force, the contacts' J_cᵀ f over every
    dof, and the sum of the contact forces on the robot (world) after each step."""

    def __init__(self, model):
        self.model, self.rows = model, []
        self.bodies = robot_bodies(model)

    def stepped(self, data):
        force, wrench = np.zeros(3), np.zeros(6)
        for i in range(data.ncon):
            contact = data.contact[i]
            if contact.efc_address < 0:
                continue
            mujoco.mj_contactForce(self.model, data, i, wrench)
            f = np.asarray(contact.frame).reshape(3, 3).T @ wrench[:3]
            for geom, sign in ((contact.geom2, 1.0), (contact.geom1, -1.0)):
                if self.bodies[self.model.geom_bodyid[geom]]:
                    force += sign * f
        mapped, _ = contact_joint_torques(self.model, data)
        self.rows.append((data.qfrc_constraint.copy(), mapped, force))


@pytest.fixture(scope="module")
def contact_run(paper_task, scene_model):
    """The controller believes the opening 45 mm off along the plate's u (40 mm of
    clearance for the wrist): it pushes the link into the rim from t = 0.18 s."""
    log = TorqueLog(TorqueSensors(scene_model, noise=SIGMA, seed=3))
    recorder = Recorder(scene_model)
    faults = Faults(opening_error=(0.045, 0.0, 0.0), opening_frame="plate", extra=(log, recorder))
    loop = build_loop(paper_task, duration=0.6, faults=faults)
    loop.run()
    constraint, mapped, force = (np.array(x) for x in zip(*recorder.rows, strict=True))
    return loop, log.record(), constraint, mapped, force


def test_sim_sensor_is_the_link_side_torque(free_run):
    """τ_s over each step equals Pinocchio's inverse dynamics of the links alone (no
    armature) at the step's start state and its acceleration (v_{k+1} − v_k)/h: 1.7e-13 N·m
    (torques up to 15 N·m); the readings carry the asked noise."""
    loop, rec = free_run
    assert rec.contacts.sum() == 0 and len(rec.t) == 40000
    model = loop.robot.model.copy()
    model.armature[:] = 0.0
    data = model.createData()
    arm = [loop.robot.joint_index(n) for n in ARM]
    worst = 0.0
    for k in range(1, len(rec.t)):
        qacc = (rec.qdot[k] - rec.qdot[k - 1]) / DT
        tau = pin.rnea(model, data, rec.q[k - 1], rec.qdot[k - 1], qacc)[arm]
        worst = max(worst, float(np.abs(tau - rec.tau_true[k]).max()))
    assert worst < 5e-13
    noise = rec.tau - rec.tau_true
    assert np.all(np.abs(noise.mean(axis=0)) < 4 * np.array(SIGMA) / math.sqrt(len(noise)))
    assert np.allclose(noise.std(axis=0), SIGMA, rtol=0.02)  # 40000 draws: 0.4 % expected


def test_sim_sensor_offset_drift_and_seed(scene_model):
    """Held at the home keyframe for 20 ms the reading is the links' gravity torque g(q), to
    8.9e-6 N·m of 15 (what the settling arm's M q̈ leaves); offset and drift add exactly;
    the noise repeats after reset()."""
    robot = cjik.load_robot()
    data = mujoco.MjData(scene_model)
    data.qpos[:] = robot.q_home
    data.ctrl[:] = scene_model.key("home").ctrl
    for _ in range(20):
        mujoco.mj_step(scene_model, data)
    exact = TorqueSensors(scene_model).true_torques(data)
    assert np.array_equal(joint_torques(scene_model, data), exact)
    g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), data.qpos)
    assert np.abs(g[1:]).max() > 10.0
    assert np.allclose(exact, g[1:], rtol=0, atol=1.5e-5)
    offset, drift = np.arange(7) * 0.1, np.linspace(-0.01, 0.01, 7)
    biased = TorqueSensors(scene_model, offset=offset, drift=drift)
    assert np.allclose(biased.read(data), exact + offset + drift * data.time, rtol=0, atol=1e-15)
    noisy = TorqueSensors(scene_model, noise=0.1, seed=5)
    first = [noisy.read(data) for _ in range(3)]
    noisy.reset()
    assert np.array_equal(first, [noisy.read(data) for _ in range(3)])
    assert not np.array_equal(first[0], first[1])


def test_mujoco_free_motion_residual(free_run):
    """The paper's task without noise: |r| ≤ 4.7e-4 N·m (trapezoid), 4.2e-4 (Euler rule, its
    largest at the start's servo transient) and 4.5e-6 N·m past the first 0.2 s."""
    loop, rec = free_run
    r = observe(loop.robot, rec.q, rec.qdot, rec.tau_true)
    assert np.abs(r).max() < 6e-4
    r_euler = observe(loop.robot, rec.q, rec.qdot, rec.tau_true, rule="euler")
    assert np.abs(r_euler).max() < 5e-4
    assert np.abs(r_euler[200:]).max() < 6e-6


def test_residual_matches_the_contact_forces(contact_run):
    """Pushed into the rim: the residual of the (noise-free) sensed torques equals the
    first-order response to J_cᵀ f of MuJoCo's contact forces to 8.1e-3 N·m (joint 2), for
    contact torques of 39, 39, 28 and 14 N·m on joints 1-4 at their peaks (joints 1 and 2
    push at their 39 N·m torque limit; 2.1e-4 of the largest); joints 6 and 7 feel no
    contact and their residual stays under 9.4e-4 N·m."""
    loop, rec, constraint, mapped, force = contact_run
    assert rec.contacts.sum() > 100
    # the contacts' J_cᵀ f (mj_contactForce, mj_jac) is MuJoCo's own constraint force:
    # 1.4e-14 N·m for 68 N·m (no joint limit or friction loss is active)
    assert np.abs(mapped - constraint).max() < 5e-13
    assert np.allclose(rec.external, mapped[:, 1:], rtol=0, atol=1e-12)
    r = observe(loop.robot, rec.q, rec.qdot, rec.tau_true)
    target = first_order(rec.external)
    peak = np.abs(target).max(axis=0)
    assert np.all(peak[:2] > 35.0) and peak[2] > 25.0 and peak[3] > 12.0
    assert np.all(peak[5:] == 0.0)
    error = np.abs(r - target).max(axis=0)
    assert error.max() < 1e-2 and np.all(error[5:] < 1e-3)


def test_force_estimate_at_the_rim(contact_run):
    """The lateral force from the residual against MuJoCo's contact forces (both through
    the same first-order response), every 5 ms of contact with more than 1 N: with the
    axial part fitted and the link's radius (35 mm), 8.6 % at most (median 3.7 %) and
    1.8° of direction; on the axis, 13 % (median 8.5 %) and 1.3°; the two-component fit
    is wrong by 70 % median, 39° of direction (the friction along the link, which MuJoCo
    puts as large as the lateral force, leaks into it)."""
    loop, rec, _, _, force = contact_run
    robot, scene = loop.robot, loop.scene
    axes = scene.plate_axes
    normal = axes[:, 2]
    r = observe(robot, rec.q, rec.qdot, rec.tau_true)
    true = first_order(force)
    k0 = int(np.argmax(rec.contacts > 0))
    point = plane_point(robot, rec.q[0], BODY, scene.opening_centre, normal)
    estimators = {
        "surface": LateralForceEstimator(robot, BODY, point, normal, radius=0.035),
        "axis": LateralForceEstimator(robot, BODY, point, normal),
        "plane": LateralForceEstimator(robot, BODY, point, normal, axial=False),
    }
    errors = {name: ([], []) for name in estimators}
    for k in range(k0, len(r), 5):
        lateral = axes[:, :2].T @ true[k - 1]
        if np.linalg.norm(lateral) < 1.0:
            continue
        here = plane_point(robot, rec.q[k], BODY, scene.opening_centre, normal)
        for name, estimator in estimators.items():
            e = estimator.estimate(rec.q[k], r[k - 1], point=here)
            rel, angle = errors[name]
            rel.append(np.linalg.norm(e.components - lateral) / np.linalg.norm(lateral))
            turn = e.direction - math.atan2(lateral[1], lateral[0])
            angle.append(abs(math.degrees(math.atan2(math.sin(turn), math.cos(turn)))))
    rel, angle = (np.array(x) for x in errors["surface"])
    assert len(rel) > 60
    assert rel.max() < 0.1 and np.median(rel) < 0.05 and angle.max() < 3.0
    rel, angle = (np.array(x) for x in errors["axis"])
    assert rel.max() < 0.2 and angle.max() < 3.0
    rel, angle = (np.array(x) for x in errors["plane"])
    assert np.median(rel) > 0.5 and np.median(angle) > 20.0


@pytest.fixture(scope="module")
def thresholds(free_run):
    loop, rec = free_run
    return calibrate(observe(loop.robot, rec.q, rec.qdot, rec.tau), margin=1.5)


def test_detector_no_false_alarm_and_detects_the_contact(
    free_run, contact_run, thresholds, scene_model
):
    """Calibrated on the paper's task with σ = 0.1 / 0.05 N·m (the residual's noise:
    0.016 / 0.008 N·m rms, peaks 0.07 / 0.037): no detection on another run (another noise
    draw: MuJoCo is deterministic, so a second run differs by its noise alone); the push
    into the rim is detected on the first sample with a contact (delay 0 ms: the impact
    gives 10 N·m at once)."""
    loop, rec = free_run
    assert np.all(thresholds.on < 0.12) and np.all(thresholds.on[4:] < 0.06)
    other = TorqueSensors(scene_model, noise=SIGMA, seed=2)
    tau = np.array([other.corrupt(x, t) for x, t in zip(rec.tau_true, rec.t, strict=True)])
    detector = ContactDetector(thresholds)
    detections = [detector.update(x) for x in observe(loop.robot, rec.q, rec.qdot, tau)]
    assert not any(detections) and detector.first_detection is None

    loop, rec, *_ = contact_run
    detector = ContactDetector(thresholds)
    for x in observe(loop.robot, rec.q, rec.qdot, rec.tau):
        detector.update(x)
    assert detector.first_detection is not None
    contact = int(np.argmax(rec.contacts > 0))  # record row: the step ending at rec.t[row]
    detected = detector.first_detection + 1  # residual k − 1 is the sample after step k
    assert 0 <= rec.t[detected] - rec.t[contact] <= DT + 1e-9
    assert detector.contact  # and the arm is still pushed at the end


class Push(Disturbance):
    """A world force ramp·(t − t0)·direction at the opening's point of the link, through
    ``xfrc_applied`` (set after each step for the next one; the sensors do not read it);
    records the J_pᵀ f it applies over each next step."""

    def __init__(self, model, point, direction, ramp, t0):
        self.model, self.point, self.direction = model, point, direction
        self.ramp, self.t0 = ramp, t0
        self.body = model.body(BODY).id
        self.applied = []

    def stepped(self, data):
        f = self.direction * max(0.0, self.ramp * (data.time - self.t0))
        pos = data.xpos[self.body] + data.xmat[self.body].reshape(3, 3) @ self.point
        data.xfrc_applied[self.body, :3] = f
        data.xfrc_applied[self.body, 3:] = np.cross(pos - data.xipos[self.body], f)
        jac = np.zeros((3, self.model.nv))
        mujoco.mj_jac(self.model, data, jac, None, pos, self.body)
        self.applied.append(jac.T @ f)


def test_smallest_force_detected(paper_task, scene_model, thresholds):
    """A lateral force growing at 1 N/s at the opening from t = 1 s, during the paper's task
    with the noise: the residual (noise-free sensors) follows J_pᵀ f to 4.7e-4 N·m (the
    start transient's), and the detector fires at 0.20 N (0°, along u), 0.36 N (90°) and
    0.35 N (61°, the direction the thresholds see least). The force whose torque alone
    crosses a threshold is 0.24, 0.42 and 0.49 N; the noise brings the crossing earlier
    (seeds 8, 9: 0.19-0.23, 0.41-0.43, 0.44-0.47 N), the filter's lag later by ≤ ramp/K_O."""
    loop = build_loop(paper_task, duration=0.1)
    robot, scene = loop.robot, loop.scene
    normal = scene.plate_axes[:, 2]
    point = plane_point(robot, robot.q_home, BODY, scene.opening_centre, normal)
    J = LateralForceEstimator(robot, BODY, point, normal).jacobian(robot.q_home)[:, 1:]
    P = scene.plate_axes[:, :2]

    def alone(angle):  # the force whose torque alone reaches a threshold [N]
        return 1.0 / np.max(np.abs(J.T @ P @ [math.cos(angle), math.sin(angle)]) / thresholds.on)

    angles = np.radians(np.arange(0, 360))
    worst = angles[int(np.argmax([alone(a) for a in angles]))]
    assert 0.23 < alone(0.0) < 0.25 and 0.47 < alone(worst) < 0.50
    for angle in (0.0, math.pi / 2, worst):
        log = TorqueLog(TorqueSensors(scene_model, noise=SIGMA, seed=7), external=False)
        push = Push(scene_model, point, P @ [math.cos(angle), math.sin(angle)], 1.0, 1.0)
        run = build_loop(paper_task, duration=1.8, faults=Faults(extra=(log, push)))
        run.run()
        rec = log.record()
        applied = np.vstack([np.zeros(robot.nv), push.applied[:-1]])[:, 1:]
        r = observe(robot, rec.q, rec.qdot, rec.tau_true)
        assert np.abs(r - first_order(applied)).max() < 6e-4
        detector = ContactDetector(thresholds)
        for x in observe(robot, rec.q, rec.qdot, rec.tau):
            detector.update(x)
        assert detector.first_detection is not None
        force = rec.t[detector.first_detection + 1] - 1.0  # [N] at 1 N/s from t = 1 s
        assert 0.6 * alone(angle) < force <= alone(angle) + 1.0 / K_O


def test_calibration_and_hysteresis():
    rng = np.random.default_rng(0)
    free = rng.normal([0.3, -0.2], [0.01, 0.02], size=(5000, 2))  # offsets 0.3, −0.2 N·m
    th = calibrate(free, margin=1.5, release=0.5)
    assert np.allclose(th.offset, [0.3, -0.2], atol=1e-3)
    assert np.allclose(th.on, 1.5 * np.abs(free - free.mean(0)).max(0))
    assert np.allclose(th.off, 0.5 * th.on)
    detector = ContactDetector(th)
    assert not any(detector.update(x) for x in free)  # the calibration run itself: never
    o, on, off = th.offset[0], th.on[0], th.off[0]
    levels = [o + 1.01 * on, o + 0.9 * on, o + 1.01 * off, o + 0.99 * off, o + 0.9 * on]
    states = [detector.update([x, th.offset[1]]) for x in levels]
    assert states == [True, True, True, False, False]
    assert detector.first_detection == len(free)
    assert detector.level([o - 2 * on, th.offset[1]]).tolist() == pytest.approx([2.0, 0.0])
    # offset tracking takes up a slow drift while free, frozen in contact
    tracking = ContactDetector(th, offset_time=5.0, dt=DT)
    drift = [np.array([0.3 + 0.005 * k * DT, -0.2]) for k in range(20000)]  # 5e-3 N·m/s: lag 0.025
    assert not any(tracking.update(x) for x in drift)
    assert any(ContactDetector(th).update(x) for x in drift)  # without it: a false alarm


def test_plate_frame_matches_the_scene():
    rng = np.random.default_rng(1)
    for n in rng.normal(size=(20, 3)):
        assert np.allclose(plate_frame(n), plate_axes(n), atol=1e-15)
    assert np.allclose(plate_frame([1, 0, 0])[:, 0], [0, 1, 0])


def test_bad_inputs(scene_model):
    robot = cjik.load_robot()
    q, v = robot.q_home, np.zeros(robot.nv)
    for gain in (0.0, -1.0, np.nan, [1.0, 2.0], "5"):
        with pytest.raises(InvalidInputError):
            MomentumObserver(robot, gain, DT)
    for dt in (0.0, -1e-3, np.inf):
        with pytest.raises(InvalidInputError):
            MomentumObserver(robot, K_O, dt)
    with pytest.raises(InvalidInputError, match="rule"):
        MomentumObserver(robot, K_O, DT, rule="simpson")
    obs = MomentumObserver(robot, K_O, DT)
    with pytest.raises(InvalidInputError, match="reset"):
        obs.update(q, v, np.zeros(7))
    obs.reset(q, v)
    for bad in ((np.full(8, np.nan), v, np.zeros(7)), (q, v[:7], np.zeros(7)), (q, v, np.zeros(8))):
        with pytest.raises(InvalidInputError):
            obs.update(*bad)
    with pytest.raises(InvalidInputError):
        obs.update(q, v, [0, 0, 0, np.inf, 0, 0, 0])
    for residuals, kwargs in (
        (np.zeros(10), {}),
        (np.full((10, 2), np.nan), {}),
        (np.ones((1, 2)), {}),
        (np.random.default_rng(0).normal(size=(10, 2)), {"margin": 0.9}),
        (np.random.default_rng(0).normal(size=(10, 2)), {"release": 1.0}),
        (np.random.default_rng(0).normal(size=(10, 2)), {"skip": -1}),
        (np.zeros((10, 2)), {}),  # a zero threshold
    ):
        with pytest.raises(InvalidInputError):
            calibrate(residuals, **kwargs)
    assert calibrate(np.zeros((10, 2)), floor=0.1).on.tolist() == [0.1, 0.1]
    with pytest.raises(InvalidInputError):
        Thresholds(on=[1.0, 1.0], off=[1.0, 0.5], offset=[0.0, 0.0])
    detector = ContactDetector(Thresholds(on=[1.0], off=[0.5], offset=[0.0]))
    with pytest.raises(InvalidInputError):
        detector.update([1.0, 2.0])
    with pytest.raises(InvalidInputError):
        detector.update([np.nan])
    with pytest.raises(InvalidInputError):
        ContactDetector(Thresholds(on=[1.0], off=[0.5], offset=[0.0]), offset_time=1.0)
    normal = [0.0, 0.0, 1.0]
    with pytest.raises(InvalidInputError):
        LateralForceEstimator(robot, BODY, [0, 0, -0.05], [0.0, 0.0, 0.0])
    with pytest.raises(UnknownNameError):
        LateralForceEstimator(robot, "wrist", [0, 0, -0.05], normal)
    estimator = LateralForceEstimator(robot, BODY, [0, 0, -0.05], normal)
    with pytest.raises(InvalidInputError):
        estimator.estimate(q, np.full(7, np.nan))
    with pytest.raises(InvalidInputError):
        estimator.estimate(q, np.zeros(6))
    for kwargs in ({"noise": -0.1}, {"offset": [0.0, 1.0]}, {"drift": np.nan}):
        with pytest.raises(InvalidInputError):
            TorqueSensors(scene_model, **kwargs)
    with pytest.raises(ModelError):
        TorqueSensors(scene_model, ["joint_9"])


def test_sensors_need_physics_and_a_supported_integrator(paper_task, scene_model):
    log = TorqueLog(TorqueSensors(scene_model))
    loop = build_loop(paper_task, duration=0.1, mode="kinematic", faults=Faults(extra=(log,)))
    with pytest.raises(InvalidInputError, match="physics"):
        loop.run()
    rk4 = mujoco.MjModel.from_xml_string(
        '<mujoco><option integrator="RK4"/><worldbody><body><joint name="joint_1"/>'
        '<geom size="0.1" mass="1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ModelError, match="RK4"):
        TorqueSensors(rk4)


def test_a_strong_residual_is_placed_where_it_is_explained():
    """The candidate places are the capsules the model puts within candidate_margin of the
    rim; a residual that a capsule beyond that margin explains better by more than the
    thresholds' norm (the model's plate off: l_f 5 % long in physics) is placed there —
    the force on it recovered to 1e-9 and the back-off direction its own — while the same
    residual at noise level stays at the model's nearest capsule."""
    robot = cjik.load_robot()
    q = robot.q_home
    c = cjik.InsertionConstraint(robot)
    c.engage(q)
    clearance = Clearance(robot, constraint=c)
    th = Thresholds(on=[0.3] * 7, off=[0.15] * 7, offset=[0.0] * 7)
    sensing = ContactSensing(robot, c, th, DT, clearance=clearance)
    near = clearance.closest_each(q)
    nearest = min(n.distance for n in near)
    far = [k for k, n in enumerate(near) if n.distance > nearest + sensing.candidate_margin]
    assert far, [n.distance for n in near]
    axes = sensing.plate()
    checked = 0
    for k in far:
        cap = clearance.capsules[k]
        pose = robot.placements(q, robot.model.createData()).oMf[robot.body_frame_id(cap.body)]
        local = np.asarray(pose.rotation).T @ (near[k].surface_point - np.asarray(pose.translation))
        est = LateralForceEstimator(robot, cap.body, local, axes[:, 2], u=axes[:, 0])
        J = est.jacobian(q)[:, est.index]
        if np.linalg.svd(J.T @ axes[:, :2], compute_uv=False)[-1] < 0.05:
            continue  # (the measured joints barely see a lateral force there)
        force = 40.0 * axes[:, 0] + 15.0 * axes[:, 1]  # [N], in the plate
        r = J.T @ force
        sensing.observer._r[:] = sensing.observer._fast[:] = r  # (the residuals, as measured)
        got = sensing.estimate(q)
        assert np.allclose(got.force, force, atol=1e-9 * 40.0), (cap.body, got.force)
        assert np.allclose(got.point, near[k].surface_point, atol=1e-12)
        expected = sensing._in_plate(near[k].direction)  # (None: the rim's face is nearest)
        assert (sensing.away is None) if expected is None else np.allclose(sensing.away, expected)
        weak = r * (0.2 / np.linalg.norm(r))  # below the thresholds' norm: noise level
        sensing.observer._r[:] = sensing.observer._fast[:] = weak
        got = sensing.estimate(q)
        inside = [j for j, n in enumerate(near) if n.distance <= nearest + sensing.candidate_margin]
        assert any(np.allclose(got.point, near[j].surface_point, atol=1e-9) for j in inside)
        checked += 1
    assert checked >= 1
