"""Joint torques on the wire: ``effort`` in /joint_states, out of the sim-robot, into the bridge.

The sim-robot publishes each arm joint's measured torque [N·m] (cjik.sim.torques.TorqueSensors,
gravity included, as ros2_kortex reports the Gen3's) and NaN for the flipper joints; the bridge
reads it by name into ``Bridge.torques`` and reacts to nothing yet. Loopback DDS only, a random
domain per test (the conftest ``dds`` fixture); every wait is bounded.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pinocchio as pin
import pytest
from conftest import until

import cjik
from cjik.ros import SENSOR_QOS, from_time, to_time
from cjik.ros import messages as m
from cjik.ros.bridge import Bridge, BridgeConfig
from cjik.sim.ros_robot import FLIPPER_JOINTS, SimRobot

DT = 1e-3
ARM = tuple(f"joint_{k}" for k in range(1, 8))
OK, WARN, ERROR = m.DiagnosticStatus.OK, m.DiagnosticStatus.WARN, m.DiagnosticStatus.ERROR
#: at rest on q0 the reading equals Pinocchio's g(q) to 1.5e-13 N·m (measured, |g| up to
#: 14.8 N·m on joint 2): the gravity compensation holds the arm, the servos do not sag
GRAVITY_TOL = 1e-9


@pytest.fixture(scope="module")
def physics():
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task

    return build_loop(load_task("paper_sine_x"), mode="physics", duration=1.0)


def _sim(physics, dds, **options) -> SimRobot:
    return SimRobot(
        physics.robot, physics.scene, physics.constraint, physics.q0, dds, **options
    )  # fmt: skip


def _heard(subscriber, stamp: float) -> m.JointState:
    """The joint state stamped ``stamp`` [s] (the last published: sensor QoS keeps a few)."""
    got: list = []
    until(
        lambda: any(
            abs(from_time(x.header.stamp) - stamp) < 1e-6
            for x in got.extend(subscriber.take()) or got
        )
    )
    return next(x for x in got if abs(from_time(x.header.stamp) - stamp) < 1e-6)


def _gravity(robot: cjik.Robot, q: np.ndarray) -> np.ndarray:
    model = robot.model
    return pin.computeGeneralizedGravity(model, model.createData(), q)


def test_the_sim_robot_publishes_the_arm_torques_as_effort(physics, dds, robot):
    sim = _sim(physics, dds)
    states = dds.subscriber("/joint_states", m.JointState, SENSOR_QOS)
    until(lambda: sim._states.matched() >= 1)
    sim._reset()
    sim.publish_state(999.0)  # before any step, as run() does
    first = _heard(states, 999.0)
    for k in range(500):  # 0.5 s at rest: no command, the servos hold q0
        sim.step(1000.0 + k * DT)
    msg = _heard(states, 1000.0 + 499 * DT)
    names = list(msg.name)
    assert names == sim.wire_names and len(msg.effort) == len(names)
    effort = dict(zip(names, msg.effort, strict=True))
    assert all(math.isnan(effort[f]) for f in FLIPPER_JOINTS)  # no sensor: NaN
    assert all(math.isfinite(effort[j]) for j in ARM)
    np.testing.assert_array_equal(msg.effort, sim.effort)  # TorqueSensors' last reading
    q = np.array(sim.data.qpos[sim.scene.qpos_index])
    g = _gravity(sim.robot, q)
    arm = np.array([effort[j] for j in ARM])
    ga = np.array([g[sim.robot.joint_names.index(j)] for j in ARM])
    error = np.max(np.abs(arm - ga))
    print(f"at rest: |effort - g(q)| max {error:.3g} N·m, |g| max {np.max(np.abs(ga)):.3g} N·m")
    assert error < GRAVITY_TOL
    assert np.max(np.abs(ga)) > 1.0  # the arm is loaded: the comparison means something
    # the first state (before any step) is g(q0) too: the servos start at rest on q0
    first = np.array([dict(zip(first.name, first.effort, strict=True))[j] for j in ARM])
    print(f"first state (no step yet): |effort - g(q0)| max {np.max(np.abs(first - ga)):.3g} N·m")
    assert np.max(np.abs(first - ga)) < GRAVITY_TOL

    # the bridge reads them by name: its torques are the published ones
    bridge = Bridge(robot, cjik.InsertionConstraint(robot), dds, BridgeConfig())
    until(lambda: sim._states.matched() >= 2)
    for k in range(30):
        sim.step(2000.0 + k * DT)
    arm_index = [robot.joint_names.index(j) for j in ARM]
    published = [sim.effort[sim.wire_names.index(j)] for j in ARM]
    until(lambda: bool(bridge.spin_once(2000.03) or True)
          and np.array_equal(bridge.torques[arm_index], published))  # fmt: skip
    assert math.isnan(bridge.torques[robot.flipper_index])
    assert bridge.effort_status == "present: 7 arm joints" and bridge.commanded


def test_torque_noise_is_seeded(physics, dds):
    a = _sim(physics, dds, torque_noise=0.1, torque_seed=5)
    for k in range(10):
        a.step(1000.0 + k * DT)
    quiet = _sim(physics, dds)
    for k in range(10):
        quiet.step(1000.0 + k * DT)
    noisy = np.array(a.effort)
    clean = np.array(quiet.effort)
    assert np.array_equal(np.isnan(noisy), np.isnan(clean))
    sensed = ~np.isnan(clean)
    assert 0 < np.max(np.abs(noisy[sensed] - clean[sensed])) < 0.6  # σ = 0.1 N·m, 7 draws
    a._reset()
    for k in range(10):
        a.step(1000.0 + k * DT)
    assert np.array_equal(np.array(a.effort)[sensed], noisy[sensed])  # the same draws again
    with pytest.raises(cjik.InvalidInputError):
        _sim(physics, dds, torque_noise=-0.1)


class FakeRobot:
    """A fake robot publishing joint states (shuffled, with an extra joint) and the effort."""

    def __init__(self, robot: cjik.Robot, dds) -> None:
        self.robot = robot
        self.bridge = Bridge(
            robot,
            cjik.InsertionConstraint(robot),
            dds,
            BridgeConfig(flipper_joints=(), status_rate=40.0),  # a status every cycle
        )
        self.states = dds.publisher("/joint_states", m.JointState, SENSOR_QOS)
        self.status = dds.subscriber("/cjik/status", m.DiagnosticArray)
        until(lambda: self.states.matched() >= 1)
        self.rng = random.Random(3)
        self.t = 100.0

    def publish(self, effort: dict[str, float] | list[float] | None) -> None:
        names = [*self.robot.joint_names, "wheel_left"]
        positions = [*(float(x) for x in self.robot.q_home), 1.5]
        order = list(range(len(names)))
        self.rng.shuffle(order)
        if isinstance(effort, dict):
            values = [effort.get(names[k], math.nan) for k in order]
        else:
            values = [] if effort is None else list(effort)
        self.t += 0.025
        self.states.write(
            m.JointState(
                header=m.Header(stamp=to_time(self.t)),
                name=[names[k] for k in order],
                position=[positions[k] for k in order],
                effort=values,
            )
        )

    def spin(self) -> list[m.DiagnosticStatus]:
        """Spin until the last state was read; the statuses published."""
        until(
            lambda: bool(self.bridge.spin_once(self.t)) and self.bridge.torque_stamp > self.t - 1e-6
        )
        got: list = []
        until(lambda: bool(got.extend(self.status.take()) or got))
        return [a.status[0] for a in got]


def _efforts(statuses) -> list[str]:
    return [kv.value for s in statuses for kv in s.values if kv.key == "effort"]


def test_the_bridge_reads_effort_by_name_in_any_order(robot, dds):
    fake = FakeRobot(robot, dds)
    torques = {name: 0.5 + k for k, name in enumerate(ARM)}
    torques["wheel_left"] = 99.0  # an extra joint: not read
    torques[robot.joint_names[robot.flipper_index]] = 7.0  # a platform joint: not read
    notes = []
    for _ in range(4):
        fake.publish(torques)
        statuses = fake.spin()
        notes += _efforts(statuses)
        assert all(s.level in (OK, WARN) for s in statuses)
    expected = np.full(robot.nv, math.nan)
    for name in ARM:
        expected[robot.joint_names.index(name)] = torques[name]
    np.testing.assert_array_equal(fake.bridge.torques, expected)
    assert fake.bridge.commanded
    assert notes == ["present: 7 arm joints"]  # said once
    # NaN for a joint without a reading is allowed
    fake.publish({**torques, "joint_7": math.nan})
    fake.spin()
    assert math.isnan(fake.bridge.torques[robot.joint_names.index("joint_7")])
    assert fake.bridge.torques[robot.joint_names.index("joint_6")] == torques["joint_6"]
    assert fake.bridge.efforts_ignored == 0


def test_absent_effort_is_said_once_and_the_bridge_still_commands(robot, dds):
    fake = FakeRobot(robot, dds)
    notes, levels = [], []
    published = fake.bridge.commands_published
    for _ in range(5):
        fake.publish(None)
        statuses = fake.spin()
        notes += _efforts(statuses)
        levels += [s.level for s in statuses]
    assert notes == ["absent: contact sensing off"]
    assert fake.bridge.effort_status == "absent: contact sensing off"
    assert ERROR not in levels and fake.bridge.commanded
    assert fake.bridge.commands_published >= published + 5
    assert np.all(np.isnan(fake.bridge.torques))
    assert fake.bridge.efforts_ignored == 0


@pytest.mark.parametrize("bad", ["short", "long", "inf"])
def test_a_bad_effort_is_ignored_not_an_error(robot, dds, bad):
    fake = FakeRobot(robot, dds)
    n = robot.nv + 1  # the names on the wire: the robot's and the extra wheel
    effort = {"short": [1.0] * (n - 1), "long": [1.0] * (n + 1), "inf": [math.inf] * n}[bad]
    notes, levels = [], []
    for _ in range(3):
        fake.publish(effort)
        statuses = fake.spin()
        notes += _efforts(statuses)
        levels += [s.level for s in statuses]
    print(notes)
    assert len(notes) == 1 and notes[0].startswith("ignored: ")
    assert ERROR not in levels and fake.bridge.commanded
    assert fake.bridge.efforts_ignored == 3
    assert np.all(np.isnan(fake.bridge.torques))
    # a good one afterwards is read, and said
    fake.publish({name: 1.0 for name in ARM})
    notes = _efforts(fake.spin())
    assert notes == ["present: 7 arm joints"]
    assert np.nansum(fake.bridge.torques) == 7.0
