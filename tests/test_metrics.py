"""Metrics from MuJoCo's state against hand-computed cases (cjik.experiments.metrics)."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.experiments import metrics
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import load_task
from cjik.sim.log import RunLog
from cjik.sim.scene import build_scene


def Rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def Ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_zyz_euler_round_trip(rng):
    for _ in range(200):
        a, g = rng.uniform(-math.pi, math.pi, 2)
        b = rng.uniform(0.01, math.pi - 0.01)
        angles = metrics.zyz_euler(Rz(a) @ Ry(b) @ Rz(g))
        assert np.allclose(angles, [a, b, g], atol=1e-9)


def test_zyz_euler_singular_cases():
    assert np.allclose(metrics.zyz_euler(Rz(0.3)), [0.0, 0.0, 0.3])
    R = Rz(0.2) @ Ry(math.pi) @ Rz(0.5)
    alpha, beta, gamma = metrics.zyz_euler(R)
    assert alpha == 0.0 and beta == pytest.approx(math.pi)
    assert np.allclose(Rz(alpha) @ Ry(beta) @ Rz(gamma), R, atol=1e-12)


def test_zyz_of_the_error_itself_is_singular_at_identity():
    """Why Fig. 7 is read as ZYZ(R_d) − ZYZ(R): ZYZ(RᵀR_d) of a tiny error is not small."""
    tiny = pin.exp3(np.array([1e-5, 0.0, 0.0]))  # 0.00057° about x
    assert abs(metrics.zyz_euler(tiny)[0]) == pytest.approx(math.pi / 2, abs=1e-6)
    R = Rz(0.4) @ Ry(1.2) @ Rz(-0.7)  # away from β = 0, as at home (β ≈ 87°)
    diff = metrics.wrap_angle(metrics.zyz_euler(R @ tiny) - metrics.zyz_euler(R))
    assert np.max(np.abs(diff)) < 3e-5


def test_wrap_angle():
    assert np.allclose(
        metrics.wrap_angle([0.0, math.pi, -math.pi, 3 * math.pi / 2, 2 * math.pi + 0.1]),
        [0.0, math.pi, math.pi, -math.pi / 2, 0.1],
    )


@pytest.fixture(scope="module")
def scene(robot):
    return build_scene(robot, robot.q_home, cjik.InsertionConstraint(robot))


def _log(robot, scene, q, qdot, p_des, R_des, t, qdot_cmd=None, opening=None) -> RunLog:
    n = len(t)
    flipper = robot.flipper
    return RunLog(
        t=np.asarray(t, float),
        q=np.tile(q, (n, 1)),
        qdot=np.tile(qdot, (n, 1)),
        q_measured=np.tile(q, (n, 1)),
        qdot_cmd=np.tile(qdot if qdot_cmd is None else qdot_cmd, (n, 1)),
        qdot_drive=np.tile(qdot, (n, 1)),
        p_des=np.asarray(p_des),
        R_des=np.asarray(R_des),
        twist_des=np.zeros((n, 6)),
        twist_cmd=np.zeros((n, 6)),
        solve_time=np.full(n, 1e-4),
        status=np.array(["ok"] * n),
        constraint_residual=np.zeros(n),
        contact_steps=np.zeros(n, dtype=int),
        scene=scene.xml,
        joint_names=robot.joint_names,
        ee_site=robot.ee_site,
        insertion_body="spherical_wrist_1_link",
        insertion_point=np.array([0.0, 0.0, -0.05]),
        insertion_rotation=np.eye(3),
        opening_centre=scene.opening_centre if opening is None else np.asarray(opening),
        velocity_limits=np.array(robot.velocity_limits),
        flipper_index=robot.flipper_index,
        flipper_length=flipper.length,
        flipper_speed_limit=flipper.speed_limit,
        solver="test",
        task="test",
        mode="kinematic",
        rate=40.0,
        timestep=0.025,
    )


def test_pose_errors_hand_computed(robot, scene):
    q = robot.q_home
    X = robot.ee_pose(q)
    offset = np.array([1e-3, -2e-3, 0.5e-3])  # [m]
    angle = math.radians(0.02)
    R_d = X.rotation @ pin.exp3(np.array([0.0, 0.0, angle]))  # about the end effector's z
    log = _log(
        robot, scene, q, np.zeros(8), [X.translation + offset] * 3, [R_d] * 3, [0.0, 1.0, 2.0]
    )
    s = metrics.series(log)
    assert np.allclose(s.position_error_mm, 1e3 * offset, atol=1e-9)
    assert np.allclose(s.orientation_angle_deg, 0.02, atol=1e-9)
    # small rotation: ZYZ differences are first-order in it, none larger than ~the angle / sin β
    assert np.all(np.abs(s.orientation_zyz_deg) < 0.03)
    assert np.allclose(s.lateral_velocity_mm_s, 0.0) and np.allclose(
        s.axis_distance_mm, 0.0, atol=1e-9
    )
    assert np.all(s.contacts == 0) and np.all(s.clearance_mm > 0)


def test_insertion_point_velocity_and_axis_distance(robot, scene):
    """Flipper height speed ḣ moves F_r by ḣ ẑ: V = R_rᵀ ẑ ḣ; joint 7 (after F_r) moves nothing."""
    q = robot.q_home
    c = cjik.InsertionConstraint(robot)
    R_r = c.pose(q).rotation
    h_dot = 0.01  # [m/s]
    qdot = np.zeros(8)
    qdot[robot.flipper_index] = h_dot
    qdot[robot.joint_index("joint_7")] = 0.5
    lateral = np.array([0.3e-3, -0.4e-3, 0.02])  # o in F_r: 0.5 mm off the axis, 2 cm along it
    opening = c.pose(q).translation + R_r @ lateral
    X = robot.ee_pose(q)
    log = _log(
        robot, scene, q, qdot, [X.translation] * 2, [X.rotation] * 2, [0.0, 3.0], opening=opening
    )
    s = metrics.series(log)
    expected = 1e3 * (R_r.T @ np.array([0.0, 0.0, h_dot]))
    assert np.allclose(s.lateral_velocity_mm_s, expected[:2], atol=1e-9)
    assert np.allclose(s.axial_velocity_mm_s, expected[2], atol=1e-9)
    assert np.allclose(s.axis_distance_mm, 0.5, atol=1e-9)
    # a pure translation of the whole arm: every point of the link has the same velocity
    assert np.allclose(s.opening_lateral_velocity_mm_s, expected[:2], atol=1e-9)


def test_speed_use_and_flipper_command(robot, scene):
    q = robot.q_home
    f, i = robot.flipper, robot.flipper_index
    T = 0.025  # the log's rate is 40 Hz
    alpha = f.alpha(q[i])
    lower, _ = f.height_step_bounds(q[i], T)  # the step's bound down (α rising at 45 °/s)
    cmd = 0.5 * np.array(robot.velocity_limits)
    cmd[i] = 1.5 * lower  # 150 % of the flipper's bound
    X = robot.ee_pose(q)
    log = _log(
        robot,
        scene,
        q,
        np.zeros(8),
        [X.translation] * 2,
        [X.rotation] * 2,
        [0.0, 3.0],
        qdot_cmd=cmd,
    )
    s = metrics.series(log)
    use = s.speed_use[0]
    assert use[i] == pytest.approx(1.5)
    assert np.allclose(np.delete(use, i), 0.5)
    # the mean α̇ over the period the command asks for (about 1.5 × 45 °/s)
    reached = math.acos((q[i] + cmd[i] * T) / f.length)
    assert s.flipper_command_deg_s[0] == pytest.approx(math.degrees(reached - alpha) / T)
    assert s.flipper_command_deg_s[0] == pytest.approx(1.5 * 45.0, rel=1e-2)
    assert np.all(s.flipper_speed_deg_s[:-1] == 0.0)  # the logged h does not move
    assert np.isnan(s.flipper_speed_deg_s[-1])
    summary = metrics.summarise(s, log)
    assert summary["speed_limits"]["samples_over_limit"] == 2
    assert summary["speed_limits"]["max_use_joint"] == "flipper_height"
    margin = summary["range_margin"]
    j4 = robot.joint_index("joint_4")
    lo, hi = (x[j4] for x in robot.position_limits)
    assert margin["min"] <= (min(q[j4] - lo, hi - q[j4]) / (hi - lo)) + 1e-12


def test_summary_windows_and_checks(robot, scene):
    """An error of 1 mm before 2 s and 0.1 mm after: the paper's window sees only the latter."""
    q = robot.q_home
    X = robot.ee_pose(q)
    t = np.arange(0, 4.0, 0.5)
    p_des = [X.translation + np.array([1e-3 if ti < 2.0 else 1e-4, 0.0, 0.0]) for ti in t]
    log = _log(robot, scene, q, np.zeros(8), p_des, [X.rotation] * len(t), t)
    m, _ = metrics.compute(log)
    assert m["after_2s"]["position_error_mm"]["max_abs"] == pytest.approx(0.1)
    assert m["whole_run"]["position_error_mm"]["max_abs"] == pytest.approx(1.0)
    assert m["after_2s"]["samples"] == 4
    assert m["checks"]["position_error_mm"]["ok"]
    assert m["checks"]["contacts"]["ok"] and m["checks"]["axis_distance_mm"]["ok"]


def test_contacts_counted_when_the_wrist_hits_the_plate(robot, scene):
    """Lowering the chassis 15 cm pushes the wrist sideways into the plate's edge."""
    q = np.array(robot.q_home)
    q[robot.flipper_index] -= 0.15
    X = robot.ee_pose(q)
    log = _log(robot, scene, q, np.zeros(8), [X.translation] * 2, [X.rotation] * 2, [0.0, 1.0])
    s = metrics.series(log)
    assert np.all(s.contacts > 0) and np.all(s.clearance_mm < 0)
    assert not metrics.compute(log)[0]["checks"]["contacts"]["ok"]


def test_metrics_use_mujoco_not_pinocchio(robot):
    """The metrics recompile ``log.scene`` and read MuJoCo's site: moving the end-effector
    site 1 mm along its own x in that MJCF text (Pinocchio's model unchanged) moves the
    reported position error by exactly −1 mm · x̂_site, while Pinocchio's error of the
    same logged states stays where it was. Measured: the unedited metrics match Pinocchio
    to 2.8e-12 mm, the edited ones the shifted Pinocchio error to 2.7e-12 mm; bar 1e-6 mm.
    """
    loop = build_loop(load_task("paper_sine_x"), "cj", mode="kinematic", duration=0.5)
    log = loop.run()
    assert log.mode == "kinematic" and len(log.t) == 21

    def pinocchio_error_mm() -> np.ndarray:
        return 1e3 * np.array(
            [p_d - robot.ee_pose(q).translation for p_d, q in zip(log.p_des, log.q, strict=True)]
        )

    before = pinocchio_error_mm()
    m0, s0 = metrics.compute(log)
    assert np.max(np.abs(s0.position_error_mm - before)) <= 1e-6  # they agree unedited
    assert m0["whole_run"]["position_error_mm"]["max_norm"] < 0.1  # a small tracking error

    spec = mujoco.MjSpec.from_string(log.scene)
    site = spec.site(log.ee_site)
    R_site = np.zeros(9)
    mujoco.mju_quat2Mat(R_site, site.quat)
    site.pos = site.pos + R_site.reshape(3, 3) @ np.array([1e-3, 0.0, 0.0])  # 1 mm along its x
    moved = dataclasses.replace(log, scene=spec.to_xml())
    assert moved.scene != log.scene
    m1, s1 = metrics.compute(moved)  # no model given: compiled from moved.scene

    x_site = np.array([robot.ee_pose(q).rotation[:, 0] for q in log.q])  # Pinocchio's x̂_site
    assert np.max(np.abs(s1.position_error_mm - (before - 1.0 * x_site))) <= 1e-6
    assert np.allclose(np.linalg.norm(s1.position_error_mm - s0.position_error_mm, axis=1), 1.0)
    assert m1["whole_run"]["position_error_mm"]["max_norm"] > 0.9  # the summary sees it too
    assert np.array_equal(pinocchio_error_mm(), before)  # Pinocchio's own error: as before
    # the site moved, not turned: the orientation error is unchanged
    assert np.allclose(s1.orientation_angle_deg, s0.orientation_angle_deg, atol=1e-12)


def _flipper_run(robot, scene, deg_s: float, n: int = 41) -> RunLog:
    """A log whose flipper starts at α = 0 and turns down at deg_s [°/s] (its h integrated
    from the commands, as the kinematic loop does); the arm holds home."""
    f, i = robot.flipper, robot.flipper_index
    T = 0.025
    swing = math.radians(deg_s) * T
    h = f.length  # α = 0
    q, cmd = np.tile(robot.q_home, (n, 1)), np.zeros((n, robot.nv))
    for k in range(n):
        q[k, i] = h
        cmd[k, i] = f.length * (math.cos(f.alpha(h) + swing) - h / f.length) / T
        h = h + cmd[k, i] * T
    X = robot.ee_pose(robot.q_home)
    log = _log(
        robot, scene, robot.q_home, np.zeros(8), [X.translation] * n, [X.rotation] * n,
        np.arange(n) * T,
    )  # fmt: skip
    return dataclasses.replace(log, q=q, qdot=cmd, qdot_cmd=cmd, qdot_drive=cmd)


def test_flipper_at_exactly_45_deg_s_from_alpha_zero(robot, scene):
    """Leaving α = 0 at the exact bound: the simulated flipper speed is 45 °/s (eq. 5 would
    call it infinite at α = 0), the command uses 100 % of its bound, and the checks pass."""
    log = _flipper_run(robot, scene, 45.0)
    i = robot.flipper_index
    lower = robot.flipper.height_step_bounds(log.q[0, i], 0.025)[0]
    assert log.qdot_cmd[0, i] == pytest.approx(lower, rel=1e-12)  # the exact step bound
    m, s = metrics.compute(log)
    limits = m["whole_run"]["speed_limits"]
    assert np.allclose(s.flipper_speed_deg_s[:-1], 45.0, rtol=1e-9)
    assert math.isfinite(limits["max_flipper_deg_s"])
    assert limits["max_flipper_deg_s"] == pytest.approx(45.0, rel=1e-9)
    assert np.allclose(s.flipper_command_deg_s, 45.0, rtol=1e-9)
    assert np.allclose(s.speed_use[:, i], 1.0, rtol=1e-9)
    assert limits["max_use_each"]["flipper_height"] == pytest.approx(1.0, rel=1e-9)
    assert limits["samples_over_limit"] == 0
    assert m["checks"]["flipper_speed_deg_s"]["ok"] is True
    assert m["checks"]["flipper_speed_deg_s"]["bound"] == pytest.approx(45.0)
    assert m["checks"]["speed_limits_use"]["ok"] is True


def test_flipper_faster_than_45_deg_s_fails_the_check(robot, scene):
    log = _flipper_run(robot, scene, 46.0)
    m, s = metrics.compute(log)
    assert m["whole_run"]["speed_limits"]["max_flipper_deg_s"] == pytest.approx(46.0, rel=1e-9)
    assert m["checks"]["flipper_speed_deg_s"]["ok"] is False
    use = s.speed_use[:, robot.flipper_index]
    assert np.all(use > 1.02)  # the height's use: (46/45)² at α = 0, 46/45 once sin α ≈ α
    assert use[0] == pytest.approx(
        (1 - math.cos(math.radians(46) * 0.025)) / (1 - math.cos(math.radians(45) * 0.025))
    )
    assert m["checks"]["speed_limits_use"]["ok"] is False


def test_the_flipper_command_is_judged_at_the_height_its_encoders_read(robot, scene):
    """Under an unobserved track slip the chassis (MuJoCo's h) lags the flippers' own
    height, l_f cos α, which the encoders read: the command at the exact step bound of the
    height read uses 100 % of it, not what the true height's bound would say (older logs,
    without ``height_read``, are judged at the true height)."""
    log = _flipper_run(robot, scene, 45.0)
    i = robot.flipper_index
    read = log.q[:, i].copy()
    slipped = log.q.copy()
    slipped[:, i] = read[0] + 0.5 * (read - read[0])  # the chassis rose half as much
    m, s = metrics.compute(dataclasses.replace(log, q=slipped, height_read=read))
    assert np.allclose(s.speed_use[:, i], 1.0, rtol=1e-9)
    assert m["whole_run"]["speed_limits"]["samples_over_limit"] == 0
    _, old = metrics.compute(dataclasses.replace(log, q=slipped))  # (at the true height)
    assert np.max(np.abs(old.speed_use[1:, i] - 1.0)) > 0.01
