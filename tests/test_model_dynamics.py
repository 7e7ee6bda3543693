"""The arm's dynamics are Kinova's: every link's mass, centre of mass and full inertia
tensor, and the joints' torque limits, as MuJoCo and Pinocchio compile the MJCF, and the
two mass matrices agree.

KINOVA is transcribed again (not read from the MJCF) from Kinova's URDF export of the
Gen3 7-DOF with the vision module, github.com/Kinovarobotics/ros_kortex,
kortex_description/arms/gen3/7dof/urdf/GEN3-7DOF-VISION_ARM_URDF_V12.urdf at commit
5f66bbd1be84cb699020621dc7c8f3df01394960 (cited with its table in robots/rosi_gen3.xml):
link -> (mass [kg], centre of mass in the link frame [m], tensor at the centre of mass
(ixx, iyy, izz, ixy, ixz, iyz) [kg m^2]). Every inertial origin there has rpy = 0 and
each URDF link frame is the MJCF body frame. Tolerances are half a unit of the printed
figures' last digit.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

import cjik
from cjik.sim.scene import build_scene

KINOVA = {
    "base_link": (
        1.697,
        (-0.000648, -0.000166, 0.084487),
        (0.004622, 0.004495, 0.002079, 9e-06, 6e-05, 9e-06),
    ),
    "shoulder_link": (
        1.3773,
        (-2.3e-05, -0.010364, -0.07336),
        (0.00457, 0.004831, 0.001409, 1e-06, 2e-06, 0.000448),
    ),
    "half_arm_1_link": (
        1.1636,
        (-4.4e-05, -0.09958, -0.013278),
        (0.011088, 0.001072, 0.011255, 5e-06, 0.0, -0.000691),
    ),
    "half_arm_2_link": (
        1.1636,
        (-4.4e-05, -0.006641, -0.117892),
        (0.010932, 0.011127, 0.001043, 0.0, -7e-06, 0.000606),
    ),
    "forearm_link": (
        0.9302,
        (-1.8e-05, -0.075478, -0.015006),
        (0.008147, 0.000631, 0.008316, -1e-06, 0.0, -0.0005),
    ),
    "spherical_wrist_1_link": (
        0.6781,
        (1e-06, -0.009432, -0.063883),
        (0.001596, 0.001607, 0.000399, 0.0, 0.0, 0.000256),
    ),
    "spherical_wrist_2_link": (
        0.6781,
        (1e-06, -0.045483, -0.00965),
        (0.001641, 0.00041, 0.001641, 0.0, 0.0, -0.000278),
    ),
    "bracelet_link": (
        0.5006,
        (-0.000281, -0.011402, -0.029798),
        (0.000587, 0.000369, 0.000609, 3e-06, 3e-06, 0.000118),
    ),
}
#: the links a joint moves: joint_i -> KINOVA's (i+1)-th link
ARM = dict(zip((f"joint_{i}" for i in range(1, 8)), list(KINOVA)[1:], strict=True))
#: the URDF's <limit effort>: 39 N m on joints 1-4, 9 N m on joints 5-7
EFFORT = {joint: (39.0 if i <= 4 else 9.0) for i, joint in enumerate(ARM, start=1)}

MASS_TOL, COM_TOL, INERTIA_TOL = 5e-5, 5e-7, 5e-7  # half the printed last digit
ROBOTS = ["rosi_gen3", "rosi_gen3_10dof"]


def tensor(ixx, iyy, izz, ixy, ixz, iyz) -> np.ndarray:
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def assert_kinova(link: str, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    k_mass, k_com, k_tensor = KINOVA[link]
    assert mass == pytest.approx(k_mass, abs=MASS_TOL), link
    assert np.allclose(com, k_com, rtol=0, atol=COM_TOL), (link, com)
    assert np.allclose(inertia, tensor(*k_tensor), rtol=0, atol=INERTIA_TOL), (link, inertia)


def mujoco_inertia(m: mujoco.MjModel, body: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, CoM, tensor at the CoM) of a body in its frame: MuJoCo keeps the tensor
    diagonalised (principal axes body_iquat), so it is turned back: R diag(i) Rᵀ."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.body_iquat[body])
    R = R.reshape(3, 3)
    tensor_at_com = R @ np.diag(m.body_inertia[body]) @ R.T
    return float(m.body_mass[body]), np.array(m.body_ipos[body]), tensor_at_com


@pytest.fixture(scope="module", params=ROBOTS)
def models(request) -> tuple[cjik.Robot, mujoco.MjModel]:
    robot = cjik.load_robot(request.param)
    return robot, mujoco.MjModel.from_xml_path(str(robot.mjcf_path))


def test_the_transcribed_tensors_are_physical():
    """A slip in the transcription shows: every tensor positive definite and within the
    triangle inequality (MuJoCo would refuse it too, with a less telling message)."""
    for link, (_, _, figures) in KINOVA.items():
        eig = np.linalg.eigvalsh(tensor(*figures))
        assert eig.min() > 0, link
        assert 2 * eig.max() <= eig.sum() + 1e-12, link  # triangle inequality


def test_mujoco_links_are_kinovas(models):
    _, m = models
    for link in KINOVA:
        assert_kinova(link, *mujoco_inertia(m, m.body(link).id))


def test_pinocchio_links_are_kinovas(models):
    """A joint's inertia is its link's, in the joint frame (= the body frame: the arm's
    joints have no pos); base_link is merged into the platform's last joint."""
    robot, m = models
    model = robot.model
    for joint, link in ARM.items():
        jid = model.getJointId(joint)
        frame = model.frames[robot.body_frame_id(link)]
        assert frame.parentJoint == jid and frame.placement.isIdentity(1e-15)
        inertia = model.inertias[jid]
        assert_kinova(link, inertia.mass, inertia.lever, inertia.inertia)

    # base_link: the parent joint's inertia minus the other bodies fixed to it (chassis)
    frame = model.frames[robot.body_frame_id("base_link")]
    rest = model.inertias[frame.parentJoint].copy()
    bodies = [f for f in model.frames if f.type == pin.FrameType.BODY]
    others = [f for f in bodies if f.parentJoint == frame.parentJoint and f.name != "base_link"]
    assert [f.name for f in others] == ["chassis"]
    for f in others:
        rest = rest - f.placement.act(pin.Inertia(*mujoco_inertia(m, m.body(f.name).id)))
    base = frame.placement.actInv(rest)
    assert_kinova("base_link", base.mass, base.lever, base.inertia)


def test_the_simulated_scene_keeps_the_tensors(models):
    """The scene is compiled from MjSpec.to_xml(), which writes an inertia diagonalised at 6
    digits; cjik.sim.scene puts the MJCF's own inertials back, so MuJoCo simulates the
    figures Pinocchio has, bit for bit."""
    robot, m = models
    scene = build_scene(robot, robot.q_home, cjik.InsertionConstraint(robot)).model
    for link in KINOVA:
        a, b = m.body(link), scene.body(link)
        for field in ("mass", "ipos", "iquat", "inertia"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), (link, field)


def test_torque_limits(models):
    """Kinova's efforts on the arm joints, in MuJoCo (actuatorfrcrange) and in Pinocchio
    (effortLimit); the platform joints stay unlimited."""
    robot, m = models
    for i in range(m.njnt):
        name = m.joint(i).name
        if name in EFFORT:
            assert m.jnt_actfrclimited[i], name
            assert m.jnt_actfrcrange[i].tolist() == [-EFFORT[name], EFFORT[name]]
        else:
            assert not m.jnt_actfrclimited[i], name
    expected = [EFFORT.get(name, np.inf) for name in robot.joint_names]
    assert np.array_equal(robot.model.effortLimit, expected)
    assert np.array_equal(robot.model.lowerEffortLimit, -np.array(expected))


def test_torque_limit_clamps_both_servos(models):
    """A joint's position and velocity servo together give at most its limit: 1 rad and
    1 rad/s of error ask ≥ 2000 N m of a shoulder joint, 500 of a wrist joint."""
    robot, m = models
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    for joint in EFFORT:
        d.ctrl[m.actuator(f"{joint}_pos").id] += 1.0
        d.ctrl[m.actuator(f"{joint}_vel").id] += 1.0
    mujoco.mj_forward(m, d)
    for joint, effort in EFFORT.items():
        assert d.qfrc_actuator[m.joint(joint).dofadr[0]] == pytest.approx(effort, rel=1e-12)


def test_mass_matrices_agree(models, rng):
    """pin.crba and mj_fullM over the whole tree, armature included (Pinocchio reads the
    MJCF's armature): measured ≤ 1.6e-14 at 100 postures, entries up to 71 (the chassis)."""
    robot, m = models
    assert np.array_equal(robot.model.armature, m.dof_armature)
    d = mujoco.MjData(m)
    data = robot.model.createData()
    M = np.zeros((m.nv, m.nv))
    for q in random_configurations(robot, rng, 100):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        Mp = pin.crba(robot.model, data, q)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T  # crba fills the upper triangle
        assert np.allclose(Mp, M, rtol=0, atol=1e-13)
