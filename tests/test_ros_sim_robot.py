"""cjik.sim.ros_robot.SimRobot in one process, on simulated time: forward-controller commands
(std_msgs/Float64MultiArray of positions or velocities), from a Bridge or written by hand.

The sim-robot, the bridge and the publishers share one participant on loopback DDS (a random
domain per test); the physics steps and the bridge's cycles are driven with a simulated
clock, so the watchdog and the timing are deterministic (only the DDS delivery is real, and
every wait for it is bounded).
"""

from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest

from cjik.ros import Participant, loopback_config, to_time
from cjik.ros import messages as m
from cjik.ros.bridge import COMMAND_TOPICS, Bridge, BridgeConfig, flipper_command
from cjik.sim.ros_robot import FLIPPER_JOINTS, SimRobot

TASK = "paper_sine_x"
DT = 1e-3
WAIT = 5.0  # [s] the longest a DDS delivery may take


@pytest.fixture(scope="module")
def loops():
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task

    task = load_task(TASK)
    return build_loop(task, mode="physics", duration=5.0), build_loop(
        task, mode="kinematic", duration=5.0
    )


@pytest.fixture
def dds():
    with Participant(random.randint(1, 200), loopback_config()) as participant:
        yield participant


def _sim(loops, dds, command_type, **options) -> SimRobot:
    physics, _ = loops
    return SimRobot(
        physics.robot,
        physics.scene,
        physics.constraint,
        physics.q0,
        dds,
        command_type=command_type,
        **options,
    )


def _q(sim: SimRobot) -> np.ndarray:
    return sim.data.qpos[sim.scene.qpos_index].copy()


def _drive(loops, dds, command_type: str, seconds: float = 2.5):
    """The bridge drives the sim-robot; the operator streams 1 cm/s along x from 0.2 s to
    1.2 s. Returns the sim-robot and the axis distance at every physics step."""
    physics, kinematic = loops
    sim = _sim(loops, dds, command_type)
    config = BridgeConfig(command_type=command_type, flipper_joints=FLIPPER_JOINTS)
    bridge = Bridge(kinematic.robot, kinematic.constraint, dds, config=config)
    twist = dds.publisher("/cjik/twist", m.TwistStamped)
    enable = dds.publisher("/cjik/enable", m.Bool)
    start = 1000.0
    distances = []
    for k in range(round(seconds / DT)):
        t = start + k * DT
        if k % 25 == 0:  # the bridge at 40 Hz; a short pause lets DDS deliver
            if 200 <= k < 1200:
                vel = m.Twist(linear=m.Vector3(0.01, 0.0, 0.0))
                twist.write(m.TwistStamped(m.Header(to_time(t), "world"), vel))
                enable.write(m.Bool(True))
            time.sleep(0.002)
            bridge.spin_once(t)
            time.sleep(0.002)
        sim.step(t)
        distances.append(sim.constraint.axis_distance(_q(sim)))
    return sim, np.array(distances), start


@pytest.mark.parametrize(
    "command_type, bar",
    # measured 0.0096 mm (velocities, as with trajectories) and 0.044 mm (positions: the
    # bridge's setpoints q + θ̇T start from the measured q, so the servos' lag stays)
    [("velocity", 2e-5), ("position", 1e-4)],
)
def test_forward_commands_follow_the_operator_and_stop(loops, dds, command_type, bar):
    sim, distances, start = _drive(loops, dds, command_type)
    robot = sim.robot
    moved = robot.ee_pose(_q(sim)).translation - robot.ee_pose(sim.q0).translation
    print(f"{command_type}: moved {1e3 * moved} mm, max axis distance "
          f"{1e3 * distances.max():.4f} mm, {sim.commands_received} commands, last motion "
          f"{sim.last_motion_time - start:.3f} s")  # fmt: skip
    assert sim.commands_rejected == 0, sim.rejections
    assert sim.commands_received > 80
    assert 0.008 < moved[0] < 0.0115, moved
    assert np.linalg.norm(moved[1:]) < 0.1 * moved[0], moved
    assert distances.max() < bar
    # the operator's last twist at 1.175 s: the bridge halts (0.1 s + 0.15 s), the arm settles
    assert sim.last_motion_time - start < 1.175 + 0.575
    assert sim.contact_steps == 0


def _wire(sim: SimRobot, q: np.ndarray) -> list[float]:
    """A position command (wire order) for robot positions q: the flipper as four angles."""
    out: list[float] = []
    for i, value in enumerate(q):
        if i == sim.robot.flipper_index:
            out += [flipper_command(sim.robot.flipper, value, 0.0)[0]] * 4
        else:
            out.append(float(value))
    return out


def _command(data: list[float]) -> m.Float64MultiArray:
    dim = m.MultiArrayDimension("joints", len(data), len(data))
    return m.Float64MultiArray(layout=m.MultiArrayLayout(dim=[dim]), data=list(data))


class Clock:
    """Steps the sim-robot on simulated time until a command has been taken."""

    def __init__(self, sim: SimRobot) -> None:
        self.sim, self.t = sim, 1000.0

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.sim.step(self.t)
            self.t += DT

    def deliver(self, publisher, msg) -> None:
        received = self.sim.commands_received
        publisher.write(msg)
        end = time.monotonic() + WAIT
        while self.sim.commands_received == received:
            assert time.monotonic() < end, "the command did not arrive"
            time.sleep(0.001)
            self.step()


@pytest.mark.parametrize("command_type", ["position", "velocity"])
def test_bad_forward_commands_are_rejected_and_never_move(loops, dds, command_type):
    sim = _sim(loops, dds, command_type)
    clock = Clock(sim)
    publisher = dds.publisher(COMMAND_TOPICS[command_type], m.Float64MultiArray)
    deadline = time.monotonic() + WAIT
    while publisher.matched() < 1:
        assert time.monotonic() < deadline
        time.sleep(0.005)
    n = len(sim.wire_names)
    good = _wire(sim, sim.q0) if command_type == "position" else [0.01] + [0.0] * (n - 1)
    bad = {
        "short": good[:-1],
        "long": [*good, 0.0],
        "empty": [],
        "nan": [math.nan, *good[1:]],
        "inf": [*good[:-1], math.inf],
        "flipper beyond 90 deg": [
            v if name not in FLIPPER_JOINTS else 2.0
            for v, name in zip(good, sim.wire_names, strict=True)
        ],
    }
    if command_type == "position":
        lower = sim.robot.position_limits[0]
        index = sim.robot.joint_names.index("joint_2")  # a joint with a range
        assert np.isfinite(lower[index])
        outside = sim.q0.copy()
        outside[index] = lower[index] - 0.1
        bad["outside the joint range"] = _wire(sim, outside)
    else:
        bad.pop("flipper beyond 90 deg")  # velocities: any flipper speed is a speed
    for data in bad.values():
        clock.deliver(publisher, _command(data))
        clock.step(20)
    print(sim.rejections)
    assert sim.commands_received == sim.commands_rejected == len(bad)
    assert math.isnan(sim.last_command_time) and not np.any(sim.qdot_cmd)
    np.testing.assert_array_equal(sim.q_ref, sim.q0)  # the reference never moved
    assert np.max(np.abs(_q(sim) - sim.q0)) < 1e-6
    assert any("values for the" in r for r in sim.rejections)
    assert any("not finite" in r for r in sim.rejections)
    # then a good one is taken
    clock.deliver(publisher, _command(good))
    assert sim.commands_rejected == len(bad) and sim.last_command_time == clock.t - DT


def test_velocities_start_from_the_measured_position_and_hold_after_a_tenth(loops, dds):
    sim = _sim(loops, dds, "velocity")
    clock = Clock(sim)
    publisher = dds.publisher(COMMAND_TOPICS["velocity"], m.Float64MultiArray)
    deadline = time.monotonic() + WAIT
    while publisher.matched() < 1:
        assert time.monotonic() < deadline
        time.sleep(0.005)
    idx = sim.scene.qpos_index
    j1 = sim.robot.joint_names.index("joint_1")
    sim.data.qpos[idx[j1 + 1]] += 1e-3  # the arm is not where the reference says
    speeds = [0.0] * len(sim.wire_names)
    speeds[sim.wire_names.index("joint_1")] = 0.05  # [rad/s]
    q_first = None
    for _ in range(8):  # 8 commands at 40 Hz
        clock.deliver(publisher, _command(speeds))
        if q_first is None:
            q_first = _q(sim)
            # the reference was the measured position when the first command came
            np.testing.assert_allclose(sim.q_ref, q_first, atol=0.05 * DT)
        clock.step(24)
    last = sim.last_command_time
    clock.step(200)
    held = sim.last_reference_change_time - last
    print(f"reference last moved {1e3 * held:.1f} ms after the last command")
    assert sim.hold_after - 2 * DT <= held <= sim.hold_after + DT
    assert sim.holds == 1 and not np.any(sim.qdot_cmd)
    travel = sim.q_ref[j1] - q_first[j1]
    assert travel == pytest.approx(0.05 * (last - sim.first_command_time + sim.hold_after), 0.05)
