"""Task files (cjik.experiments.taskfile) and the trajectories they name (cjik.control.trajectories)."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.control.trajectories import Bump, Circle, Hold, Sine, TwistStream
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import load_task, shipped_tasks

SHIPPED = ("paper_sine_x", "circle_yz", "speed_limit", "along_axis", "operator_stream")


def test_shipped_tasks_load():
    assert set(SHIPPED) <= set(shipped_tasks())
    for name in shipped_tasks():
        task = load_task(name)
        assert task.name == name
        assert task.solver in cjik.available_solvers()
        assert task.rate > 0 and task.duration > 0


def test_paper_task_is_the_papers_experiment():
    task = load_task("paper_sine_x")
    traj = task.trajectory
    assert isinstance(traj, Sine)
    assert traj.amplitude == 0.05 and traj.period == 40.0  # 0.05 sin(pi t / 20)
    assert traj.axis == (1.0, 0.0, 0.0) and traj.frame == "world"
    assert task.rate == 40.0 and task.duration >= 40.0
    assert task.sim.mode == "physics"
    assert (task.body, task.point, task.axes) == ("spherical_wrist_1_link", (0.0, 0.0, -0.05), "xy")


def test_build_gives_a_ready_loop():
    loop = build_loop(load_task("along_axis"), "cj", duration=0.5, mode="kinematic")
    assert loop.solver.name == "cj" and loop.samples == 21
    assert loop.options.mode == "kinematic"


def _write(tmp_path, text: str, name: str = "task.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


GOOD = """
    [trajectory]
    type = "sine"
    amplitude = 0.01
    period = 4.0
"""


@pytest.mark.parametrize(
    "text, key, problem",
    [
        ("[trajectory\ntype = 1", "", "not a valid TOML file"),
        ("colour = 'red'\n" + GOOD, "colour", "unknown key"),
        (GOOD + "colour = 'red'\n", "trajectory.colour", "unknown key (valid keys here: amplitude"),
        ("[control]\nrate = 40\n", "trajectory", "missing"),
        (GOOD + "[control]\nrate = 'fast'\n", "control.rate", "must be a number, got string"),
        (GOOD + "[control]\nrate = -40\n", "control.rate", "must be > 0"),
        (GOOD + "[control]\nduration = nan\n", "control.duration", "finite"),
        (GOOD + "[control]\nrte = 40\n", "control.rte", "unknown key"),
        ("[trajectory]\ntype = 'spiral'\n", "trajectory.type", "unknown trajectory type 'spiral'"),
        ("[trajectory]\ntype = 'sine'\namplitude = 0.01\n", "trajectory.period", "missing"),
        (
            "[trajectory]\ntype = 'sine'\namplitude = 0.01\nperiod = 0\n",
            "trajectory",
            "period must be",
        ),
        (
            "[trajectory]\ntype = 'sine'\namplitude = 0.01\nperiod = 1\naxis = [1, 0]\n",
            "trajectory.axis",
            "list of 3 numbers",
        ),
        (
            "[trajectory]\ntype = 'sine'\namplitude = 0.01\nperiod = 1\nframe = 'tool'\n",
            "trajectory",
            "frame",
        ),
        (GOOD + "[solver]\nname = 'magic'\n", "solver.name", "unknown solver 'magic'"),
        (
            GOOD + "[solver]\ndrift_gain = true\n",
            "solver.drift_gain",
            "must be a number, got boolean",
        ),
        (GOOD + "[solver.options.magic]\nx = 1\n", "solver.options.magic", "unknown solver"),
        (
            GOOD + "[solver.options.cj]\nno_such_option = 1\n",
            "solver.options.cj.no_such_option",
            "unknown option 'no_such_option' (valid: ",
        ),
        (GOOD + "[gains]\nkp = [1, 2]\n", "gains.kp", "3 numbers"),
        (GOOD + "[gains]\nko = -1\n", "gains.ko", ">= 0"),
        (GOOD + "[sim]\nmode = 'warp'\n", "sim", "mode must be one of"),
        (GOOD + "[sim]\ndelay = 1.5\n", "sim.delay", "integer"),
        (GOOD + "[sim]\nnoise = -0.1\n", "sim", "noise"),
        (GOOD + "[limits]\nsaturate = 'yes'\n", "limits.saturate", "true or false"),
        (GOOD + "[scene]\nopening_radius = 0.5\n", "scene", "too large"),
        (GOOD + "[scene]\nhole_sides = 3\n", "scene", "hole_sides"),
        (GOOD + "[robot]\nstart = 'home'\nname = 3\n", "robot.name", "must be a string"),
        (
            GOOD + "[robot]\nlimits = 'ros2-kortex'\n",
            "robot.limits",
            "unknown limit profile 'ros2-kortex'; valid names: ros2_kortex, urdf — did you mean",
        ),
        (GOOD + "[robot]\nlimits = 1\n", "robot.limits", "must be a string, got integer"),
        (GOOD + "[robot]\nlimit = 'urdf'\n", "robot.limit", "unknown key 'limit' — did you mean"),
        (
            "[trajectory]\ntype = 'twist_stream'\nfile = 'nowhere.csv'\n",
            "trajectory",
            "cannot read twist stream",
        ),
    ],
)
def test_malformed_files(tmp_path, text, key, problem):
    path = _write(tmp_path, text)
    with pytest.raises(cjik.TaskFileError) as info:
        load_task(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}")
    assert problem in message


def test_missing_file(tmp_path):
    with pytest.raises(
        cjik.TaskFileError, match=r"no_such\.toml: task file not found.*paper_sine_x"
    ):
        load_task(tmp_path / "no_such.toml")
    with pytest.raises(cjik.TaskFileError, match="task file not found"):
        load_task("no_such_task")


@pytest.mark.parametrize(
    "text, problem",
    [
        (GOOD + "[solver.options.cj]\non_limit = 'never'\n", "solver: unknown on_limit 'never'"),
        (GOOD + "[insertion]\nbody = 'no_link'\n", "insertion: unknown body 'no_link'"),
        (GOOD + "[robot]\nstart = 'nowhere'\n", "robot.start: no keyframe 'nowhere'"),
        (GOOD + "[robot]\nstart = [0.1, 0.2]\n", "robot.start: needs 8 joint values"),
        (GOOD + "[robot]\nname = 'no_robot'\n", "robot.name: unknown robot"),
    ],
)
def test_entries_checked_when_built(tmp_path, text, problem):
    """Entries that need the robot or the solver are checked by build(), same message form."""
    path = _write(tmp_path, text)
    task = load_task(path)
    with pytest.raises(cjik.TaskFileError) as info:
        build_loop(task, duration=0.1, mode="kinematic")
    assert str(info.value).startswith(f"{path}: {problem}")


def test_twist_stream_bad_csv(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,vx,vy,vz,wx,wy,wz\n0,0,0,0,0,0,0\n0,1,0,0,0,0,0\n")
    path = _write(tmp_path, "[trajectory]\ntype = 'twist_stream'\nfile = 'bad.csv'\n")
    with pytest.raises(cjik.TaskFileError, match="strictly increase"):
        load_task(path)


# -- trajectories ---------------------------------------------------------------------------
START = pin.SE3(pin.exp3(np.array([0.3, -0.2, 0.5])), np.array([0.3, -0.6, 0.95]))
R_INSERTION = pin.exp3(np.array([-0.9, 0.4, 0.2]))


def _twist_from_poses(reference, t: float, h: float = 1e-6) -> np.ndarray:
    """World-aligned twist by central differences of the pose."""
    (a, _), (b, _) = reference(t - h), reference(t + h)
    v = (b.translation - a.translation) / (2 * h)
    w = pin.log3(b.rotation @ a.rotation.T) / (2 * h)
    return np.concatenate([v, w])


@pytest.mark.parametrize(
    "trajectory",
    [
        Sine(0.05, 40.0),
        Sine(0.02, 3.0, (0.0, 1.0, 1.0), "insertion"),
        Bump(0.04, 10.0),
        Circle(0.02, 20.0, "yz", (0.0, 0.0, 1.0), 5.0),
        Circle(0.03, 7.0, "zx", (1.0, 1.0, 0.0), -8.0),
    ],
)
def test_twist_is_the_derivative_of_the_pose(trajectory):
    reference = trajectory.bind(START, R_INSERTION)
    pose0, _ = reference(0.0)
    assert np.allclose(pose0.translation, START.translation) and np.allclose(
        pose0.rotation, START.rotation
    )
    for t in np.linspace(0.1, 19.0, 12):
        _, twist = reference(t)
        assert np.allclose(twist, _twist_from_poses(reference, t), atol=1e-7)


def test_paper_sine_formula():
    reference = Sine(0.05, 40.0).bind(START, R_INSERTION)
    for t in (0.0, 5.0, 10.0, 27.3, 40.0):
        pose, twist = reference(t)
        expected = START.translation + np.array([0.05 * math.sin(math.pi * t / 20), 0.0, 0.0])
        assert np.allclose(pose.translation, expected, atol=1e-15)
        assert np.allclose(pose.rotation, START.rotation)
        assert twist[0] == pytest.approx(0.05 * math.pi / 20 * math.cos(math.pi * t / 20))
        assert np.allclose(twist[1:], 0.0)


def test_bump_goes_deeper_along_the_link_and_back():
    reference = Bump(0.04, 10.0).bind(START, R_INSERTION)
    deepest, _ = reference(5.0)
    assert np.allclose(deepest.translation - START.translation, -0.04 * R_INSERTION[:, 2])
    back, twist = reference(10.0)
    assert np.allclose(back.translation, START.translation) and np.allclose(twist, 0.0, atol=1e-15)


def test_hold():
    pose, twist = Hold().bind(START, R_INSERTION)(3.0)
    assert pose.isApprox(START) and not np.any(twist)


def test_twist_stream_integrates_the_twists(tmp_path):
    csv = tmp_path / "s.csv"
    csv.write_text("t,vx,vy,vz,wx,wy,wz\n0,0.01,0,0,0,0,0.1\n1,0,-0.02,0,0,0,0\n2,0,0,0,0,0,0\n")
    reference = TwistStream(str(csv)).bind(START, R_INSERTION)
    pose, twist = reference(0.5)
    assert np.allclose(pose.translation, START.translation + [0.005, 0, 0])
    assert np.allclose(pose.rotation, pin.exp3(np.array([0, 0, 0.05])) @ START.rotation)
    assert np.allclose(twist, [0.01, 0, 0, 0, 0, 0.1])
    pose, twist = reference(1.5)
    assert np.allclose(pose.translation, START.translation + [0.01, -0.01, 0])
    assert np.allclose(pose.rotation, pin.exp3(np.array([0, 0, 0.1])) @ START.rotation)
    end, twist = reference(5.0)
    assert np.allclose(end.translation, START.translation + [0.01, -0.02, 0]) and not np.any(twist)


def test_shipped_operator_stream_is_smooth_with_pauses():
    task = load_task("operator_stream")
    samples = task.trajectory.samples
    speeds = np.linalg.norm(samples[:, 1:4], axis=1)
    assert samples[-1, 0] >= task.duration
    assert np.max(speeds) <= 0.015 * 1.2  # spacemouse-like: at most ~15 mm/s
    assert np.mean(speeds == 0.0) > 0.15  # pauses
    dt = np.diff(samples[:, 0])
    assert np.max(np.abs(np.diff(samples[:, 1:], axis=0)) / dt[:, None]) < 0.1  # no jumps


def test_opening_kind_builds_a_sliding_constraint(tmp_path):
    path = _write(tmp_path, GOOD + "[insertion]\nkind = 'opening'\n")
    loop = build_loop(load_task(path), "cj", duration=0.25, mode="kinematic")
    assert isinstance(loop.constraint, cjik.OpeningConstraint)
    assert np.allclose(loop.constraint.opening, loop.scene.opening_centre)
    bad = _write(tmp_path, GOOD + "[insertion]\nkind = 'slot'\n", "bad.toml")
    with pytest.raises(cjik.TaskFileError, match=r"insertion\.kind: must be one of point, opening"):
        load_task(bad)


def test_the_robots_limit_profile(tmp_path):
    """``[robot] limits``: the profile the task's robot is loaded with (default "urdf")."""
    from cjik.experiments.taskhead import build_controller, load_task_head

    plain = load_task(_write(tmp_path, GOOD))
    assert plain.limits is None and plain.limit_profile == "urdf"
    path = _write(tmp_path, GOOD + "[robot]\nlimits = 'ros2_kortex'\n", "kortex.toml")
    task = load_task(path)
    assert task.limits == task.limit_profile == "ros2_kortex"
    assert load_task_head(path).limits == "ros2_kortex"
    loop = build_loop(task, "qp", duration=0.1, mode="kinematic")
    assert loop.robot.limits.profile == "ros2_kortex"
    assert loop.robot.acceleration_limits[1] == 1.0
    robot, _, _ = build_controller(task)
    assert robot.limits.profile == "ros2_kortex"
    assert build_controller(task, "urdf")[0].limits.profile == "urdf"  # (the bridge's choice)
    assert build_loop(plain, "qp", duration=0.1, mode="kinematic").robot.limits.profile == "urdf"
