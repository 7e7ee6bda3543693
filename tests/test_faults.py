"""Fault injection (cjik.sim.faults) and the fault settings of task files ([sim], [faults])."""

from __future__ import annotations

import dataclasses
import textwrap

import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.experiments import metrics
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import load_task
from cjik.sim.disturbances import TrackingLag
from cjik.sim.faults import (
    DroppedCycles,
    Faults,
    FlipperLengthError,
    FlipperSlip,
    OpeningError,
    RegisterOpening,
    Stall,
    StalledJoint,
    perturbed_mjcf,
    perturbed_robot,
)

T = 0.025  # [s] the paper's control period


@pytest.fixture(scope="module")
def paper():
    return load_task("paper_sine_x")


def _run(task, duration=1.0, faults=None, solver="qp", **sim):
    options = dataclasses.replace(task.sim, mode="kinematic", **sim)
    loop = build_loop(task, solver, duration=duration, sim=options, faults=faults or Faults())
    return loop, loop.run()


def test_dropped_cycles_hold_the_last_command(paper):
    loop, log = _run(paper, faults=Faults(drop=0.3, seed=3))
    drops = next(d for d in loop.disturbances if isinstance(d, DroppedCycles)).dropped
    assert 0.15 * loop.samples < len(drops) < 0.45 * loop.samples  # p = 0.3 of 41 cycles
    for k in range(loop.samples):
        held = log.qdot_drive[k - 1] if k else np.zeros(loop.robot.nv)
        expected = held if k in drops else log.qdot_cmd[k]
        assert np.array_equal(log.qdot_drive[k], expected)
    _, again = _run(paper, faults=Faults(drop=0.3, seed=3))
    assert np.array_equal(again.qdot_drive, log.qdot_drive)  # seeded


@pytest.mark.parametrize("fraction", [0.0, 0.5])
def test_stalled_joint_executes_a_fraction_from_t_s(paper, robot, fraction):
    j = robot.joint_index("joint_3")
    _, log = _run(paper, duration=1.0, faults=Faults(stall=Stall("joint_3", 0.5, fraction)))
    moved = np.diff(log.q, axis=0)  # kinematic: q_{k+1} - q_k = executed_k T
    before, after = log.t[:-1] < 0.5 - 1e-9, log.t[:-1] >= 0.5 - 1e-9
    assert np.allclose(moved[before, j], log.qdot_drive[:-1][before, j] * T, atol=1e-15)
    assert np.allclose(moved[after, j], fraction * log.qdot_drive[:-1][after, j] * T, atol=1e-15)
    others = np.arange(robot.nv) != j
    assert np.allclose(moved[:, others], log.qdot_drive[:-1][:, others] * T, atol=1e-15)


def test_flipper_slip_is_invisible_to_the_encoders(paper, robot):
    f = robot.flipper_index
    _, log = _run(paper, duration=2.0, faults=Faults(slip=0.1))
    commanded = np.cumsum(log.qdot_drive[:-1, f]) * T
    true_change = log.q[1:, f] - log.q[0, f]
    assert np.allclose(true_change, 0.9 * commanded, atol=1e-12)  # ḣ_true = (1 - s) ḣ_cmd
    # the controller reads l_f cos α from the encoders: the commanded height, not the true one
    assert np.allclose(log.q_measured[1:, f] - log.q[0, f], commanded, atol=1e-12)
    # the log keeps the flippers' own height (no re-registration here: what was read)
    assert np.array_equal(log.height_read, log.q_measured[:, f])
    _, seen = _run(paper, duration=2.0, faults=Faults(slip=0.1, slip_observed=True))
    assert np.array_equal(seen.q_measured, seen.q)


def test_perturbed_mjcf_scales_links_and_flipper(robot):
    text = perturbed_mjcf(robot.mjcf_path, link_scale=1.02, flipper_scale=1.05)
    assert "flipper_length" in text and text.startswith("<mujoco")
    bad = perturbed_robot(robot, link_scale=1.02, flipper_scale=1.05)
    assert bad.joint_names == robot.joint_names and bad is not robot
    assert bad.flipper.length == pytest.approx(1.05 * robot.flipper.length)
    assert bad.position_limits[1][robot.flipper_index] == pytest.approx(1.05 * 0.3)
    m, mb = robot.model, bad.model
    for name in ("joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "joint_7"):
        jid = m.getJointId(name)  # the offset from the previous joint is the link
        assert np.linalg.norm(mb.jointPlacements[jid].translation) == pytest.approx(
            1.02 * np.linalg.norm(m.jointPlacements[jid].translation), rel=1e-12
        )
    mount = m.getJointId("joint_1")  # the arm's mount on the chassis stays (base_link's pos)
    base = (
        pin.SE3(m.jointPlacements[mount]).translation
        - pin.SE3(mb.jointPlacements[mount]).translation
    )
    assert np.linalg.norm(base) == pytest.approx(0.02 * 0.15643, rel=1e-9)  # shoulder_link's pos
    assert not bad.mjcf_path.exists()  # the temporary file is gone once loaded
    with pytest.raises(cjik.InvalidInputError, match="link_scale"):
        perturbed_mjcf(robot.mjcf_path, link_scale=-1.0)


def test_model_error_keeps_the_scene_true_and_registers_the_opening(paper, robot):
    loop, log = _run(paper, duration=4.0, faults=Faults(link_scale=1.01))
    assert loop.robot.mjcf_path != robot.mjcf_path  # the controller's model is perturbed
    assert any(isinstance(d, RegisterOpening) for d in loop.disturbances)
    # the controller sees the link on its registered opening, the true link drifts
    assert log.believed_axis_distance[0] < 1e-9
    assert np.nanmax(log.believed_axis_distance) < 1e-3 * 1e-3
    true = metrics.compute(log, loop.scene.model)[0]["whole_run"]["axis_distance_mm"]["max"]
    assert 0.05 < true < 0.5
    # the scene (and so the metrics) keep the true robot: the plate sits on its F_r
    home = cjik.InsertionConstraint(robot).pose(robot.q_home).translation
    assert np.allclose(loop.scene.opening_centre, home)


def test_flipper_length_error_maps_heights_and_speeds(robot):
    class Loop:
        pass

    loop = Loop()
    loop.robot = robot
    d = FlipperLengthError(1.05)
    d.reset(loop)
    q = np.array(robot.q_home)
    f = robot.flipper_index
    assert d.measure(0, q)[f] == pytest.approx(1.05 * q[f])
    qdot = np.ones(robot.nv)
    assert d.actuate(0.001, qdot)[f] == pytest.approx(1 / 1.05)
    assert np.array_equal(np.delete(d.actuate(0.001, qdot), f), np.ones(robot.nv - 1))


def test_opening_error_moves_the_believed_centre(paper):
    loop, log = _run(
        paper, duration=0.5, faults=Faults(opening_error=(0.002, 0.0, 0.0), opening_frame="plate")
    )
    u = loop.scene.plate_axes[:, 0]
    assert np.allclose(loop.constraint.opening, loop.scene.opening_centre + 0.002 * u)
    assert log.believed_axis_distance[0] == pytest.approx(0.002, rel=1e-6)  # u is lateral
    assert np.allclose(log.opening_centre, loop.scene.opening_centre)  # the plate did not move
    world = OpeningError([0.001, 0.0, 0.0]).opening(np.zeros(3), np.zeros(8))
    assert np.allclose(world, [0.001, 0.0, 0.0])


def test_control_rate_lower_than_planned(paper):
    loop, log = _run(paper, duration=1.0, faults=Faults(rate=20.0))
    assert loop.period == pytest.approx(0.05) and loop.solver_dt == pytest.approx(0.025)
    assert log.rate == pytest.approx(20.0) and log.t.shape == (21,)


def test_tracking_lag_per_joint(robot):
    tau = np.zeros(robot.nv)
    tau[4] = 0.1
    lag = TrackingLag(tau)

    class Loop:
        pass

    loop = Loop()
    loop.robot = robot
    lag.reset(loop)
    out = lag.actuate(0.01, np.ones(robot.nv))
    assert out[4] == pytest.approx(1 - np.exp(-0.1)) and np.allclose(np.delete(out, 4), 1.0)
    options = cjik.SimOptions(lag=tuple(tau))
    assert any(isinstance(d, TrackingLag) for d in options.disturbances(robot))
    with pytest.raises(cjik.InvalidInputError, match="1 or 8 values"):
        cjik.SimOptions(lag=(0.1, 0.2)).disturbances(robot)


def test_stalled_joint_checks():
    with pytest.raises(cjik.InvalidInputError, match="fraction"):
        Stall("joint_3", 1.0, 1.5)
    with pytest.raises(cjik.InvalidInputError, match="not a joint"):
        Faults(stall=Stall("joint_9")).disturbances(cjik.load_robot(), np.eye(3))
    assert StalledJoint(3, 0.0, 0.0).actuate(0.001, np.ones(8))[3] == 0.0
    with pytest.raises(cjik.InvalidInputError, match=r"\[0, 1\)"):
        FlipperSlip(1.0)


def test_describe():
    f = Faults(drop=0.05, stall=Stall("joint_3", 5.0), slip=0.02, link_scale=1.01, rate=20.0)
    text = f.describe()
    for part in ("drop 5 %", "joint_3 stalled from 5 s", "slip 2 %", "links ×1.01", "rate 20 Hz"):
        assert part in text
    assert Faults().describe() == "" and not Faults().any and f.any


# -- task files ------------------------------------------------------------------------------
GOOD = """
    [trajectory]
    type = "sine"
    amplitude = 0.01
    period = 4.0
"""


def _write(tmp_path, text):
    path = tmp_path / "task.toml"
    path.write_text(textwrap.dedent(GOOD) + textwrap.dedent(text))
    return path


def test_task_file_fault_settings(tmp_path):
    path = _write(
        tmp_path,
        """
        [sim]
        noise = 1e-4
        delay = 1
        lag = [0, 0, 0, 0, 0.1, 0, 0, 0]
        [faults]
        drop = 0.05
        slip = 0.02
        slip_observed = true
        link_scale = 1.01
        flipper_scale = 0.99
        opening_error = [0.001, 0, 0]
        opening_frame = "plate"
        rate = 20
        [faults.stall]
        joint = "joint_4"
        time = 2.5
        fraction = 0.25
        [supervisor]
        stop_distance = 0.001
        warn_distance = 0.0005
        stop_time = 0.2
        stop_on = ["infeasible", "singular"]
        """,
    )
    task = load_task(path)
    assert task.sim.noise == 1e-4 and task.sim.delay == 1 and task.sim.lag[4] == 0.1
    f = task.faults
    assert (f.drop, f.slip, f.slip_observed, f.link_scale, f.flipper_scale) == (
        0.05, 0.02, True, 1.01, 0.99,
    )  # fmt: skip
    assert f.opening_error == (0.001, 0.0, 0.0) and f.opening_frame == "plate" and f.rate == 20
    assert f.stall == Stall("joint_4", 2.5, 0.25)
    s = task.supervisor
    assert (s.stop_distance, s.warn_distance, s.stop_time) == (0.001, 0.0005, 0.2)
    assert s.stop_on == ("infeasible", "singular")
    loop = build_loop(task, duration=0.5, mode="kinematic")
    assert loop.supervisor is not None and loop.period == pytest.approx(0.05)
    assert "drop 5 %" in loop.faults and "noise σ 0.1 mrad" in loop.faults


@pytest.mark.parametrize(
    "text, key, problem",
    [
        ("[faults]\ndrop = 1.0\n", "faults", "drop must be a probability in [0, 1)"),
        ("[faults]\ndrop = -0.1\n", "faults.drop", "must be >= 0"),
        ("[faults]\nslip = 'lots'\n", "faults.slip", "must be a number, got string"),
        ("[faults]\nlink_scale = 3\n", "faults", "link_scale must be in [0.5, 2]"),
        ("[faults]\nopening_error = [1, 2]\n", "faults.opening_error", "list of 3 numbers"),
        ("[faults]\nopening_frame = 'tool'\n", "faults", "opening_frame must be one of world"),
        ("[faults]\nrate = 0\n", "faults", "rate must be finite and > 0"),
        ("[faults]\nstal = 1\n", "faults.stal", "unknown key 'stal' — did you mean 'stall'?"),
        ("[faults]\nmagic = 1\n", "faults.magic", "unknown key (valid keys here:"),
        ("[faults.stall]\ntime = 1\n", "faults.stall.joint", "missing (required)"),
        ("[faults.stall]\njoint = 'joint_3'\nfraction = 2\n", "faults.stall", "fraction"),
        ("[sim]\nlag = [-1]\n", "sim.lag", "must be >= 0"),
        ("[sim]\ndelay = -1\n", "sim.delay", "must be >= 0"),
        ("[supervisor]\nstop_on = ['ok']\n", "supervisor", "stop_on: unknown status 'ok'"),
        ("[supervisor]\nstop_on = 'singular'\n", "supervisor.stop_on", "a list of strings"),
        ("[supervisor]\nwarn_distance = 0.01\n", "supervisor", "must not exceed stop_distance"),
        ("[supervisor]\nstop_time = -1\n", "supervisor.stop_time", "must be >= 0"),
        ("[supervisor]\nenabled = 1\n", "supervisor.enabled", "true or false"),
    ],
)
def test_malformed_fault_settings(tmp_path, text, key, problem):
    path = _write(tmp_path, text)
    with pytest.raises(cjik.TaskFileError) as info:
        load_task(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: {key}")
    assert problem in message


@pytest.mark.parametrize(
    "text, problem",
    [
        ("[faults.stall]\njoint = 'joint_9'\n", "faults: stall joint 'joint_9' is not a joint"),
        ("[sim]\nnoise = [1e-4, 1e-4]\n", "noise needs 1 or 8 values"),
    ],
)
def test_fault_settings_checked_at_build(tmp_path, text, problem):
    task = load_task(_write(tmp_path, text))
    with pytest.raises(cjik.TaskFileError) as info:
        build_loop(task, duration=0.1, mode="kinematic")
    assert "\n" not in str(info.value) and problem in str(info.value)


def test_supervisor_can_be_disabled(tmp_path):
    task = load_task(_write(tmp_path, "[supervisor]\nenabled = false\n"))
    assert task.supervisor is None
    assert build_loop(task, duration=0.1, mode="kinematic").supervisor is None
    assert build_loop(task, duration=0.1, mode="kinematic", supervisor=True).supervisor is not None
