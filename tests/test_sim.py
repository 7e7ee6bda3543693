"""The scene and the closed-loop runner (cjik.sim.scene, cjik.sim.loop), and the paper's experiment."""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

import cjik
from cjik.control.trajectories import Hold, Sine
from cjik.exceptions import InvalidInputError
from cjik.experiments import metrics
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import load_task
from cjik.limits import step_bounds
from cjik.sim.disturbances import Disturbance, Saturation
from cjik.sim.log import RunLog
from cjik.sim.loop import ClosedLoop, SimOptions
from cjik.sim.scene import ContactMonitor, build_scene, robot_geoms, structure_geoms

#: The solvers the acceptance tests are about: the analytic law and the QP.
ACCEPTANCE_SOLVERS = ("cj", "qp")


@pytest.fixture(scope="module")
def scene(robot):
    return build_scene(robot, robot.q_home, cjik.InsertionConstraint(robot))


def _loop(robot, scene, solver="cj", trajectory=None, duration=1.0, **options):
    c = cjik.InsertionConstraint(robot)
    s = cjik.make_solver(solver, robot, c)
    return ClosedLoop(
        robot,
        scene,
        s,
        trajectory or Sine(0.05, 40.0),
        cjik.PoseLaw(5.0, 5.0),
        duration=duration,
        options=SimOptions(**options),
    )


# -- scene ---------------------------------------------------------------------------------
def test_scene_joints_are_the_robots(robot, scene):
    assert list(scene.qpos_index) == list(range(robot.nv))
    m = scene.model
    assert [m.joint(i).name for i in range(m.njnt)] == list(robot.joint_names)
    assert m.opt.timestep == pytest.approx(0.001)


def test_scene_kinematics_match_pinocchio(robot, scene, rng):
    """The scene is compiled from its saved XML text; its robot is still the robot (1e-9)."""
    m = scene.model
    d = mujoco.MjData(m)
    sid = m.site(robot.ee_site).id
    for _ in range(50):
        q = robot.random_configuration(rng, margin=0.05)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        X = robot.ee_pose(q)
        assert np.allclose(d.site_xpos[sid], X.translation, atol=1e-9)
        assert np.allclose(d.site_xmat[sid].reshape(3, 3), X.rotation, atol=1e-9)


def test_opening_is_centred_on_the_insertion_point(robot, scene):
    c = cjik.InsertionConstraint(robot)
    F_r = c.pose(robot.q_home)
    assert np.allclose(scene.opening_centre, F_r.translation)
    assert np.allclose(scene.plate_axes[:, 2], F_r.rotation[:, 2])  # plate ⟂ link axis
    d = mujoco.MjData(scene.model)
    mujoco.mj_kinematics(scene.model, d)
    site = scene.model.site("opening_centre").id
    assert np.allclose(d.site_xpos[site], scene.opening_centre, atol=1e-6)  # XML keeps 6 digits


def test_plate_is_open_exactly_over_the_polygon(scene, rng):
    """Rays along the plate's normal: through the hole inside the polygon, blocked outside."""
    m, spec = scene.model, scene.conveyor
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    u, v, n = scene.plate_axes.T
    groups = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # structure geoms only (robot: group 1)
    geom = np.array([-1], dtype=np.int32)

    def blocked(x: float, y: float) -> bool:
        start = scene.opening_centre + 0.05 * n + x * u + y * v
        dist = mujoco.mj_ray(m, d, start, -n, groups, 1, -1, geom)
        return 0 <= dist < 0.06

    a, sides = spec.opening_radius, spec.hole_sides
    vertex = a / np.cos(np.pi / sides)
    for phi in np.linspace(0, 2 * np.pi, 97):
        assert not blocked(0.99 * a * np.cos(phi), 0.99 * a * np.sin(phi))
        assert blocked(1.01 * vertex * np.cos(phi), 1.01 * vertex * np.sin(phi))
    for i in range(sides):  # just past the middle of each side
        phi = 2 * np.pi * i / sides
        assert blocked(1.01 * a * np.cos(phi), 1.01 * a * np.sin(phi))
    for x, y in rng.uniform(-0.99, 0.99, (300, 2)) * spec.plate_half_size:
        r = np.hypot(x, y)
        if r < a or r > vertex:  # between them it depends on the angle (checked above)
            assert blocked(x, y) == (r > vertex)


def test_structure_collides_with_robot_only(scene):
    m = scene.model
    robot_ids, structure_ids = robot_geoms(m), structure_geoms(m)
    assert len(robot_ids) >= 8 and len(structure_ids) >= 12
    for a in robot_ids:
        for b in structure_ids:
            assert (m.geom_contype[a] & m.geom_conaffinity[b]) or (
                m.geom_contype[b] & m.geom_conaffinity[a]
            )
    for a in structure_ids:
        for b in structure_ids:
            assert not (m.geom_contype[a] & m.geom_conaffinity[b])


def test_home_is_clear_and_a_push_is_a_contact(robot, scene):
    m = scene.model
    d = mujoco.MjData(m)
    monitor = ContactMonitor(m)
    d.qpos[:] = robot.q_home
    mujoco.mj_forward(m, d)
    clearance, _ = monitor.clearance(d)
    assert monitor.count(d) == 0 and clearance > 0.02
    q = np.array(robot.q_home)
    q[robot.flipper_index] -= 0.15  # lowers the wrist sideways into the plate
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    clearance, pair = monitor.clearance(d)
    assert monitor.count(d) > 0 and clearance < 0
    assert any(name.startswith("plate") for name in pair)


# -- runner ----------------------------------------------------------------------------------
def test_hold_in_physics_stays_put(robot, scene):
    """Servos on the integrated command + gravcomp: the arm holds its pose (no sag)."""
    log = _loop(robot, scene, trajectory=Hold(), duration=1.0).run()
    m, _ = metrics.compute(log)
    assert m["whole_run"]["position_error_mm"]["max_abs"] < 1e-3
    assert m["whole_run"]["axis_distance_mm"]["max"] < 1e-4
    assert np.max(np.abs(log.q - robot.q_home)) < 1e-6


def test_physics_and_kinematic_modes_agree(robot, scene):
    physics = _loop(robot, scene, duration=2.0, mode="physics").run()
    kinematic = _loop(robot, scene, duration=2.0, mode="kinematic").run()
    assert physics.t.shape == kinematic.t.shape == (81,)
    assert physics.t[0] == 0.0 and physics.t[-1] == pytest.approx(2.0)
    assert np.max(np.abs(physics.q - kinematic.q)) < 5e-4  # [rad]: the servos track the command
    gap = [
        np.linalg.norm(robot.ee_pose(a).translation - robot.ee_pose(b).translation)
        for a, b in zip(physics.q, kinematic.q, strict=True)
    ]
    assert max(gap) < 1e-4  # [m]
    assert physics.timestep == pytest.approx(0.001) and kinematic.timestep == pytest.approx(0.025)


def test_controller_sees_only_the_measurement(robot, scene):
    sigma = 1e-4
    log = _loop(robot, scene, duration=1.0, mode="kinematic", noise=sigma, seed=7).run()
    noise = log.q_measured - log.q
    assert 0.5 * sigma < np.std(noise) < 1.5 * sigma
    again = _loop(robot, scene, duration=1.0, mode="kinematic", noise=sigma, seed=7).run()
    assert np.array_equal(again.q_measured, log.q_measured)  # seeded


def test_command_delay(robot, scene):
    log = _loop(robot, scene, duration=1.0, mode="kinematic", delay=2).run()
    assert np.all(log.qdot_drive[:2] == 0.0)
    assert np.allclose(log.qdot_drive[2:], log.qdot_cmd[:-2])


def test_tracking_lag_slows_the_joints(robot, scene):
    fast = _loop(robot, scene, duration=0.5, mode="physics").run()
    slow = _loop(robot, scene, duration=0.5, mode="physics", lag=0.05).run()
    assert np.linalg.norm(slow.qdot[2]) < 0.8 * np.linalg.norm(fast.qdot[2])


def test_saturation_clips_to_the_bounds(robot, scene):
    loop = _loop(
        robot, scene, trajectory=Sine(0.04, 1.0), duration=0.5, mode="kinematic", saturate=True
    )
    log = loop.run()
    for q, cmd, drive in zip(log.q, log.qdot_cmd, log.qdot_drive, strict=True):
        lo, hi = step_bounds(robot, q, loop.period)  # at the true q, over the loop's period
        assert np.all(drive <= hi + 1e-12) and np.all(drive >= lo - 1e-12)
        assert np.allclose(drive, np.clip(cmd, lo, hi))


def test_saturation_lets_the_flipper_leave_alpha_zero_and_stops_at_range_ends(robot):
    """The drives clip at the step's bounds: from α = 0 the flippers go down at 45 °/s over
    the period (the instantaneous eq. 5 bound froze them), not up; a joint at its upper
    end may not go further; the bounds are for the loop's period."""
    f, i, j = robot.flipper, robot.flipper_index, robot.joint_index("joint_2")
    saturation = Saturation(robot)
    with pytest.raises(InvalidInputError, match="reset"):
        saturation.command(0, np.zeros(robot.nv), robot.q_home)
    for period in (0.025, 0.01):
        saturation.reset(SimpleNamespace(robot=robot, constraint=None, period=period))
        q = robot.q_home.copy()
        q[i], q[j] = f.length, robot.position_limits[1][j]  # α = 0; joint_2 at its upper end
        big = 10.0 * np.asarray(robot.velocity_limits)
        down = saturation.command(0, -big, q)
        assert f.alpha(q[i] + down[i] * period) == pytest.approx(f.speed_limit * period)
        assert np.allclose(np.delete(down, i), -np.delete(robot.velocity_limits, i))
        up = saturation.command(0, big, q)
        assert up[i] == 0.0 and up[j] == 0.0
        assert np.array_equal(
            saturation.command(0, big, q), np.clip(big, *step_bounds(robot, q, period))
        )


def test_disturbance_hooks_are_called(robot, scene):
    """The extension point other faults plug into: each hook at its rate."""

    class Stall(Disturbance):
        def __init__(self) -> None:
            self.calls = {"reset": 0, "measure": 0, "command": 0, "actuate": 0}

        def reset(self, loop):
            self.calls["reset"] += 1

        def measure(self, k, q):
            self.calls["measure"] += 1
            return q

        def command(self, k, qdot, q_true):
            self.calls["command"] += 1
            return qdot

        def actuate(self, dt, qdot):
            self.calls["actuate"] += 1
            out = qdot.copy()
            out[3] = 0.0  # joint_3 stalled
            return out

    stall = Stall()
    loop = _loop(robot, scene, duration=0.25, mode="physics")
    loop.disturbances.append(stall)
    log = loop.run()
    assert stall.calls == {"reset": 1, "measure": 11, "command": 11, "actuate": 10 * 25}
    free = _loop(robot, scene, duration=0.25, mode="physics").run()
    moved, stalled = np.ptp(free.q[:, 3]), np.ptp(log.q[:, 3])
    assert stalled < 0.1 * moved  # only the servo's compliance to coupling torques is left


def test_bad_rate(robot, scene):
    with pytest.raises(cjik.InvalidInputError, match="whole number of physics steps"):
        _loop(robot, scene).__class__(
            robot,
            scene,
            cjik.make_solver("cj", robot, cjik.InsertionConstraint(robot)),
            Hold(),
            cjik.PoseLaw(),
            rate=300.0,
        )
    with pytest.raises(cjik.InvalidInputError, match="mode"):
        SimOptions(mode="fast")


def test_log_round_trip(robot, scene, tmp_path):
    log = _loop(robot, scene, duration=0.25, mode="kinematic").run()
    path = log.save(tmp_path / "trajectory.npz")
    with np.load(path, allow_pickle=False) as npz:
        for key in (
            "t",
            "q",
            "qdot",
            "qdot_cmd",
            "scene",
            "ee_site",
            "insertion_body",
            "insertion_point",
            "opening_centre",
            "p_des",
            "R_des",
        ):
            assert key in npz.files
        assert npz["q"].shape == (11, robot.nv) and npz["t"].shape == (11,)
        assert str(npz["scene"]).startswith("<mujoco")
    again = RunLog.load(path)
    assert again.joint_names == robot.joint_names and again.scene == log.scene
    assert np.array_equal(again.q, log.q) and list(again.status) == list(log.status)


# -- acceptance: the paper's experiment ---------------------------------------------------------
#: What ``paper_sine_x`` measures (cj and qp alike, to 4 digits): after 2 s, position error
#: 0.02962 mm, orientation 0.003658° (ZYZ) and 0.005183° (angle), lateral speed at F_r
#: 0.8475 mm/s and of the link's point in the opening 0.01269 mm/s; over the whole run,
#: axis distance 0.02443 mm, flipper 1.949 °/s, clearance 6.48 mm. The bars are about
#: twice these (half the clearance); the paper's own figures are far looser. (For scale:
#: "cj-paper", the literal eq. 12, reaches 0.085 mm axis distance and 0.032 mm/s in the
#: opening, inside the paper's and our 0.1 mm bar but outside these.)
MEASURED_BARS = {
    "position_error_mm": 0.06,
    "orientation_zyz_deg": 0.0075,
    "orientation_angle_deg": 0.0105,
    "lateral_speed_mm_s": 1.7,
    "lateral_speed_at_opening_mm_s": 0.025,
    "axis_distance_mm": 0.05,
    "flipper_deg_s": 4.0,
    "min_clearance_mm": 3.2,
}


@pytest.mark.parametrize("solver", ACCEPTANCE_SOLVERS)
def test_paper_sine_x(solver):
    """§4 with MuJoCo physics at 40 Hz, one full 40 s period, per solver.

    Tight bars at about twice what the run measures (``MEASURED_BARS``), then the paper's
    figures after convergence (t ≥ 2 s): position error ≤ 0.4 mm, orientation error
    ≤ 0.01°, lateral speed at the insertion point ≤ 4 mm/s; our bar for the whole run:
    the opening's centre within 0.1 mm of the link axis and no contact.
    """
    assert solver in cjik.available_solvers(), f"solver {solver!r} is not registered"
    loop = build_loop(load_task("paper_sine_x"), solver)
    assert loop.options.mode == "physics" and loop.rate == 40.0 and loop.duration >= 40.0
    log = loop.run()
    assert log.solver == solver
    m, _ = metrics.compute(log, loop.scene.model)
    after, whole = m["after_2s"], m["whole_run"]
    bar = MEASURED_BARS
    # what the run measures (about twice it)
    assert after["position_error_mm"]["max_abs"] <= bar["position_error_mm"]
    assert after["orientation_error_deg"]["max_abs_zyz"] <= bar["orientation_zyz_deg"]
    assert after["orientation_error_deg"]["max_angle"] <= bar["orientation_angle_deg"]
    assert after["lateral_speed_mm_s"]["max_abs"] <= bar["lateral_speed_mm_s"]
    assert after["lateral_speed_mm_s"]["max_abs_at_opening"] <= bar["lateral_speed_at_opening_mm_s"]
    assert whole["axis_distance_mm"]["max"] <= bar["axis_distance_mm"]
    assert whole["speed_limits"]["max_flipper_deg_s"] <= bar["flipper_deg_s"]
    assert whole["contacts"]["min_clearance_mm"] >= bar["min_clearance_mm"]
    # the paper's figures and our bar for the opening
    assert after["position_error_mm"]["max_abs"] <= 0.4
    assert after["orientation_error_deg"]["max_abs_zyz"] <= 0.01
    assert after["orientation_error_deg"]["max_angle"] <= 0.01
    assert after["lateral_speed_mm_s"]["max_abs"] <= 4.0
    assert whole["axis_distance_mm"]["max"] <= 0.1
    assert whole["contacts"]["samples_with_contact"] == 0
    assert whole["contacts"]["physics_steps_with_contact"] == 0
    assert whole["contacts"]["min_clearance_mm"] > 0
    assert whole["speed_limits"]["max_flipper_deg_s"] <= 45.0
    assert all(row["ok"] for row in m["checks"].values())


# -- the ros2_kortex profile: speed and acceleration bounds in closed loop -------------------------
def _kortex_run(solver, mode, fast):
    import dataclasses

    task = dataclasses.replace(load_task("speed_limit"), limits="ros2_kortex")
    loop = build_loop(task, solver, mode=mode, solver_options={"fast": fast})
    return loop, loop.run()


@pytest.mark.parametrize(
    "solver, mode", [("qp", "kinematic"), ("cj", "kinematic"), ("qp", "physics")]
)
def test_speed_limit_task_keeps_the_kortex_limits(solver, mode):
    """speed_limit (5 cm out and back in 2 s) with ros2_kortex's joint_limits.yaml: no
    commanded speed beyond 0.8727 rad/s, no change between commands (the first from rest)
    beyond a_max T, the opening held within 0.1 mm of the link axis (measured: 0.2 µm
    kinematic, 0.07 mm with MuJoCo's servos), the compiled kernel and the readable path
    commanding the same speeds."""
    runs = {fast: _kortex_run(solver, mode, fast) for fast in (True, False)}
    for loop, log in runs.values():
        robot, T = loop.robot, loop.period
        cmd = log.qdot_cmd
        arm = [robot.joint_index(f"joint_{k}") for k in range(1, 8)]
        assert np.max(np.abs(cmd[:, arm])) <= 0.8727 * (1 + 1e-12)
        change = np.abs(np.diff(np.vstack([np.zeros(robot.nv), cmd]), axis=0))
        assert np.all(change <= robot.acceleration_limits * T * (1 + 1e-9) + 1e-15)
        assert np.max(change[:, arm] / (robot.acceleration_limits[arm] * T)) > 0.99  # (reached)
        distance = max(loop.constraint.axis_distance(q) for q in log.q)
        assert distance <= 1e-4, distance
        assert set(log.status) <= {"ok", "limited"}
        assert np.allclose(log.qdot_drive, cmd, rtol=0, atol=1e-15)  # the drives' clip: round-off
    assert np.max(np.abs(runs[True][1].qdot_cmd - runs[False][1].qdot_cmd)) <= 1e-9
    if mode == "kinematic":
        assert not runs[True][0].solver._fast.handbacks


def test_drives_saturate_the_acceleration_too():
    """Saturation (the simulated drives) clips to the step bounds given what they executed
    last period: a command jump is spread at a_max T a period."""
    robot = cjik.load_robot("rosi_gen3", limits="ros2_kortex")
    sat = Saturation(robot)
    sat.reset(SimpleNamespace(period=0.025))
    jump = np.r_[0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    out = [sat.command(k, jump, robot.q_home) for k in range(40)]
    assert out[0][1] == pytest.approx(0.025) and out[1][1] == pytest.approx(0.05)
    assert out[-1][1] == pytest.approx(0.8)
