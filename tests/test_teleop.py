"""The streaming teleoperation controller, driven by scripted operators: kinematic loops
(regular and jittery update periods) and MuJoCo physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

import cjik
from cjik.limits import step_bounds
from cjik.teleop import State, Teleop, TeleopOptions
from cjik.teleop.devices import (
    FileDevice,
    MouseDevice,
    ScriptedDevice,
    SpaceMouse,
    write_device_csv,
)

T = 0.025


def _teleop(robot, solver="qp", constraint=None, **options):
    c = cjik.InsertionConstraint(robot) if constraint is None else constraint
    tel = Teleop(robot, c, solver, period=T, **options)
    tel.reset(robot.q_home)
    return tel, c


def _drive(robot, tel, c, operator, duration, intervals=None, q=None):
    """A kinematic loop: operator(t) → [(twist, stamp, frame, deadman)] commands, then one
    update; q += θ̇ × (the interval to the next update). Checks every step's bounds over the
    interval the solver planned for and returns the per-step record."""
    q = robot.q_home.copy() if q is None else q
    t, k, rows = 0.0, 0, []
    while t < duration:
        for cmd in operator(t):
            tel.command(*cmd)
        step = tel.update(q, t)
        lower, upper = step_bounds(robot, q, T)
        assert np.all(step.qdot <= upper + 1e-12) and np.all(step.qdot >= lower - 1e-12)
        dt = T if intervals is None else intervals[k % len(intervals)]
        rows.append((t, step, q.copy(), c.axis_distance(q)))
        q = q + step.qdot * dt
        t, k = t + dt, k + 1
    return rows, q


def test_world_frame_is_followed(robot):
    tel, c = _teleop(robot)
    p0 = robot.ee_pose(robot.q_home).translation
    v = np.array([0.01, -0.005, 0.004])

    def operator(t):
        return [(np.r_[v, 0, 0, 0], t, "world", True)] if t < 2.0 else []

    rows, q = _drive(robot, tel, c, operator, 3.0)
    moved = robot.ee_pose(q).translation - p0
    along = moved @ v / np.linalg.norm(v)
    # 2 s of command, then up to 0.125 s until the timeout and a 0.15 s ramp
    assert 2.0 * np.linalg.norm(v) < along < 2.2 * np.linalg.norm(v)
    assert np.linalg.norm(moved - along * v / np.linalg.norm(v)) < 5e-5  # on the line
    assert max(r[3] for r in rows) <= 1e-5  # 0.01 mm
    assert rows[-1][1].state is State.IDLE and not np.any(rows[-1][1].qdot)


@pytest.mark.parametrize("frame", ["tool", "insertion"])
def test_tool_and_insertion_frames_are_followed(robot, frame):
    tel, c = _teleop(robot, solver="cj")
    q0 = robot.q_home
    R = robot.ee_pose(q0).rotation if frame == "tool" else c.pose(q0).rotation
    p0 = robot.ee_pose(q0).translation
    axis = np.array([0.0, 0.0, 1.0])  # the tool's / F_r's z (the link axis for F_r)

    def operator(t):
        return [(np.r_[0.01 * axis, 0, 0, 0], t, frame, True)] if t < 1.0 else []

    rows, q = _drive(robot, tel, c, operator, 1.5)
    moved = robot.ee_pose(q).translation - p0
    direction = R @ axis
    assert moved @ direction > 0.009  # along the frame's z, within the frame's turn
    assert np.linalg.norm(moved - (moved @ direction) * direction) < 0.05 * np.linalg.norm(moved)
    assert max(r[3] for r in rows) <= 1e-5


def test_a_stale_stream_halts_within_the_bound(robot):
    tel, c = _teleop(robot)
    last = 1.0

    def operator(t):
        return [(np.r_[0.02, 0, 0, 0, 0, 0.1], t, "world", True)] if t <= last else []

    rows, _ = _drive(robot, tel, c, operator, 2.0)
    timeout = last + tel.options.command_timeout
    zero = next(t for t, s, _, _ in rows if t > timeout and not np.any(s.qdot))
    assert zero - timeout <= 0.25
    states = [s.state for t, s, _, _ in rows if timeout < t < zero]
    assert states and all(s is State.HALTING for s in states)
    speeds = [np.linalg.norm(s.qdot) for t, s, _, _ in rows if timeout < t <= zero]
    assert all(b <= a + 1e-3 for a, b in zip(speeds, speeds[1:], strict=False))  # decreasing
    assert all(not np.any(s.qdot) for t, s, _, _ in rows if t >= zero)  # and stays zero
    assert max(r[3] for r in rows) <= 1e-5


def test_deadman_release_and_repress(robot):
    tel, c = _teleop(robot)
    twist = np.r_[0.015, 0.0, -0.01, 0.0, 0.0, 0.0]

    def operator(t):
        return [(twist, t, "world", not 1.0 <= t < 2.0)]

    rows, _ = _drive(robot, tel, c, operator, 3.0)
    zero = next(t for t, s, _, _ in rows if t >= 1.0 and not np.any(s.qdot))
    assert zero - 1.0 <= 0.25
    assert all(not np.any(s.qdot) for t, s, _, _ in rows if zero <= t < 2.0)
    # re-pressed: the reference starts at the measured pose, the speed ramps up from zero
    after = [(t, s, q) for t, s, q, _ in rows if t >= 2.0]
    t2, first, q2 = after[0]
    assert np.linalg.norm(tel.law(robot.ee_pose(q2), robot.ee_pose(q2))) == 0.0
    assert np.linalg.norm(first.twist[:3]) <= tel.options.max_linear_accel * T * 1.5 + 1e-9
    speeds = [np.linalg.norm(s.twist[:3]) for _, s, _ in after[:10]]
    assert all(b >= a - 1e-9 for a, b in zip(speeds, speeds[1:], strict=False))
    assert max(r[3] for r in rows) <= 1e-5


def test_jittery_update_periods_keep_the_opening(robot, rng):
    """Updates 5-60 ms apart at 1 cm/s: the solver plans for 25 ms, the drives hold each
    command for an interval it does not know."""
    tel, c = _teleop(robot)
    intervals = rng.uniform(0.005, 0.060, size=400)
    direction = np.array([1.0, 0.5, -0.3]) / np.linalg.norm([1.0, 0.5, -0.3])

    def operator(t):
        return [(np.r_[0.01 * direction, 0, 0, 0], t, "world", True)]

    rows, _ = _drive(robot, tel, c, operator, 4.0, intervals=intervals)
    assert max(r[3] for r in rows) <= 5e-5  # 0.05 mm
    assert all(r[1].state is State.FOLLOWING for r in rows[1:])


def test_a_long_push_to_the_edge_of_the_workspace(robot):
    """5 cm/s in one direction for 8 s: the slow-downs stop the arm at the edge (a range
    end, a singularity or the insertion depth), no bound is exceeded, the opening held."""
    tel, c = _teleop(robot)

    def operator(t):
        return [(np.r_[0.05, 0.02, -0.03, 0.0, 0.0, 0.0], t, "world", True)]

    rows, q = _drive(robot, tel, c, operator, 8.0)
    lower, upper = robot.position_limits
    assert np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12)
    assert max(r[3] for r in rows) <= 5e-5
    last = rows[-1][1]
    assert last.scale < 0.05 and last.message  # slowed to a stop, and says why
    assert np.linalg.norm(last.qdot) < 0.01


def test_bad_input_is_refused_and_the_last_command_stays(robot):
    tel, c = _teleop(robot)
    tel.command([0.01, 0, 0, 0, 0, 0], 0.0)
    for bad in ([np.nan, 0, 0, 0, 0, 0], [np.inf] * 6, [0.0] * 5, "fast"):
        with pytest.raises(cjik.InvalidInputError):
            tel.command(bad, 0.01)
    with pytest.raises(cjik.InvalidInputError, match="frame"):
        tel.command([0.0] * 6, 0.01, frame="elbow")
    with pytest.raises(cjik.InvalidInputError, match="stamp"):
        tel.command([0.0] * 6, float("nan"))
    step = tel.update(robot.q_home, 0.02)
    assert step.state is State.FOLLOWING and tel.operator_twist[0] > 0  # the first command
    with pytest.raises(cjik.InvalidInputError, match="shape"):
        tel.update(robot.q_home[:5], 0.03)
    with pytest.raises(cjik.InvalidInputError, match="reset"):
        Teleop(robot, cjik.InsertionConstraint(robot)).update(robot.q_home, 0.0)


def test_out_of_order_stamps_are_ignored(robot):
    tel, _ = _teleop(robot)
    assert tel.command([0.01, 0, 0, 0, 0, 0], 1.0)
    assert not tel.command([-0.05, 0, 0, 0, 0, 0], 0.5)  # older: ignored
    tel.update(robot.q_home, 1.0)
    assert tel.operator_twist[0] > 0


def test_a_nonfinite_measurement_stops_the_arm(robot):
    tel, _ = _teleop(robot)
    tel.command([0.01, 0, 0, 0, 0, 0], 0.0)
    tel.update(robot.q_home, 0.0)
    q = robot.q_home.copy()
    q[3] = np.nan
    step = tel.update(q, T)
    assert step.state is State.STOPPED and "non_finite" in step.message
    for k in range(2, 12):  # the supervisor's ramp (0.1 s), then zero until reset
        later = tel.update(robot.q_home, k * T)
    assert later.state is State.STOPPED and not np.any(later.qdot)
    tel.reset(robot.q_home)
    assert tel.state is State.IDLE


def test_motion_scaling_locks_and_deadband(robot):
    tel, c = _teleop(robot, linear_scale=0.5, locks=(False, True, False, False, False, False))
    p0 = robot.ee_pose(robot.q_home).translation

    def operator(t):  # y locked, z inside the deadband (2 % of 0.1 m/s)
        return [(np.r_[0.02, 0.02, 0.001, 0, 0, 0], t, "world", True)] if t < 1.0 else []

    rows, q = _drive(robot, tel, c, operator, 1.5)
    moved = robot.ee_pose(q).translation - p0
    assert 0.0095 < moved[0] < 0.0125  # half of 2 cm/s for 1 s (+ the timeout and ramp)
    assert abs(moved[1]) < 2e-4 and abs(moved[2]) < 2e-4


def test_the_insertion_depth_stays_inside_the_segment(robot):
    """Pushing the link deeper along its own axis: the opening stays depth_margin inside
    the inserted link's segment (both constraint kinds)."""
    for constraint in (
        cjik.InsertionConstraint(robot),
        cjik.OpeningConstraint(robot, "spherical_wrist_1_link"),
    ):
        tel, c = _teleop(robot, solver="qp", constraint=constraint)

        def operator(t):  # along F_r's −z: the link goes deeper into the opening
            return [(np.r_[0, 0, -0.03, 0, 0, 0], t, "insertion", True)]

        rows, q = _drive(robot, tel, c, operator, 4.0)
        from cjik.teleop.controller import _depth, _segment

        segment = _segment(robot, c)
        length = np.linalg.norm(segment[1] - segment[0])
        depths = [_depth(c, r[2], segment) for r in rows]
        assert min(depths) >= tel.options.depth_margin - 1e-4
        assert max(depths) <= length - tel.options.depth_margin + 1e-4
        assert abs(depths[-1] - depths[0]) > 0.01  # it did move first
        assert max(r[3] for r in rows) <= 5e-5


def test_a_pose_target_is_reached(robot):
    tel, c = _teleop(robot)
    goal = robot.ee_pose(robot.q_home)
    goal.translation = goal.translation + np.array([0.01, 0.0, -0.005])

    def operator(t):
        tel.target(goal, t)
        return []

    rows, q = _drive(robot, tel, c, operator, 3.0)
    assert np.linalg.norm(robot.ee_pose(q).translation - goal.translation) < 2e-4
    assert max(r[3] for r in rows) <= 1e-5


def test_options_are_checked(robot):
    c = cjik.InsertionConstraint(robot)
    with pytest.raises(cjik.InvalidInputError, match="unknown Teleop option"):
        Teleop(robot, c, speed=3)
    with pytest.raises(cjik.InvalidInputError, match="singular_halt"):
        TeleopOptions(singular_halt=0.1)
    with pytest.raises(cjik.InvalidInputError, match="locks"):
        TeleopOptions(locks=(True,))
    with pytest.raises(cjik.InvalidInputError, match="command_timeout"):
        TeleopOptions(command_timeout=-1.0)


# -- devices ------------------------------------------------------------------------------
def test_file_device_delivers_each_row_once_and_is_silent_in_gaps(tmp_path):
    rows = np.array(
        [[0.0, 0.01, 0, 0, 0, 0, 0, 1], [0.01, 0.02, 0, 0, 0, 0, 0, 1], [0.5, 0, 0, 0, 0, 0, 0, 0]]
    )
    device = FileDevice(write_device_csv(tmp_path / "op.csv", rows))
    first = device.read(0.025)  # the two first rows are due: the latest wins
    assert first.stamp == 0.01 and first.twist[0] == 0.02 and first.deadman
    assert device.read(0.05) is None and device.read(0.4) is None  # a gap: silent
    last = device.read(0.5)
    assert last is not None and not last.deadman
    (tmp_path / "bad.csv").write_text("t,vx\n0,1\n")
    with pytest.raises(cjik.InvalidInputError, match="header"):
        FileDevice(tmp_path / "bad.csv")


class FakeHID:
    """A pyspacemouse device object: read() returns its state (no device attached here)."""

    def __init__(self, states):
        self.states = list(states)

    def read(self):
        return self.states.pop(0) if self.states else None


class State6:
    def __init__(self, t, x=0.0, yaw=0.0, buttons=(0, 0)):
        self.t, self.x, self.y, self.z = t, x, 0.0, 0.0
        self.roll, self.pitch, self.yaw, self.buttons = 0.0, 0.0, yaw, list(buttons)


def test_spacemouse_maps_axes_buttons_and_ignores_stale_reports():
    hid = FakeHID([State6(0.1, x=0.5, yaw=-1.0, buttons=(1, 0)), State6(0.1), State6(0.2, x=2.0)])
    mouse = SpaceMouse(max_linear=0.04, max_angular=0.2, device=hid)
    a = mouse.read(0.1)
    assert np.allclose(a.twist, [0.02, 0, 0, 0, 0, -0.2]) and a.deadman
    assert mouse.read(0.15) is None  # the same report again
    b = mouse.read(0.2)
    assert b.twist[0] == pytest.approx(0.04) and not b.deadman  # clipped; button released


# -- physics ------------------------------------------------------------------------------
def test_teleop_in_mujoco_physics():
    """The conveyor scene, physics at 1 kHz: the operator's twist followed with the opening
    within 0.01 mm of the axis (measured 0.0088 mm: the servos' start transient), no
    contact, a halt after the stream stops."""
    from cjik.experiments.metrics import compute
    from cjik.experiments.teleop import teleop_loop

    device = ScriptedDevice(lambda t: ([0.01, 0, 0, 0, 0, 0], True) if t < 2.0 else None)
    loop = teleop_loop(cjik.load_task("paper_sine_x"), device, solver="qp", duration=3.0)
    log = loop.run()
    metrics, _ = compute(log, loop.scene.model)
    whole = metrics["whole_run"]
    assert whole["axis_distance_mm"]["max"] <= 0.01
    assert whole["contacts"]["samples_with_contact"] == 0
    assert whole["speed_limits"]["samples_over_limit"] == 0
    assert log.controller_state[-1] == "idle" and not np.any(log.qdot_cmd[-1])
    assert {"following", "halting", "idle"} <= set(log.controller_state.tolist())
    moved = log.p_des[-1] - log.p_des[0]
    assert 0.019 < moved[0] < 0.023


class DraggedMouse(MouseDevice):
    """The viewer's mouse, dragging the target 1 cm along x and 5° about z over 1 s."""

    def read(self, now):
        if self._data is not None:
            if not hasattr(self, "start"):
                self.start = (
                    self._data.mocap_pos[self._mocap].copy(),
                    self._data.mocap_quat[self._mocap].copy(),
                )
            s = min(now, 1.0)
            self._data.mocap_pos[self._mocap] = self.start[0] + np.array([0.01 * s, 0.0, 0.0])
            half = np.radians(5.0) * s / 2
            dq = np.array([np.cos(half), 0.0, 0.0, np.sin(half)])  # about world z
            quat = np.zeros(4)
            import mujoco

            mujoco.mju_mulQuat(quat, dq, self.start[1])
            self._data.mocap_quat[self._mocap] = quat
        return super().read(now)


def test_a_target_dragged_with_the_mouse_is_followed():
    """The scene's mocap target as a pose goal, in MuJoCo physics."""
    import pinocchio as pin

    from cjik.experiments.metrics import compute
    from cjik.experiments.teleop import teleop_loop

    device = DraggedMouse()
    loop = teleop_loop(cjik.load_task("paper_sine_x"), device, solver="qp", duration=3.0)
    log = loop.run()
    metrics, _ = compute(log, loop.scene.model)
    target = device.read(3.0).pose
    reached = loop.robot.ee_pose(log.q[-1])
    assert np.linalg.norm(reached.translation - target.translation) < 3e-4
    assert np.degrees(np.linalg.norm(pin.log3(reached.rotation.T @ target.rotation))) < 0.05
    assert metrics["whole_run"]["axis_distance_mm"]["max"] <= 0.02
    assert metrics["whole_run"]["contacts"]["samples_with_contact"] == 0


def test_the_mouse_needs_a_target_in_the_scene(robot):
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))  # the robot alone: no target
    with pytest.raises(cjik.InvalidInputError, match="no mocap body 'teleop_target'"):
        MouseDevice().attach(model, mujoco.MjData(model))


# -- the ros2_kortex profile: acceleration bounds in the stream ----------------------------------
def _kortex_stream(solver, fast, twist, commanded, steps):
    """Teleop on the ros2_kortex robot, fed ``twist`` (world) for ``commanded`` steps, then
    silent; kinematic. Returns (worst arm |θ̇|, worst |Δθ̇| / (a_max T), worst axis distance
    [m], the time from the last command to θ̇ = 0 [s] or None, the arm's speed then)."""
    robot = cjik.load_robot("rosi_gen3", limits="ros2_kortex")
    c = cjik.InsertionConstraint(robot)
    tel = Teleop(robot, c, solver, period=T, solver_options={"fast": fast})
    q = robot.q_home.copy()
    tel.reset(q)
    a = robot.acceleration_limits
    arm = [robot.joint_index(f"joint_{k}") for k in range(1, 8)]
    previous = np.zeros(robot.nv)
    speed = change = distance = 0.0
    stopped, at_last = None, 0.0
    for k in range(steps):
        if k < commanded:
            tel.command(twist, stamp=k * T, frame="world", deadman=True)
        step = tel.update(q, k * T)
        speed = max(speed, float(np.max(np.abs(step.qdot[arm]))))
        change = max(change, float(np.max(np.abs(step.qdot - previous) / (a * T))))
        if k == commanded - 1:
            at_last = float(np.max(np.abs(step.qdot[arm])))
        if k >= commanded and stopped is None and not np.any(step.qdot):
            stopped = (k - commanded + 1) * T
        if stopped is not None:
            assert not np.any(step.qdot)  # (and stays at rest)
        previous, q = step.qdot, q + step.qdot * T
        distance = max(distance, c.axis_distance(q))
    if getattr(tel.solver, "_fast", None) is not None:
        assert not tel.solver._fast.handbacks
    return speed, change, distance, stopped, at_last


@pytest.mark.parametrize("solver", ["qp", "cj"])
def test_a_saturating_stream_keeps_the_kortex_limits(solver):
    """A constant twist far beyond max_linear / max_angular for 10 s (the arm runs into its
    range ends' slow-downs), then silence: no arm joint beyond 0.8727 rad/s, no change
    beyond a_max T, the opening held (measured: 0.1 µm), the same for the kernel and the
    readable path."""
    twist = np.array([1.0, -1.0, 1.0, 2.0, -2.0, 2.0])
    runs = [_kortex_stream(solver, fast, twist, 400, 480) for fast in (True, False)]
    for speed, change, distance, stopped, _ in runs:
        assert speed <= 0.8727 * (1 + 1e-12) and speed > 0.87  # (the speed limit reached)
        assert change <= 1.0 + 1e-9
        assert distance <= 1e-4, distance
        assert stopped is not None
    assert runs[0][:3] == pytest.approx(runs[1][:3], rel=1e-6)


def test_the_stale_halt_takes_as_long_as_the_acceleration_limits_need():
    """The stream stops with the arm at speed: the halt (0.1 s timeout, 0.15 s ramp: done in
    0.25 s without acceleration limits) brakes at a_max until zero is inside the bounds —
    from 0.85 rad/s at 1.0 rad/s² that is 0.85 s more — and no faster than the limits allow;
    the opening held all along."""
    twist = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.0])  # joint_3 near 0.87 rad/s at 0.85 s
    speed, change, distance, stopped, at_last = _kortex_stream("qp", True, twist, 34, 120)
    assert at_last > 0.8 and change <= 1.0 + 1e-9 and distance <= 1e-6
    least = 0.1 + at_last / 1.0  # the timeout, then braking at 1.0 rad/s² from that speed
    assert least - T <= stopped <= least + 0.1, (stopped, least)
    assert stopped - 0.1 > 0.25 + 0.5  # (not within 0.25 s of the timeout: 0.6 s more)
    plain = cjik.load_robot("rosi_gen3")  # without acceleration limits: within 0.25 s
    tel = Teleop(plain, cjik.InsertionConstraint(plain), "qp", period=T)
    q = plain.q_home.copy()
    tel.reset(q)
    for k in range(60):
        if k < 34:
            tel.command(twist, stamp=k * T, deadman=True)
        step = tel.update(q, k * T)
        q = q + step.qdot * T
        if k >= 34 and not np.any(step.qdot):
            break
    assert (k - 33) * T - tel.options.command_timeout <= 0.25 + T  # within 0.25 s of the timeout


@pytest.mark.parametrize("period", [1 / 40, 1 / 500])
def test_the_halts_and_the_deadman_are_the_same_at_servo_rate(robot, period):
    """The stale-command halt and a deadman release end at the same times at 40 and 500 Hz
    (Teleop's clock, not its cycle count), and the opening is held at both rates."""
    c = cjik.InsertionConstraint(robot)
    tel = Teleop(robot, c, "qp", period=period)
    q = robot.q_home.copy()
    tel.reset(q)
    twist = np.r_[0.01, 0.0, -0.005, 0.0, 0.0, 0.05]
    rows = []
    for k in range(round(3.0 / period)):
        t = k * period
        if t <= 1.0:  # 1 s of commands, then silence
            tel.command(twist, t)
        elif 1.8 <= t <= 2.4:  # 0.5 s of commands, then the deadman released with them going on
            tel.command(twist, t, deadman=t < 2.3)
        step = tel.update(q, t)
        rows.append((t, step, c.axis_distance(q)))
        q = q + step.qdot * period
    timeout = 1.0 + tel.options.command_timeout

    def zero_after(t0: float) -> float:
        return next(t for t, s, _ in rows if t > t0 and not np.any(s.qdot))

    # halting from the timeout, at rest within the ramp (+ a period of either rate)
    assert zero_after(timeout) - timeout <= tel.options.halt_time + period + 1e-9
    assert zero_after(timeout) - timeout >= tel.options.halt_time - 2 * period
    assert all(
        s.state is State.HALTING for t, s, _ in rows if timeout + period < t < zero_after(timeout)
    )
    assert zero_after(2.3) - 2.3 <= tel.options.halt_time + period + 1e-9
    assert max(d for _, _, d in rows) <= 1e-5  # the opening within 0.01 mm


def test_the_true_clearance_slows_a_push_towards_the_rim(robot):
    """Pushing along +x brings the forearm towards the rim (the model's clearance from 40 mm
    to 7.6 mm in 5 s at 2 cm/s without the slow-down); with a Clearance given, the motion
    towards it is slowed from clearance_slow and halted at clearance_halt, named so."""
    from cjik.constraints.clearance import Clearance, OpeningGeometry

    def push(clearance):
        c = cjik.InsertionConstraint(robot)
        model = Clearance(robot, OpeningGeometry(), c)
        options = {"clearance_slow": 0.02, "clearance_halt": 0.01}
        tel = Teleop(robot, c, "qp", period=T, supervisor=False,
                     clearance=model if clearance else None, **options)  # fmt: skip
        q = robot.q_home.copy()
        tel.reset(q)
        lowest, kinds = math.inf, set()
        for k in range(200):
            tel.command(np.r_[0.02, 0, 0, 0, 0, 0], k * T)
            step = tel.update(q, k * T)
            kinds |= {x.kind for x in step.limits}
            q = q + step.qdot * T
            lowest = min(lowest, model.distance(q))
        return lowest, kinds, step

    free, free_kinds, _ = push(False)
    held, kinds, last = push(True)
    assert free < 0.008 and "clearance" not in free_kinds
    # never below clearance_halt (10 mm), the approach slowing linearly towards it (11.9 mm
    # after 5 s)
    assert 0.0099 <= held < 0.013
    assert "clearance" in kinds and last.scale < 0.2  # (11.7 mm: (11.7 − 10) / (20 − 10))
    with pytest.raises(cjik.InvalidInputError):
        TeleopOptions(clearance_slow=0.001, clearance_halt=0.002)


def test_a_task_with_a_clearance_table_gives_teleop_its_model(tmp_path):
    """`[clearance]` in the task file reaches the teleop controller's slow-down; without
    it there is none (the slow-down costs a cycle's time, so it is asked for)."""
    from cjik.experiments.taskfile import load_task
    from cjik.experiments.teleop import teleop_loop
    from cjik.teleop.devices import ScriptedDevice

    text = load_task("paper_sine_x").path.read_text()
    path = tmp_path / "with_clearance.toml"
    path.write_text(text + '\n[clearance]\nbodies = ["forearm_link", "spherical_wrist_1_link"]\n')
    device = ScriptedDevice(lambda t: None)
    plain = teleop_loop(load_task("paper_sine_x"), device, mode="kinematic", duration=0.1)
    watched = teleop_loop(load_task(path), device, mode="kinematic", duration=0.1)
    assert plain.teleop.clearance is None
    assert watched.teleop.clearance is not None
    assert watched.teleop.clearance.bodies == ("forearm_link", "spherical_wrist_1_link")
