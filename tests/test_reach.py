"""The reach from a posture (cjik.teleop.reach, ``cjik reach``): agreement with an independent
path-following computation, the named bound really at its limit, the shipped teleoperation
posture's reach, strict JSON and one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.cli.main import main
from cjik.teleop import Teleop, TeleopOptions
from cjik.teleop.reach import DIRECTIONS, Direction, ReachSettings, posture_reach, reach_along

T = 1 / 40
#: the smallest translation reach from the shipped `teleop` keyframe, measured by
#: `cjik reach teleop` (qp: 31.7 mm along +z) [m]; the test allows 1 mm less
TELEOP_SMALLEST = 0.0317
TRANSLATIONS = [d for d in DIRECTIONS if d.motion == "translation"]


@pytest.fixture(scope="module")
def home_reach(robot):
    """The translation reaches from home (qp, the controller's defaults)."""
    tel = Teleop(robot, cjik.InsertionConstraint(robot), "qp", period=T)
    return posture_reach(tel, robot.q_home, directions=TRANSLATIONS)


def _room(robot, q, j, moving_up):
    """The fraction of joint j's range left to the end it moves towards."""
    lower, upper = robot.position_limits
    return float((upper[j] - q[j] if moving_up else q[j] - lower[j]) / (upper[j] - lower[j]))


def _path(robot, q0, direction, s):
    """An independent computation: the exact constrained straight path (Newton on the 6 pose
    and 2 constraint equations, no controller), from q0 to s [m] along ``direction``."""
    c = cjik.InsertionConstraint(robot)
    c.engage(q0)
    start = robot.ee_pose(q0)
    q = np.array(q0)
    for x in np.linspace(0.0, s, max(2, int(s / 0.002) + 1))[1:]:
        goal = pin.SE3(start.rotation, start.translation + x * direction.unit)
        for _ in range(20):
            data = robot.forward(q)
            pose = data.oMf[robot.ee_frame_id]
            e = np.r_[
                pose.translation - goal.translation,
                pin.log3(pose.rotation @ goal.rotation.T),
                c.error(data=data),
            ]
            if np.max(np.abs(e)) < 1e-12:
                break
            J = pin.getFrameJacobian(
                robot.model, data, robot.ee_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            q = q - np.linalg.solve(np.vstack([J, c.error_jacobian(data=data)]), e)
    return q


def test_sideways_reach_from_home_agrees_with_the_constrained_path(robot, home_reach):
    """+y from home: the flipper height runs into its range end. Bisection on the exact
    path for where the flipper is 1 % (the controller's halt) and 2.5 % of its range from
    its upper end brackets the measured reach; at the measured reach the path's flipper
    height is the loop's."""
    plus_y = next(r for r in home_reach.reaches if r.direction.name == "+y")
    assert plus_y.bound.kind == "range_end" and plus_y.bound.joint == "flipper_height"
    assert plus_y.reason.startswith("flipper_height range end (at ")
    f = robot.flipper_index

    def at_room(room):
        a, b = 0.0, 0.05  # [m]
        for _ in range(25):
            m = 0.5 * (a + b)
            if _room(robot, _path(robot, robot.q_home, plus_y.direction, m), f, True) > room:
                a = m
            else:
                b = m
        return 0.5 * (a + b)

    s_halt, s_slow = at_room(TeleopOptions().range_halt), at_room(0.025)
    assert 0.010 < s_slow <= plus_y.reach <= s_halt + 1e-4, (s_slow, plus_y.reach, s_halt)
    q_path = _path(robot, robot.q_home, plus_y.direction, plus_y.reach)
    assert abs(q_path[f] - plus_y.q[f]) < 1e-3  # [m] the same posture
    assert plus_y.axis_distance < 1e-5


def test_the_named_bound_is_at_its_limit(robot, home_reach):
    """Every reach that ended at a range end ends with that joint between the halt (1 %)
    and half the slow-down zone (4 %) of its range from the end it moved towards; a capped
    reach got to the cap."""
    opts = TeleopOptions()
    for r in home_reach.reaches:
        if r.capped:
            assert r.reach >= r.cap and r.bound.joint == ""
            continue
        assert r.bound.kind == "range_end", r.reason
        j = robot.joint_index(r.bound.joint)
        moved = r.q[j] - robot.q_home[j]
        room = _room(robot, r.q, j, moved > 0)
        assert opts.range_halt - 1e-6 <= room <= opts.range_slow / 2, (r.direction.name, room)
        assert room == pytest.approx(r.bound.margin, abs=1e-3)  # what it says (one step before)
        assert r.axis_distance < 1e-5


def test_a_rotation_reach_and_a_cap(robot):
    """About −z from home the flipper stops the turn; with a small cap the run ends there."""
    tel = Teleop(robot, cjik.InsertionConstraint(robot), "qp", period=T)
    about = reach_along(tel, robot.q_home, Direction("rotation", 2, -1))
    assert about.bound.joint == "flipper_height" and 0.1 < about.reach < 0.25  # [rad]
    R0, R = robot.ee_pose(robot.q_home).rotation, robot.ee_pose(about.q).rotation
    turn = pin.log3(R @ R0.T)
    assert turn[2] == pytest.approx(-about.reach, abs=1e-9)
    assert np.linalg.norm(turn[:2]) < 2e-3  # about z only
    capped = reach_along(
        tel, robot.q_home, Direction("translation", 1, -1), ReachSettings(linear_cap=0.02)
    )
    assert capped.capped and 0.02 <= capped.reach < 0.021 and "cap" in capped.reason


def test_the_teleop_posture_has_the_measured_reach(capsys, tmp_path):
    """``cjik reach teleop --json``: strict JSON, twelve directions, the smallest translation
    at least the figure measured for the shipped keyframe; the figure is written."""
    figure = tmp_path / "reach.png"
    assert main(["reach", "teleop", "--json", "--figure", str(figure)]) == 0
    out, err = capsys.readouterr()

    def strict(name):
        raise ValueError(f"not strict JSON: {name}")

    doc = json.loads(out, parse_constant=strict)
    assert err == "" and doc["task"] == "teleop" and doc["posture"] == "teleop"
    assert [r["direction"] for r in doc["reaches"]] == [d.name for d in DIRECTIONS]
    smallest = doc["smallest_translation"]["reach"]
    assert smallest >= TELEOP_SMALLEST - 1e-3
    assert all(r["axis_distance_max_m"] < 1e-5 for r in doc["reaches"])
    assert figure.stat().st_size > 20_000


def test_the_teleop_keyframe_is_in_both_models():
    """The 10-DOF file, generated from the 8-DOF one, has the keyframe with the chassis level
    (the same tool pose)."""
    r8, r10 = cjik.load_robot("rosi_gen3"), cjik.load_robot("rosi_gen3_10dof")
    q8, q10 = r8.keyframes["teleop"], r10.keyframes["teleop"]
    assert np.array_equal(q10, np.insert(q8, 1, [0.0, 0.0]))
    assert np.allclose(r10.ee_pose(q10).homogeneous, r8.ee_pose(q8).homogeneous, atol=1e-12)


def test_printed_lines(capsys, robot):
    """One line per direction: the name, the reach and the bound."""
    q = ",".join(f"{x:.17g}" for x in robot.q_home)
    assert main(["reach", "paper_sine_x", f"--at={q}"]) == 0
    lines = capsys.readouterr().out.splitlines()
    plus_y = next(line for line in lines if line.strip().startswith("+y"))
    assert plus_y.split()[2] == "mm" and "flipper_height range end (at " in plus_y
    assert sum(1 for line in lines if line.strip().startswith("about ")) == 6
    assert lines[-2].startswith("smallest translation: ")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["reach", "nowhere"], "task file not found"),
        (["reach", "teleop", "--at", "nowhere"], "--at: no keyframe 'nowhere'"),
        (["reach", "teleop", "--at", "0.1,0.2"], "--at: needs 8 joint values"),
        (["reach", "teleop", "--at=nan,0,0,0,0,0,0,0"], "--at: the joint values must be finite"),
        (["reach", "teleop", "--at=0.5,0,0,0,0,0,0,0"], "--at: flipper_height = 0.5 is outside"),
        (["reach", "teleop", "--solver", "nope"], "--solver: unknown solver 'nope'"),
    ],
)
def test_bad_input_is_one_line_and_exit_1(capsys, argv, message):
    assert main(argv) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1
    assert err.startswith("cjik: error: ") and message in err, err


def test_the_structure_ends_a_reach_the_controller_would_go_on_with():
    """Along +x from the teleop posture the forearm nears the hole's rim before any bound
    of the controller: the reach ends within --margin (5 mm) of it, and an independent
    MuJoCo distance at the end posture agrees."""
    import json
    import subprocess
    import sys

    import mujoco

    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task

    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "reach", "teleop", "--json"],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    row = next(r for r in json.loads(done.stdout)["reaches"] if r["direction"] == "+x")
    assert row["bound"]["kind"] == "structure", row["reason"]
    assert 0.0 < row["bound"]["margin"] <= 0.005
    assert row["reach_mm"] == pytest.approx(71.2, abs=2.0)  # (the controller alone: 180 mm)
    scene = build_loop(load_task("teleop"), mode="kinematic", duration=0.025).scene
    data = mujoco.MjData(scene.model)
    data.qpos[scene.qpos_index] = row["q_end"]
    mujoco.mj_kinematics(scene.model, data)
    plate = [g for g in range(scene.model.ngeom) if scene.model.geom(g).name.startswith("plate")]
    arm = [g for g in range(scene.model.ngeom) if scene.model.geom(g).name.endswith("link_geom")]
    nearest = min(
        mujoco.mj_geomDistance(scene.model, data, a, p, 0.05, None) for a in arm for p in plate
    )
    assert nearest == pytest.approx(row["bound"]["margin"], abs=1e-6)
