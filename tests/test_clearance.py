"""The true clearance (cjik.constraints.clearance): analytic cases, MuJoCo's mj_geomDistance
as an independent computation, the MJCF geoms it reads, its speed, and where it is used (the
task file, the supervisor's rule, the loop's log and the metrics)."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

import cjik
from cjik.constraints.clearance import (
    Clearance,
    OpeningGeometry,
    arm_capsules,
    default_bodies,
    measure_speed,
    plate_axes,
)
from cjik.exceptions import InvalidInputError, ModelError, TaskFileError, UnknownNameError
from cjik.experiments import metrics
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import load_task
from cjik.model.mjcf import read_extras
from cjik.safety.supervisor import Supervisor, SupervisorOptions
from cjik.sim.faults import Faults, Stall
from cjik.sim.scene import build_scene, plate_geoms, robot_geoms

WRIST = "spherical_wrist_1_link"  # the inserted link of the shipped tasks: capsule ρ = 35 mm


@pytest.fixture(scope="module")
def scene(robot):
    return build_scene(robot, robot.q_home, cjik.InsertionConstraint(robot))


@pytest.fixture(scope="module")
def paper():
    return load_task("paper_sine_x")


def _link(robot, q):
    """F_r at q: its origin and the link axis (F_r's z)."""
    pose = cjik.InsertionConstraint(robot).pose(q)
    return np.array(pose.translation), np.array(pose.rotation[:, 2])


def _tilted_plate(centre, link, beta):
    """Plate axes whose normal is the link axis tilted by β, towards +u: the link is
    ℓ = cos β n + sin β u (so a side, side 0, is where the link leans)."""
    u0 = np.cross(link, [0.0, 0.0, 1.0])
    u0 /= np.linalg.norm(u0)
    n = math.cos(beta) * link - math.sin(beta) * u0
    u = math.sin(beta) * link + math.cos(beta) * u0
    return centre, np.column_stack([u, np.cross(n, u), n])


# -- analytic cases ------------------------------------------------------------------------------
def test_straight_link_on_the_axis_has_inradius_minus_radius(robot):
    """The link straight through the centre: δ = r − ρ, for any polygon, thickness, radius."""
    centre, link = _link(robot, robot.q_home)
    for sides, r, t in ((12, 0.075, 0.008), (6, 0.05, 0.02), (24, 0.04, 0.001)):
        geometry = OpeningGeometry(sides, r, t)
        clearance = Clearance(robot, geometry, bodies=(WRIST,), plate=(centre, plate_axes(link)))
        assert clearance.distance(robot.q_home) == pytest.approx(r - 0.035, abs=1e-12)


@pytest.mark.parametrize("degrees", [0.0, 5.0, 10.0, 20.0, 30.0])
def test_tilted_link_crosses_within_rho_over_cos_plus_half_t_tan(robot, degrees):
    """Tilted by β towards a side: the cylinder crosses the plate within ρ / cos β + (t/2)
    tan β of the centre, so δ = (r − ρ / cos β − (t/2) tan β) cos β = r cos β − (t/2) sin β − ρ
    (the rim's corner (r, t/2) to the axis), and δ = 0 at r = ρ / cos β + (t/2) tan β."""
    beta, rho, t = math.radians(degrees), 0.035, 0.008
    centre, link = _link(robot, robot.q_home)
    plate = _tilted_plate(centre, link, beta)
    for r in (0.045, 0.05, rho / math.cos(beta) + t / 2 * math.tan(beta)):
        clearance = Clearance(robot, OpeningGeometry(12, r, t), bodies=(WRIST,), plate=plate)
        gap = r - rho / math.cos(beta) - t / 2 * math.tan(beta)  # in the plate's plane
        result = clearance.closest(robot.q_home)
        assert result.distance == pytest.approx(gap * math.cos(beta), abs=1e-12)
        assert result.distance == pytest.approx(
            r * math.cos(beta) - t / 2 * math.sin(beta) - rho, abs=1e-12
        )
        if degrees > 0:  # the side the link leans to, or the opposite one (a tie)
            rim = plate[1].T @ (result.rim_point - centre)
            corner = [r, 0.0, t / 2] if result.side == 0 else [-r, 0.0, -t / 2]
            assert result.side in (0, 6) and rim == pytest.approx(corner, abs=1e-9)


def test_penetration_is_negative(robot):
    """The plate moved sideways by d along u: δ = r − d − ρ while the axis is out of the
    metal (the surface in it by ρ − (r − d)), −ρ − (d − r) once the axis is in it too."""
    centre, link = _link(robot, robot.q_home)
    axes = plate_axes(link)
    r, h = 0.075, 0.004
    for d, expected, depth in ((0.03, 0.01, 0.0), (0.05, -0.01, 0.0), (0.077, -0.037, 0.002)):
        clearance = Clearance(robot, OpeningGeometry(12, r, 2 * h), bodies=(WRIST,))
        clearance.place(centre - d * axes[:, 0], axes)
        result = clearance.closest(robot.q_home)
        assert result.distance == pytest.approx(expected, abs=1e-12)
        assert clearance.distance(robot.q_home) == pytest.approx(expected, abs=1e-12)
        assert result.depth == pytest.approx(depth, abs=1e-12)
        assert result.side == 0
        np.testing.assert_allclose(result.direction, -axes[:, 0], atol=1e-12)  # back to the hole


def test_the_closest_points_are_consistent(robot, scene, rng):
    """rim_point is on the rim, surface_point on the capsule, |surface − rim| = δ, and the
    direction points from the rim to the axis."""
    clearance = Clearance(
        robot, scene.conveyor.opening, bodies=default_bodies(robot, WRIST),
        plate=(scene.opening_centre, scene.plate_axes),
    )  # fmt: skip
    g = scene.conveyor.opening
    for _ in range(50):
        q = robot.q_home + rng.normal(0.0, 0.03, robot.nv)
        result = clearance.closest(q)
        assert result.distance == clearance.distance(q)
        if result.distance <= 0:
            continue
        y = scene.plate_axes.T @ (result.rim_point - scene.opening_centre)
        assert abs(y[2]) <= g.thickness / 2 + 1e-12
        assert np.max(g.normals @ y[:2]) >= g.inradius - 1e-12
        assert np.linalg.norm(result.surface_point - result.rim_point) == pytest.approx(
            result.distance, abs=1e-12
        )
        w = result.axis_point - result.rim_point
        np.testing.assert_allclose(result.direction, w / np.linalg.norm(w), atol=1e-12)


# -- MuJoCo, independently ------------------------------------------------------------------------
def _mujoco_clearance(scene, names, q):
    """Smallest mj_geomDistance of the named robot geoms to the plate's boxes (the rim)."""
    model = scene.model
    data = mujoco.MjData(model)
    data.qpos[scene.qpos_index] = q
    mujoco.mj_kinematics(model, data)
    arm = [g for g in robot_geoms(model) if model.geom(g).name in names]
    best = 1.0
    for a in arm:
        for b in plate_geoms(model):
            best = min(best, mujoco.mj_geomDistance(model, data, int(a), int(b), 0.2, None))
    return best


def test_agrees_with_mujoco_geom_distance(robot, scene, rng):
    """On random postures near the opening (the start posture moved by up to ~0.06 rad per
    joint), the model's clearance equals MuJoCo's mj_geomDistance between the same capsules
    and the plate's boxes wherever both are valid: MuJoCo's below its distmax (0.2 m here)
    and the model's closest rim point on the real (finite) plate. Also the shallow
    penetrations (the capsule's axis outside the metal) agree."""
    clearance = Clearance(
        robot, scene.conveyor.opening, bodies=default_bodies(robot, WRIST),
        plate=(scene.opening_centre, scene.plate_axes),
    )  # fmt: skip
    names = {c.name for c in clearance.capsules}
    radius = {c.name: c.radius for c in clearance.capsules}
    half = scene.conveyor.plate_half_size
    errors, smallest, shallow = [], 1.0, 0
    for _ in range(300):
        q = robot.q_home + rng.normal(0.0, 0.03, robot.nv) * rng.uniform(0.0, 2.0)
        result = clearance.closest(q)
        rim = scene.plate_axes.T @ (result.rim_point - scene.opening_centre)
        if np.max(np.abs(rim[:2])) > half - 0.005 or result.distance <= -radius[result.geom]:
            continue  # beyond the real plate's edge (the model's plate is unbounded), or deep
        truth = _mujoco_clearance(scene, names, q)
        if truth >= 0.2:
            continue
        errors.append(result.distance - truth)
        smallest = min(smallest, truth)
        shallow += truth < 0
    errors = np.abs(errors)
    assert len(errors) > 200 and smallest < 0.002 and shallow > 20  # the cases that matter
    assert errors.max() < 1e-5, errors.max()  # measured: 6.2e-7 m (the scene's 6-digit XML)


def test_paper_run_model_and_mujoco_agree(paper):
    """On the paper's sine (physics, the controller's model of the plate from its own
    engagement) the logged model clearance and MuJoCo's agree; the smallest is the forearm's,
    at the sine's trough (t = 30 s), 6.48 mm."""
    loop = build_loop(paper)
    log = loop.run()
    values, s = metrics.compute(log, loop.scene.model)
    tc = values["whole_run"]["true_clearance_mm"]
    assert tc["min"] == pytest.approx(6.48, abs=0.01) and tc["min_s"] == pytest.approx(30.0)
    assert tc["min_pair"][0] == "forearm_link_geom" and tc["min_pair"][1].startswith("plate_")
    assert abs(tc["model_error_at_min"]) < 0.002 and tc["model_error_max_abs"] < 0.002  # [mm]
    assert np.all(np.isfinite(log.model_clearance))
    contacts = values["whole_run"]["contacts"]
    assert contacts["max_force_n"] == 0.0 and contacts["longest_contact_s"] == 0.0
    # the old keys are all still there
    assert {"samples_with_contact", "physics_steps_with_contact", "min_clearance_mm"} <= set(
        contacts
    )


def test_unseen_slip_shows_as_model_error(paper):
    """Flipper slip the encoders cannot see: the controller's model keeps its 6.48 mm while
    MuJoCo's true clearance shrinks; the difference is the model error (kinematic, 5 %)."""
    sim = dataclasses.replace(paper.sim, mode="kinematic")
    loop = build_loop(paper, sim=sim, faults=Faults(slip=0.05), supervisor=False)
    values, _ = metrics.compute(loop.run(), loop.scene.model)
    tc = values["whole_run"]["true_clearance_mm"]
    assert tc["model_min"] == pytest.approx(6.48, abs=0.05)
    assert tc["min"] < tc["model_min"] - 0.5 and tc["model_error_at_min"] > 0.5


# -- the gradient -----------------------------------------------------------------------------
def test_gradient_matches_finite_differences(robot, scene, rng):
    clearance = Clearance(
        robot, scene.conveyor.opening, bodies=default_bodies(robot, WRIST),
        plate=(scene.opening_centre, scene.plate_axes),
    )  # fmt: skip
    eps = 1e-7
    for _ in range(20):
        q = robot.q_home + rng.normal(0.0, 0.03, robot.nv)
        result, grad = clearance.gradient(q)
        assert result.distance == clearance.distance(q)
        numeric = np.array(
            [
                (clearance.distance(q + eps * e) - clearance.distance(q - eps * e)) / (2 * eps)
                for e in np.eye(robot.nv)
            ]
        )
        np.testing.assert_allclose(grad, numeric, atol=1e-6)


# -- the plate, the bodies, the errors --------------------------------------------------------
def test_the_plate_is_placed_at_the_constraints_engagement(robot):
    c = cjik.InsertionConstraint(robot)
    clearance = Clearance(robot, OpeningGeometry(), c)
    assert clearance.bodies == (
        "forearm_link", WRIST, "spherical_wrist_2_link", "bracelet_link",
    )  # fmt: skip
    assert not clearance.placed
    with pytest.raises(InvalidInputError, match="no plate yet"):
        clearance.distance(robot.q_home)
    c.engage(robot.q_home, opening=np.array(c.pose(robot.q_home).translation) + [0.01, 0, 0])
    assert clearance.placed
    centre, axes = clearance.plate
    np.testing.assert_allclose(centre, c.opening)
    np.testing.assert_allclose(axes, plate_axes(c.reference_rotation[:, 2]))
    c.engage(robot.q_home + 0.1)  # a later engagement does not move the plate
    np.testing.assert_allclose(clearance.plate[1], axes)
    clearance.reset()
    c.reset()
    assert not clearance.placed


def test_predicted_step(robot):
    c = cjik.InsertionConstraint(robot)
    c.engage(robot.q_home)
    clearance = Clearance(robot, OpeningGeometry(), c)
    qdot = np.linspace(-0.2, 0.2, robot.nv)
    assert clearance.distance_after(robot.q_home, qdot, 0.025) == clearance.distance(
        robot.q_home + 0.025 * qdot
    )


def test_errors(robot):
    for bad in (
        dict(sides=2), dict(sides=6.0), dict(inradius=0.0), dict(thickness=-1.0),
        dict(inradius=math.inf), dict(thickness=True),
    ):  # fmt: skip
        with pytest.raises(InvalidInputError, match="opening"):
            OpeningGeometry(**bad)
    with pytest.raises(UnknownNameError, match="unknown body 'wrist'"):
        Clearance(robot, bodies=("wrist",))
    with pytest.raises(ModelError, match="chassis_box.*is a box"):
        arm_capsules(robot, ("chassis",))
    with pytest.raises(InvalidInputError, match="a constraint or the bodies"):
        Clearance(robot)
    centre, link = _link(robot, robot.q_home)
    clearance = Clearance(robot, bodies=(WRIST,), plate=(centre, plate_axes(link)))
    with pytest.raises(InvalidInputError):
        clearance.distance(np.zeros(3))
    with pytest.raises(InvalidInputError):
        clearance.distance(np.full(robot.nv, np.nan))
    with pytest.raises(InvalidInputError, match="rotation"):
        clearance.place(centre, 2 * np.eye(3))


def test_mjcf_geoms_are_read_as_mujoco_compiles_them(tmp_path):
    """Capsules by fromto, quat, zaxis and axisangle (radians and degrees), classes and
    childclass for contype, against MuJoCo's compiled geom poses."""
    for angle, value in (("radian", "0.5"), ("degree", "28.64788975654116")):
        xml = f"""<mujoco><compiler angle="{angle}"/>
          <default><default class="arm"><geom contype="2" conaffinity="1" size="0.02 0.05"/>
            <default class="ghost"><geom contype="0" conaffinity="0"/></default></default></default>
          <worldbody><body name="a" childclass="arm"><joint name="j" axis="0 0 1"/>
            <geom name="g_fromto" type="capsule" fromto="0 0 0 0.1 0.2 0.3" size="0.03"/>
            <geom name="g_quat" type="capsule" pos="0.1 0 0" quat="0.9 0.1 0.3 0.2"/>
            <geom name="g_zaxis" type="cylinder" pos="0 0.1 0" zaxis="1 1 0"/>
            <geom name="g_axisangle" type="capsule" axisangle="1 0 0 {value}"/>
            <geom name="g_ghost" class="ghost" type="sphere" size="0.01"/>
            <geom name="g_default" type="sphere" size="0.01" class="main"/>
          </body></worldbody></mujoco>"""
        path = tmp_path / f"m_{angle}.xml"
        path.write_text(xml)
        geoms = {g.name: g for g in read_extras(path).geoms}
        model = mujoco.MjModel.from_xml_path(str(path))
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        for name in ("g_fromto", "g_quat", "g_zaxis", "g_axisangle"):
            g, gid = geoms[name], model.geom(name).id
            half = model.geom_size[gid][1]
            axis = data.geom_xmat[gid].reshape(3, 3)[:, 2]
            centre = data.geom_xpos[gid]
            ends = {
                tuple(np.round(centre - half * axis, 12)),
                tuple(np.round(centre + half * axis, 12)),
            }
            assert {tuple(np.round(g.start, 12)), tuple(np.round(g.end, 12))} == ends, name
            assert g.radius == pytest.approx(model.geom_size[gid][0]) and g.colliding
        assert not geoms["g_ghost"].colliding and geoms["g_default"].colliding
        assert geoms["g_ghost"].kind == "sphere"


# -- speed ------------------------------------------------------------------------------------
def test_distance_is_cheap(robot):
    """Tens of µs at a control step (the shipped robot, 4 capsules × 12 sides); the bound
    is loose for a loaded test machine. Printed with -s."""
    c = cjik.InsertionConstraint(robot)
    c.engage(robot.q_home)
    clearance = Clearance(robot, OpeningGeometry(), c)
    median = measure_speed(clearance, robot.q_home, repeat=3000)
    print(f"Clearance.distance: {1e6 * median:.1f} µs (median of 3000)")
    assert median < 1e-3


# -- the task file ----------------------------------------------------------------------------
GOOD = """
[robot]
name = "rosi_gen3"
[trajectory]
type = "hold"
"""


@pytest.mark.parametrize(
    ("extra", "key", "problem"),
    [
        ("[clearance]\nbodies = []\n", "clearance.bodies", "at least one body"),
        ("[clearance]\nbodies = 'forearm_link'\n", "clearance.bodies", "a list of strings"),
        ("[clearance]\nbodies = ['a', 'a']\n", "clearance.bodies", "repeated body 'a'"),
        ("[clearance]\nbodys = ['a']\n", "clearance.bodys", "did you mean 'bodies'"),
        ("[supervisor]\nmin_clearance = 'x'\n", "supervisor.min_clearance", "must be a number"),
        ("[supervisor]\nmin_clearence = 0.002\n", "supervisor.min_clearence", "did you mean"),
    ],
)
def test_task_file_errors(tmp_path, extra, key, problem):
    path = tmp_path / "t.toml"
    path.write_text(GOOD + extra)
    with pytest.raises(TaskFileError, match=f"t.toml: {key}: .*{problem}"):
        load_task(path)


def test_task_file_reads_the_clearance(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(GOOD + "[clearance]\nbodies = ['forearm_link', 'spherical_wrist_1_link']\n"
                    "[supervisor]\nmin_clearance = 0.002\n")  # fmt: skip
    task = load_task(path)
    assert task.clearance_bodies == ("forearm_link", WRIST)
    assert task.supervisor.min_clearance == 0.002
    loop = build_loop(task, duration=0.1)
    assert loop.clearance.bodies == ("forearm_link", WRIST)
    assert loop.supervisor.clearance_rule is not None
    assert load_task("paper_sine_x").clearance_bodies is None  # the defaults


def test_the_loop_builder_checks_the_clearance_against_the_robot(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(GOOD + "[clearance]\nbodies = ['wrist']\n")
    with pytest.raises(TaskFileError, match="t.toml: clearance: unknown body 'wrist'"):
        build_loop(load_task(path))
    path.write_text(GOOD + "[clearance]\nbodies = ['chassis']\n")
    with pytest.raises(TaskFileError, match="t.toml: clearance: .*chassis_box.*is a box"):
        build_loop(load_task(path))
    path.write_text(GOOD + "[scene]\nopening_radius = 0.03\n")  # the wrist is 35 mm
    with pytest.raises(TaskFileError, match="scene.opening_radius: the arm starts in the plate"):
        build_loop(load_task(path))


# -- the supervisor's rule ----------------------------------------------------------------------
def test_min_clearance_stops_a_stalled_joint_before_contact(paper):
    """joint_3 stalls at 5 s (physics); the axis-distance rule set out of the way, the
    clearance rule at 2 mm stops the arm with no contact, and names its numbers. (Without a
    supervisor the forearm hits the plate at 10.1 s.)"""
    options = SupervisorOptions(stop_distance=1.0, warn_distance=1.0, min_clearance=0.002)
    faults = Faults(stall=Stall("joint_3", 5.0, 0.0))
    loop = build_loop(paper, faults=faults, supervisor=options, duration=14.0)
    log = loop.run()
    values, _ = metrics.compute(log, loop.scene.model)
    sup = values["supervisor"]
    assert sup["stop_rule"] == "clearance" and 5.0 < sup["stop_time_s"] < 10.1
    assert sup["stop_before_contact"] is True
    assert "true clearance" in sup["events"][0] and "< 2 mm" in sup["events"][0]
    assert values["whole_run"]["contacts"]["physics_steps_with_contact"] == 0
    assert values["whole_run"]["true_clearance_mm"]["min"] > 1.0


def test_contact_force_and_duration_are_measured(paper):
    """The same stall without a supervisor: contact from 10.1 s, with forces of tens of N
    and one contact lasting seconds."""
    loop = build_loop(paper, faults=Faults(stall=Stall("joint_3", 5.0, 0.0)), supervisor=False,
                      duration=14.0)  # fmt: skip
    values, _ = metrics.compute(loop.run(), loop.scene.model)
    contacts = values["whole_run"]["contacts"]
    assert contacts["max_force_n"] > 10.0 and 10.0 < contacts["max_force_s"] <= 14.0
    assert contacts["longest_contact_s"] > 1.0
    assert values["whole_run"]["true_clearance_mm"]["min"] < 0.0
    assert values["supervisor"]["first_contact_s"] == pytest.approx(10.1, abs=0.1)


def test_the_rule_needs_a_clearance_model_and_is_off_by_default(robot):
    assert SupervisorOptions().min_clearance is None
    supervisor = Supervisor(SupervisorOptions(min_clearance=0.002))
    with pytest.raises(InvalidInputError, match="no clearance model"):
        supervisor.reset(robot, 0.025)
    with pytest.raises(InvalidInputError, match="min_clearance"):
        SupervisorOptions(min_clearance=math.nan)
    c = cjik.InsertionConstraint(robot)
    supervisor.attach_clearance(Clearance(robot, OpeningGeometry(), c))
    supervisor.reset(robot, 0.025)  # now it has one
    assert (
        Supervisor(SupervisorOptions(), Clearance(robot, OpeningGeometry(), c)).clearance_rule
        is None
    )


def test_the_rule_checks_the_predicted_step(robot):
    """The measured clearance is fine, the command would take the arm below: stop."""
    c = cjik.InsertionConstraint(robot)
    c.engage(robot.q_home)
    clearance = Clearance(robot, OpeningGeometry(), c)
    supervisor = Supervisor(SupervisorOptions(min_clearance=0.035), clearance)
    supervisor.reset(robot, 0.025)
    solution = cjik.make_solver("cj", robot, c).solve(robot.q_home, np.zeros(6), 0.025)
    cmd, state = supervisor.step(0, 0.0, robot.q_home, 0.0, solution)
    assert state == "ok"  # 40 mm now and after a zero step
    moving = dataclasses.replace(solution, qdot=np.full(robot.nv, 0.4))
    ahead = clearance.distance_after(robot.q_home, moving.qdot, 0.025)
    assert ahead < 0.035 < clearance.distance(robot.q_home)
    _, state = supervisor.step(1, 0.025, robot.q_home, 0.0, moving)
    assert state == "stop" and supervisor.stop_event.rule == "clearance"
    assert f"{1e3 * ahead:.4g} mm predicted" in supervisor.stop_event.detail
