"""cjik.ros.bridge: cjik.Teleop on ROS 2 topics, over real DDS (Cyclone DDS) on loopback.

A fake robot publishes joint states (shuffled, with an extra joint), a fake operator
TwistStamped and the deadman; the bridge is stepped with simulated time (spin_once) and its
commands are read back from DDS and fed to the fake robot as the new positions (a perfect
position tracker). Every test uses its own random domain id (1..200) with the loopback
configuration; every wait is bounded (5 s).
"""

from __future__ import annotations

import math
import os
import random
import signal
import threading
import time
import tracemalloc

import numpy as np
import pytest
from conftest import DDS_WAIT as WAIT
from conftest import until as _until

import cjik
from cjik.ros import SENSOR_QOS, to_time
from cjik.ros import messages as m
from cjik.ros.bridge import (
    Bridge,
    BridgeConfig,
    BridgeConfigError,
    flipper_command,
    flipper_height,
)
from cjik.teleop import State
from cjik.teleop.reasons import why

T = 1 / 40
TRAJ = "/joint_trajectory_controller/joint_trajectory"
FLIPPERS = ("flipper_fl", "flipper_fr", "flipper_rl", "flipper_rr")
OK, WARN, ERROR, STALE = (m.DiagnosticStatus.OK, m.DiagnosticStatus.WARN,
                          m.DiagnosticStatus.ERROR, m.DiagnosticStatus.STALE)  # fmt: skip


class Rig:
    """The bridge, a fake robot, a fake operator and listeners on one participant."""

    def __init__(self, robot, dds, config=None, flippers=False, **teleop_options):
        self.robot = robot
        self.constraint = cjik.InsertionConstraint(robot)
        config = config or BridgeConfig(flipper_joints=FLIPPERS if flippers else ())
        self.bridge = Bridge(robot, self.constraint, dds, config=config, **teleop_options)
        topics = config.topics
        self.states = dds.publisher(topics["joint_states"], m.JointState, SENSOR_QOS)
        self.twists = dds.publisher(topics["twist"], m.TwistStamped)
        self.spacenav = dds.publisher(topics["spacenav"], m.Twist)
        self.enable = dds.publisher(topics["enable"], m.Bool)
        kind = m.JointTrajectory if config.command_type == "trajectory" else m.Float64MultiArray
        self.commands = dds.subscriber(topics["command"], kind)
        self.status = dds.subscriber(topics["status"], m.DiagnosticArray)
        for endpoint in (self.states, self.twists, self.spacenav, self.enable):
            _until(lambda e=endpoint: e.matched() >= 1)
        self.flippers = flippers
        self.rng = random.Random(7)

    def publish_state(self, q, stamp, drop=None, nan=None) -> None:
        names = [n for n in self.robot.joint_names]
        positions = [float(x) for x in q]
        if self.flippers:
            i = self.robot.flipper_index
            alpha = self.robot.flipper.alpha(q[i])
            del names[i], positions[i]
            names += list(FLIPPERS)
            positions += [alpha] * 4
        names.append("wheel_left")  # an extra joint the bridge ignores
        positions.append(12.5)
        if nan is not None:
            positions[names.index(nan)] = math.nan
        pairs = [(n, p) for n, p in zip(names, positions, strict=True) if n != drop]
        self.rng.shuffle(pairs)
        self.states.write(
            m.JointState(
                header=m.Header(stamp=to_time(stamp)),
                name=[n for n, _ in pairs],
                position=[p for _, p in pairs],
            )
        )

    def command(self, v, stamp, frame="world") -> None:
        twist = m.Twist(linear=m.Vector3(*v[:3]), angular=m.Vector3(*v[3:]))
        self.twists.write(
            m.TwistStamped(header=m.Header(stamp=to_time(stamp), frame_id=frame), twist=twist)
        )

    def trajectories(self) -> list:
        return self.commands.take()

    def last_status(self) -> m.DiagnosticStatus:
        got: list = []
        _until(lambda: bool(got.extend(self.status.take()) or got))
        return got[-1].status[0]

    def q_of(self, traj: m.JointTrajectory) -> np.ndarray:
        """Robot q from a published trajectory's positions (flippers: h of their angle)."""
        pos = dict(zip(traj.joint_names, traj.points[0].positions, strict=True))
        q = np.empty(self.robot.nv)
        for i, name in enumerate(self.robot.joint_names):
            if self.flippers and i == self.robot.flipper_index:
                q[i] = flipper_height(self.robot.flipper, [pos[f] for f in FLIPPERS])
            else:
                q[i] = pos[name]
        return q

    def step(self, q, t, v=None, frame="world", **state) -> m.JointTrajectory | None:
        """Publish q at t (and a twist), spin, return the command published (or None)."""
        self.publish_state(q, t, **state)
        if v is not None:
            self.command(v, t, frame)
        self.bridge.spin_once(t)
        got: list = []
        if self.bridge.commands_published > self._published:
            _until(lambda: bool(got.extend(self.trajectories()) or got))
        self._published = self.bridge.commands_published
        return got[-1] if got else None

    _published = 0

    def drive(self, q, t0, steps, v=None, frame="world"):
        """A closed loop: the command's positions become the next measured q."""
        rows = []
        for k in range(steps):
            t = t0 + k * T
            traj = self.step(q, t, v, frame)
            assert traj is not None
            q = self.q_of(traj)
            rows.append((t, traj, q, self.constraint.axis_distance(q)))
        return rows, q


def _press(rig, on=True):
    rig.enable.write(m.Bool(on))


def test_the_end_effector_follows_a_world_twist_and_keeps_the_constraint(robot, dds):
    rig = Rig(robot, dds)
    q0 = robot.q_home.copy()
    v = np.array([0.01, -0.005, 0.004, 0, 0, 0])
    _press(rig)
    rows, q = rig.drive(q0, 0.0, 40, v)
    traj = rows[-1][1]
    assert list(traj.joint_names) == list(robot.joint_names)
    point = traj.points[0]
    assert m.from_duration(point.time_from_start) == pytest.approx(T, abs=1e-9)
    assert np.any(np.abs(point.velocities) > 0)
    moved = robot.ee_pose(q).translation - robot.ee_pose(q0).translation
    direction = v[:3] / np.linalg.norm(v[:3])
    along = moved @ direction
    assert along > 0.5 * 40 * T * np.linalg.norm(v[:3])  # smoothing ramps the start
    assert np.linalg.norm(moved - along * direction) < 0.05 * along
    assert max(r[3] for r in rows) <= 1e-5  # 0.01 mm
    status = rig.last_status()
    assert status.name == "cjik" and status.level in (OK, WARN)
    values = {kv.key: kv.value for kv in status.values}
    assert values["state"] == "following"
    assert set(values) == {
        "state", "solver status", "axis_distance_mm", "sigma_min", "scale", "reason"
    }  # fmt: skip
    assert float(values["axis_distance_mm"]) <= 0.01
    assert values["reason"] == why(rig.bridge.last_step.limits, rig.bridge.last_step.message)


def test_a_missing_joint_is_an_error_and_publishes_nothing(robot, dds):
    rig = Rig(robot, dds)
    _press(rig)
    assert rig.step(robot.q_home, 0.0, np.r_[0.01, 0, 0, 0, 0, 0], drop="joint_3") is None
    status = rig.last_status()
    assert status.level == ERROR and "joint_3" in status.message
    time.sleep(0.05)
    assert rig.trajectories() == [] and rig.bridge.commands_published == 0


def test_nan_and_out_of_order_states_are_errors_without_motion(robot, dds):
    rig = Rig(robot, dds)
    _press(rig)
    v = np.r_[0.01, 0, 0, 0, 0, 0]
    _, q = rig.drive(robot.q_home.copy(), 0.0, 10, v)
    t = 10 * T
    assert rig.step(q, t, v, nan="joint_2") is None
    assert rig.last_status().level == ERROR
    assert rig.step(q, t - 5 * T, v) is None  # older than the last state
    status = rig.last_status()
    assert status.level == ERROR and "out of order" in status.message
    assert rig.step(q, t + T, v) is not None  # a valid, newer state: moving again
    assert rig.last_status().level in (OK, WARN)


def test_joint_states_that_stop_are_stale_within_three_periods(robot, dds):
    rig = Rig(robot, dds)
    assert rig.bridge.spin_once(0.0) is None  # nothing yet
    assert rig.last_status().level == STALE
    _press(rig)
    _, q = rig.drive(robot.q_home.copy(), 0.0, 5, np.r_[0.01, 0, 0, 0, 0, 0])
    t_last = 4 * T
    published = rig.bridge.commands_published
    assert rig.bridge.spin_once(t_last + 2 * T) is not None  # 2 periods: still fresh
    assert rig.bridge.spin_once(t_last + 3.01 * T) is None
    status = rig.last_status()
    assert status.level == STALE and "stale" in status.message
    assert rig.bridge.commands_published == published + 1  # none while stale


@pytest.mark.parametrize("streaming", [True, False], ids=["streaming", "silent"])
def test_releasing_the_deadman_stops_within_a_quarter_second(robot, dds, streaming):
    rig = Rig(robot, dds)
    _press(rig)
    v = np.r_[0.0, 0.01, 0.0, 0, 0, 0]
    rows, q = rig.drive(robot.q_home.copy(), 0.0, 20, v)
    assert np.max(np.abs(rows[-1][1].points[0].velocities)) > 0
    _press(rig, False)
    t_release = 20 * T
    rows, q = rig.drive(q, t_release, 12, v if streaming else None)
    for t, traj, _, distance in rows:
        if t >= t_release + 0.25 - 1e-9:
            assert not np.any(traj.points[0].velocities), t
        assert distance <= 1e-5
    assert rig.bridge.last_step.state is State.IDLE


def test_the_flipper_mapping_round_trips(robot, dds):
    f = robot.flipper
    for alpha in (0.2, 0.7, 1.3):
        h = flipper_height(f, [alpha - 0.01, alpha + 0.01, alpha, alpha])
        assert h == pytest.approx(f.length * math.cos(alpha))
        back, rate = flipper_command(f, h, 0.01)
        assert back == pytest.approx(alpha) and rate == pytest.approx(f.alpha_rate(alpha, 0.01))
    _, rate = flipper_command(f, f.length, -0.01)  # α = 0: guarded, clipped to the limit
    assert math.isfinite(rate) and abs(rate) <= f.speed_limit
    rig = Rig(robot, dds, flippers=True)
    names = rig.bridge.ros_joint_names
    assert "flipper_height" not in names and set(FLIPPERS) <= set(names)
    q0 = robot.q_home.copy()
    traj = rig.step(q0, 0.0)  # deadman released: hold where it is
    pos = dict(zip(traj.joint_names, traj.points[0].positions, strict=True))
    alpha0 = robot.flipper.alpha(q0[robot.flipper_index])
    assert [pos[n] for n in FLIPPERS] == pytest.approx([alpha0] * 4, abs=1e-12)
    assert rig.q_of(traj) == pytest.approx(q0, abs=1e-12)
    _press(rig)  # and moving through the mapping keeps the constraint
    rows, q = rig.drive(q0, T, 20, np.r_[0, 0, 0.01, 0, 0, 0])
    assert max(r[3] for r in rows) <= 1e-5
    assert not np.allclose(q, q0)


def test_a_burst_of_twists_gives_one_command_from_the_latest_and_no_growth(robot, dds):
    rig = Rig(robot, dds)
    _press(rig)
    q = robot.q_home.copy()
    rig.step(q, 0.0)
    t = T

    def burst(t):
        for i in range(1000):
            rig.command(np.r_[1e-5 * i, 0, 0, 0, 0, 0], t - 1e-3 + 1e-6 * i)
        before = rig.bridge.commands_published
        traj = rig.step(q, t)
        assert rig.bridge.commands_published == before + 1
        twist, stamp, _, _ = rig.bridge.operator_command
        assert stamp == pytest.approx(t - 1e-3 + 999e-6, abs=1e-8)
        assert twist[0] == pytest.approx(999e-5)
        return traj

    burst(t)
    tracemalloc.start()
    try:
        t += T
        burst(t)
        first, _ = tracemalloc.get_traced_memory()
        for _ in range(5):
            t += T
            burst(t)
        last, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert last - first < 256 * 1024
    assert rig.trajectories() == []  # nothing queued behind


def test_velocity_commands_go_to_zero_on_a_fault(robot, dds):
    config = BridgeConfig(command_type="velocity", flipper_joints=())  # (Rig: flipper_height)
    rig = Rig(robot, dds, config=config)
    _press(rig)
    q = robot.q_home.copy()
    for k in range(10):
        msg = rig.step(q, k * T, np.r_[0.01, 0, 0, 0, 0, 0])
        assert isinstance(msg, m.Float64MultiArray) and len(msg.data) == robot.nv
        q = q + np.asarray(msg.data) * T
    assert np.any(msg.data)
    msg = rig.step(q, 10 * T, np.r_[0.01, 0, 0, 0, 0, 0], drop="joint_1")
    assert list(msg.data) == [0.0] * robot.nv
    assert rig.last_status().level == ERROR


def test_frames_of_the_twist_header(robot, dds):
    rig = Rig(robot, dds, config=BridgeConfig(base_frame="base_link"))
    frame = rig.bridge._frame_of
    for name in ("world", "", "universe", "base_link"):
        assert frame(name) == "world"
    assert frame("tool") == frame(robot.ee_site) == "tool"
    assert frame("insertion") == "insertion"
    assert frame("camera") is None


def test_run_halts_on_sigterm(robot, dds):
    rig = Rig(robot, dds)
    q = robot.q_home.copy()
    rig.publish_state(q, time.time())
    before = signal.getsignal(signal.SIGTERM)  # (an earlier test in this process may own it)
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
    start = time.monotonic()
    timer.start()
    try:
        cycles = rig.bridge.run(rate=40, duration=3.0)
    finally:
        timer.cancel()
    assert time.monotonic() - start < 1.5 and cycles >= 1
    got: list = []
    _until(lambda: bool(got.extend(rig.trajectories()) or got))
    _until(lambda: bool(got.extend(rig.trajectories())) or True, timeout=0.1)
    halt = got[-1].points[0]
    assert not np.any(halt.velocities)
    assert np.asarray(halt.positions) == pytest.approx(q, abs=1e-12)
    assert signal.getsignal(signal.SIGTERM) is before  # restored


def test_run_stops_on_its_event_from_another_thread(robot, dds):
    rig = Rig(robot, dds)
    stop = threading.Event()
    worker = threading.Thread(target=rig.bridge.run, kwargs={"duration": 3.0, "stop": stop})
    start = time.monotonic()
    worker.start()
    time.sleep(0.1)
    stop.set()
    worker.join(timeout=WAIT)
    assert not worker.is_alive() and time.monotonic() - start < 1.5


def test_config_from_toml(tmp_path):
    path = tmp_path / "bridge.toml"
    path.write_text(
        'command_type = "position"\nrate = 100\ndomain = 7\n'
        'flipper_joints = ["a", "b", "c", "d"]\n'
        '[topics]\njoint_states = "/robot/joint_states"\n'
        '[qos]\ntwist = "sensor"\n[joint_names]\njoint_1 = "arm_1"\n'
    )
    config = BridgeConfig.from_toml(path)
    assert config.command_type == "position" and config.rate == 100.0 and config.domain == 7
    assert config.period == pytest.approx(0.01)
    assert config.topics["joint_states"] == "/robot/joint_states"
    assert config.topics["command"] == "/forward_position_controller/commands"
    assert config.qos["twist"] == "sensor" and config.qos["joint_states"] == "sensor"
    assert config.qos["enable"] == "default"
    assert config.flipper_joints == ("a", "b", "c", "d")
    assert dict(config.joint_names) == {"joint_1": "arm_1"}
    assert BridgeConfig().rate == 40.0


def test_config_overrides_from_the_command_line(tmp_path):
    path = tmp_path / "bridge.toml"
    path.write_text("rate = 100\n")
    config = BridgeConfig.from_toml(path, command_type="velocity", rate=50.0)
    assert config.rate == 50.0 and config.command_type == "velocity"
    assert config.topics["command"] == "/forward_velocity_controller/commands"  # follows the type
    path.write_text('[topics]\ncommand = "/arm/commands"\n')
    config = BridgeConfig.from_toml(path, command_type="position")
    assert config.topics["command"] == "/arm/commands"  # named in the file: kept


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("rat = 40\n", ["unknown key 'rat'", "did you mean 'rate'"]),
        ('command_type = "effort"\n', ["command_type"]),
        ("rate = -1\n", ["rate"]),
        ("domain = 300\n", ["domain"]),
        ('flipper_joints = ["a", "b"]\n', ["flipper_joints"]),
        ('[qos]\ntwist = "fast"\n', ["qos.twist"]),
        ('[topics]\ntwst = "/x"\n', ["topics.twst"]),
        ('[topics]\ntwist = "/1x"\n', ["topics.twist"]),
        ("rate = [\n", ["not a valid TOML"]),
        ('[security]\nenclave = "nowhere"\n', ["security enclave", "no such directory"]),
        ('[security]\nenclav = "x"\n', ["security.enclav", "did you mean 'enclave'"]),
        ('[security]\ngovernance = "g.p7s"\n', ["security needs", "missing identity_cert"]),
    ],
)
def test_bad_config_is_a_one_line_error(tmp_path, text, words):
    path = tmp_path / "bridge.toml"
    path.write_text(text)
    with pytest.raises(BridgeConfigError) as info:
        BridgeConfig.from_toml(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    for word in words:
        assert word in message
    assert isinstance(info.value, cjik.CjikError)


def test_config_names_are_checked_against_the_robot(robot, dds):
    c = cjik.InsertionConstraint(robot)
    with pytest.raises(BridgeConfigError, match="joint_names.joint_9"):
        Bridge(robot, c, dds, BridgeConfig(joint_names={"joint_9": "x"}))
    with pytest.raises(BridgeConfigError, match="not distinct"):
        Bridge(robot, c, dds, BridgeConfig(joint_names={"joint_1": "joint_2"}))


def test_the_command_line_offers_the_bridges_command_types():
    from cjik.cli.wire import COMMAND_TYPES as offered
    from cjik.ros.bridge import COMMAND_TYPES

    assert offered == COMMAND_TYPES


def test_both_ends_default_to_the_four_flipper_angles():
    """The bridge and the sim-robot agree with no options: ROSI's four flipper angles."""
    from cjik.cli.wire import FLIPPER_JOINTS as offered
    from cjik.ros.bridge import FLIPPER_JOINTS

    sim_robot = pytest.importorskip("cjik.sim.ros_robot")
    assert BridgeConfig().flipper_joints == FLIPPER_JOINTS == offered
    assert sim_robot.FLIPPER_JOINTS == FLIPPER_JOINTS
    assert len(FLIPPER_JOINTS) == 4 and "flipper_height" not in FLIPPER_JOINTS


def test_a_flipper_mismatch_names_the_fix(robot, dds):
    """A robot publishing flipper_height to a bridge that takes the four angles (and the
    other way round): the status says how the two ends must agree."""
    rig = Rig(robot, dds, config=BridgeConfig())  # the angles; Rig publishes flipper_height
    assert rig.step(robot.q_home, 0.0) is None
    status = rig.last_status()
    assert status.level == ERROR and "flipper_front_left" in status.message
    assert "--flipper-height" in status.message
    rig = Rig(robot, dds, config=BridgeConfig(flipper_joints=()), flippers=True)
    assert rig.step(robot.q_home, 0.0) is None
    status = rig.last_status()
    assert status.level == ERROR and "flipper_height" in status.message
    assert "flipper_joints" in status.message


def test_the_status_goes_out_at_its_rate_and_at_once_on_a_change(robot, dds):
    """10 Hz while nothing changes (of a 100 Hz cycle), and in the very cycle the state
    changes; the twist-to-command latency of the last second in its values."""
    rate, age = 100.0, 0.003  # each twist stamped 3 ms before the cycle that uses it
    rig = Rig(robot, dds, BridgeConfig(rate=rate, status_rate=10.0, flipper_joints=()))
    _press(rig)
    q, seen = robot.q_home.copy(), []
    for k in range(150):  # 1.5 s
        t = 10.0 + k / rate
        rig.command(np.r_[0.01, 0, 0, 0, 0, 0], t - age)
        traj = rig.step(q, t)
        q = rig.q_of(traj)
        seen += [(t, s.status[0]) for s in rig.status.take()]
    following = [
        (t, s) for t, s in seen if {kv.key: kv.value for kv in s.values}["state"] == "following"
    ]
    assert 14 <= len(following) <= 17  # 1.5 s at 10 Hz (+ the change from idle)
    assert rig.bridge.statuses_published == len(seen)
    values = {
        kv.key: float(kv.value) for kv in following[-1][1].values if kv.key.startswith("latency")
    }
    assert set(values) == {"latency_p50_ms", "latency_p99_ms", "latency_max_ms"}
    assert (
        1e3 * age
        <= values["latency_p50_ms"]
        <= values["latency_p99_ms"]
        <= values["latency_max_ms"]
    )
    assert values["latency_max_ms"] < 1e3 * age + 50  # the stamp's age and this cycle's work
    # the release: halting, said in the same cycle
    _press(rig, False)
    t = 10.0 + 150 / rate
    rig.step(q, t)
    status = rig.last_status()
    assert {kv.key: kv.value for kv in status.values}["state"] == "halting"
