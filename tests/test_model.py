"""The one MJCF file: MuJoCo and Pinocchio agree on it, and it carries the paper's figures."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from conftest import mj_model, random_configurations

import cjik
from cjik.limits import step_bounds


def test_joint_order_and_names(robot):
    assert robot.joint_names == (
        "flipper_height",
        "joint_1",
        "joint_2",
        "joint_3",
        "joint_4",
        "joint_5",
        "joint_6",
        "joint_7",
    )
    assert robot.nv == robot.nq == 8
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    assert [m.joint(i).name for i in range(m.njnt)] == list(robot.joint_names)
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_SLIDE


@pytest.mark.parametrize("name", ["rosi_gen3", "rosi_gen3_10dof"])
def test_xml_extras_match_mujoco(name):
    """Keyframes, numerics and sites read with xml.etree equal MuJoCo's compiled ones."""
    robot = cjik.load_robot(name)
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    keys = {m.key(i).name: np.array(m.key(i).qpos) for i in range(m.nkey)}
    assert set(keys) == set(robot.keyframes)
    for key, qpos in keys.items():
        assert np.array_equal(robot.keyframes[key], qpos)
    assert np.array_equal(robot.q_home, keys["home"])
    for i in range(m.nnumeric):
        assert robot._numeric(m.numeric(i).name).tolist() == list(m.numeric(i).data)
    assert robot._extras.sites == tuple(m.site(i).name for i in range(m.nsite))


@pytest.mark.parametrize("name", ["rosi_gen3", "rosi_gen3_10dof"])
def test_mujoco_and_pinocchio_agree(name, rng):
    """End-effector pose and world-aligned 6-D Jacobian at 100 random configurations, 1e-9."""
    try:
        robot = cjik.load_robot(name)
    except cjik.ModelError:
        pytest.skip(f"{name} not shipped")
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    d = mujoco.MjData(m)
    sid = m.site(robot.ee_site).id
    for q in random_configurations(robot, rng, 100):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        pose = robot.ee_pose(q)
        assert np.allclose(pose.translation, d.site_xpos[sid], atol=1e-9, rtol=0)
        assert np.allclose(pose.rotation, d.site_xmat[sid].reshape(3, 3), atol=1e-9, rtol=0)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, sid)
        assert np.allclose(robot.ee_jacobian(q), np.vstack([jacp, jacr]), atol=1e-9, rtol=0)


def test_kinova_figures(robot):
    assert np.allclose(robot.velocity_limits[1:5], 1.3963)
    assert np.allclose(robot.velocity_limits[5:], 1.2218)
    lo, hi = robot.position_limits
    assert hi[robot.joint_index("joint_2")] == pytest.approx(2.2497)
    assert hi[robot.joint_index("joint_4")] == pytest.approx(2.5796)
    assert hi[robot.joint_index("joint_6")] == pytest.approx(2.0996)
    assert np.isinf(hi[robot.joint_index("joint_1")])  # continuous
    masses = mj_model(robot).body_mass[mj_model(robot).body("base_link").id :]
    # the vision arm (GEN3-7DOF-VISION_ARM_URDF_V12.urdf); tensors: tests/test_model_dynamics.py
    assert np.allclose(masses, [1.697, 1.3773, 1.1636, 1.1636, 0.9302, 0.6781, 0.6781, 0.5006])


def test_flipper_parameters_and_home(robot):
    f = robot.flipper
    assert f is not None and f.length == pytest.approx(0.3)
    assert f.speed_limit == pytest.approx(math.radians(45))
    lo, hi = robot.position_limits
    assert (lo[0], hi[0]) == pytest.approx((0.0, f.length))
    # home: alpha = 45 deg, every joint inside its range
    assert f.alpha(robot.q_home[0]) == pytest.approx(math.pi / 4)
    assert np.all(robot.q_home >= lo) and np.all(robot.q_home <= hi)


def test_every_link_has_collision_geometry(robot):
    m = mj_model(robot)
    for b in range(1, m.nbody):
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_contype[g]]
        assert geoms, f"body {m.body(b).name} has no collision geometry"
        kinds = {int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_BOX)}
        assert all(int(m.geom_type[g]) in kinds for g in geoms)


def test_step_bounds_follow_flipper_angle(robot):
    """cjik.limits.step_bounds: the arm's rated speeds; for the flipper height the height
    changes 45 °/s can make over the step from the current α (≈ eq. 5's l_f sin α α̇_max
    at α = 45°), and at α = 0 it may go down but not up (no longer frozen)."""
    T = 0.025
    f, i = robot.flipper, robot.flipper_index
    swing = f.speed_limit * T
    q = robot.q_home.copy()
    lo, hi = step_bounds(robot, q, T)
    alpha = f.alpha(q[i])
    assert alpha == pytest.approx(math.pi / 4)
    assert hi[i] == pytest.approx(f.length * (math.cos(alpha - swing) - math.cos(alpha)) / T)
    assert lo[i] == pytest.approx(f.length * (math.cos(alpha + swing) - math.cos(alpha)) / T)
    eq5 = f.length * math.sin(alpha) * f.speed_limit
    assert hi[i] == pytest.approx(eq5, rel=1e-2) and lo[i] == pytest.approx(-eq5, rel=1e-2)
    arm = np.arange(robot.nv) != i  # home is more than a step from every range end
    assert np.allclose(hi[arm], robot.velocity_limits[arm]) and np.allclose(lo[arm], -hi[arm])
    q[i] = f.length  # α = 0
    lo, hi = step_bounds(robot, q, T)
    assert hi[i] == 0.0
    assert lo[i] == pytest.approx(f.length * (math.cos(swing) - 1.0) / T) and lo[i] < 0.0


def test_pinocchio_frame_placement_matches_kinova_table(robot):
    """spherical_wrist_2 sits 0.10593 m along spherical_wrist_1's -z (robot-figures.md)."""
    data = robot.forward(robot.q_home)
    a = data.oMf[robot.body_frame_id("spherical_wrist_1_link")]
    b = data.oMf[robot.body_frame_id("spherical_wrist_2_link")]
    rel = a.inverse() * b
    assert np.allclose(rel.translation, [0, 0.00017505, -0.10593], atol=1e-12)
    assert isinstance(rel, pin.SE3)


def test_10dof_file_is_generated_from_the_8dof_one():
    from cjik.model.robot import data_dir
    from cjik.model.variants import make_10dof

    assert (data_dir("robots") / "rosi_gen3_10dof.xml").read_text() == make_10dof()


def test_10dof_extends_the_8dof_chain():
    r8, r10 = cjik.load_robot("rosi_gen3"), cjik.load_robot("rosi_gen3_10dof")
    assert r10.joint_names == (
        r8.joint_names[0],
        "chassis_roll",
        "chassis_pitch",
        *r8.joint_names[1:],
    )
    q10 = np.insert(r8.q_home, 1, [0.0, 0.0])
    assert np.allclose(r10.q_home, q10)
    assert np.allclose(r10.ee_pose(q10).homogeneous, r8.ee_pose(r8.q_home).homogeneous, atol=1e-12)
    lo, hi = r10.position_limits
    assert hi[1] == pytest.approx(0.12) and lo[2] == pytest.approx(-0.12)
