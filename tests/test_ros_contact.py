"""The bridge feels the rim: ``[sensing]`` in its TOML, each joint state's effort to Teleop's
contact sensing, ``/cjik/contact_wrench`` and the contact in ``/cjik/status``.

On loopback DDS (the conftest ``dds`` fixture: a random domain, Cyclone DDS bound to
127.0.0.1, multicast off) with :class:`cjik.sim.ros_robot.SimRobot` in this process, stepped
by the test on a simulated wall clock: joint states at 1 kHz (the Gen3's rate under
ros2_kortex) with torque noise σ 0.05 N·m, the real opening 10 mm off along the plate's u
axis from where the bridge engages (``opening_error``), the operator pushing along +x at
5 cm/s; the bridge cycles at 40 Hz. Every wait is bounded.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import until

import cjik
from cjik.ros import DEFAULT_QOS, SENSOR_QOS, from_time, to_time
from cjik.ros import messages as m
from cjik.ros.bridge import Bridge, BridgeConfig, BridgeConfigError, BridgeSensing

OK, WARN = m.DiagnosticStatus.OK, m.DiagnosticStatus.WARN
SIGMA = 0.05  # the sim-robot's torque noise [N·m]
RATE = 1000.0  # joint states [Hz]
DT = 1e-3  # the physics step [s]
CYCLE = 25  # physics steps per bridge cycle (40 Hz)


@pytest.fixture(scope="module")
def physics():
    from cjik.experiments.build import build_loop

    return build_loop(cjik.load_task("paper_sine_x"), mode="physics", duration=1.0)


@pytest.fixture(scope="module")
def thresholds_file(tmp_path_factory):
    """Calibrated on 3 s of the task with the sim-robot's noise, for samples at 1 kHz."""
    from cjik.experiments.build import calibrate_task
    from cjik.sensing.contact import save_thresholds
    from cjik.sim.torques import SensorOptions

    task = dataclasses.replace(
        cjik.load_task("paper_sine_x"), sensors=SensorOptions(torque_noise=SIGMA, seed=3)
    )
    thresholds, about = calibrate_task(task, "qp", duration=3.0, rate=RATE)
    assert about["dt"] == pytest.approx(1.0 / RATE)
    return save_thresholds(tmp_path_factory.mktemp("th") / "th.json", thresholds, **about)


# -- the configuration ---------------------------------------------------------------------------
def test_the_sensing_table(thresholds_file, tmp_path):
    toml = tmp_path / "bridge.toml"
    (tmp_path / "th.json").write_bytes(thresholds_file.read_bytes())
    toml.write_text(
        '[sensing]\nenabled = true\nthresholds = "th.json"\nreaction = "reregister"\n'
        "backoff = 0.003\nspeed = 0.02\n"
    )
    config = BridgeConfig.from_toml(toml)
    s = config.sensing
    assert config.sensing_on and s.thresholds == str((tmp_path / "th.json").resolve())
    assert s.dt == pytest.approx(1e-3) and s.observer_gain == 50.0  # the file's
    assert s.reaction.mode == "reregister" and s.reaction.backoff == 0.003
    assert s.loaded is not None and s.loaded.size == 7
    assert s.offset_time == 30.0  # a task file's default; 0: off
    off = {"enabled": True, "thresholds": "th.json", "offset_time": 0}
    assert BridgeConfig.from_dict({"sensing": off}, base=tmp_path).sensing.offset_time is None
    assert not BridgeConfig().sensing_on and BridgeSensing().loaded is None
    assert BridgeConfig.from_dict({"sensing": {"enabled": False}}).sensing_on is False
    bad = [
        ({"enabled": True}, "required"),
        ({"enabled": True, "thresholds": "nope.json"}, "cannot read"),
        ({"enabled": True, "thresholds": "th.json", "state_rate": 100.0}, "every 1 ms"),
        ({"enabled": True, "thresholds": "th.json", "gain": 20.0}, "K_O = 50"),
        ({"enabled": True, "thresholds": "th.json", "reaction": "back"}, "reaction"),
        ({"enabled": "yes"}, "true or false"),
        ({"enabeld": True}, "unknown key sensing.enabeld"),
        ({"state_rate": -1.0}, "state_rate"),
    ]
    for table, match in bad:
        with pytest.raises(BridgeConfigError, match=match):
            BridgeConfig.from_dict({"sensing": table}, base=tmp_path)


# -- on the wire -----------------------------------------------------------------------------------
class Wire:
    """The sim-robot, the bridge and an operator on one loopback participant."""

    def __init__(self, physics, dds, config: BridgeConfig, opening_error=(0.0, 0.0)) -> None:
        from cjik.sim.ros_robot import SimRobot

        self.sim = SimRobot(
            physics.robot, physics.scene, physics.constraint, physics.q0, dds,
            torque_noise=SIGMA, torque_seed=7, state_rate=RATE, opening_error=opening_error,
        )  # fmt: skip
        self.sim_rate = RATE
        deep = m.with_depth(DEFAULT_QOS, 1000)
        self.wrenches = dds.subscriber("/cjik/contact_wrench", m.WrenchStamped, deep)
        self.statuses = dds.subscriber("/cjik/status", m.DiagnosticArray, deep)
        self.twist = dds.publisher("/cjik/twist", m.TwistStamped)
        self.enable = dds.publisher("/cjik/enable", m.Bool)
        self.reset = dds.publisher("/cjik/reset", m.Bool)
        self.dds, self.config, self.physics = dds, config, physics

    def start(self) -> Bridge:
        robot = self.physics.robot
        constraint = cjik.InsertionConstraint(robot, "spherical_wrist_1_link", [0, 0, -0.05])
        self.bridge = Bridge(robot, constraint, self.dds, self.config, solver="qp")
        until(lambda: self.sim._states.matched() >= 1 and self.twist.matched() >= 1
              and self.enable.matched() >= 1 and self.statuses.matched() >= 1)  # fmt: skip
        self.sim._reset()
        self.wall = 1000.0
        self.sim.publish_state(self.wall)
        self.first_contact = math.nan
        return self.bridge

    def cycle(self, push: float = 0.05):
        """25 physics steps (25 joint states), the operator's twist, one bridge cycle."""
        for _ in range(CYCLE):
            self.wall += DT
            self.sim.step(self.wall)
            if self.sim.contact_steps and math.isnan(self.first_contact):
                self.first_contact = self.wall
        self.enable.write(m.Bool(True))
        header = m.Header(stamp=to_time(self.wall), frame_id="world")
        self.twist.write(m.TwistStamped(header=header, twist=m.Twist(m.Vector3(push, 0, 0))))
        newest = self.wall - 1.0 / self.sim_rate - 1e-6  # the last state's stamp is after it
        step = self.bridge.spin_once(self.wall)  # (local delivery: every state is there)
        if self.bridge.torque_stamp <= newest:  # (else take the rest)
            until(lambda: bool(self.bridge.spin_once(self.wall))
                  and self.bridge.torque_stamp > newest)  # fmt: skip
            step = self.bridge.last_step
        return step


def _values(status: m.DiagnosticArray) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.status[0].values}


def test_a_push_onto_the_rim_is_published_as_the_contact_wrench(physics, dds, thresholds_file,
                                                                  tmp_path):  # fmt: skip
    """The arm comes onto the rim at 3.795 s; the bridge detects it 12 ms later (the
    first sample over a threshold), enters ``contact``, backs off 2 mm and holds: 24
    physics steps of contact. /cjik/contact_wrench carries the estimate at each joint state
    while it is detected (stamped as the state, in ``world``, in the plate's plane, torque
    zero), then zeros once; /cjik/status is WARN with the contact's values; the bag has the
    topic."""
    from mcap.reader import make_reader

    from cjik.ros.bag import Recorder

    config = BridgeConfig(
        status_rate=40.0, sensing=BridgeSensing(enabled=True, thresholds=str(thresholds_file))
    )
    wire = Wire(physics, dds, config, opening_error=(-0.010, 0.0))
    bag = tmp_path / "bridge.mcap"
    with Recorder(bag) as recorder:
        dds.record(recorder)  # the bridge's endpoints, as `cjik bridge --record`
        bridge = wire.start()
        dds.record(None)
        steps = [wire.cycle() for _ in range(180)]  # 4.5 s
    sensing = bridge.teleop.sensing
    assert bridge.sensing_status == "on: 7 joints, states at 1000 Hz"
    assert bridge.samples_felt >= 4500 - 30 and bridge.teleop.sensing_irregular == 0
    assert math.isfinite(wire.first_contact)  # MuJoCo's first contact, 3.795 s
    assert len(sensing.detections) == 1
    delay = sensing.detections[0] - wire.first_contact
    assert 0.0 <= delay <= 0.02  # 12 ms
    assert wire.sim.contact_steps < 100  # 24 ms of contact
    states = [s.state.value for s in steps if s is not None]
    assert "contact" in states and states[-1] == "contact"
    last = steps[-1]
    assert last.contact.reaction == "holding" and not np.any(last.qdot)
    assert last.contact.opening_moved == pytest.approx(0.002, abs=1e-9)

    got: list = []
    until(lambda: got.extend(wire.wrenches.take()) or len(got) >= bridge.wrenches_published)
    assert len(got) == bridge.wrenches_published >= 2
    stamps = [from_time(w.header.stamp) for w in got]
    assert stamps[0] == pytest.approx(sensing.detections[0], abs=1e-6)  # the state's stamp
    assert all(
        b - a == pytest.approx(DT, abs=1e-6) for a, b in zip(stamps, stamps[1:], strict=False)
    )
    assert {w.header.frame_id for w in got} == {"world"}
    n = sensing.plate()[:, 2]
    forces = np.array([[w.wrench.force.x, w.wrench.force.y, w.wrench.force.z] for w in got])
    torques = [[w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z] for w in got]
    assert np.all(np.abs(forces @ n) < 1e-9) and not np.any(torques)
    assert np.all(np.linalg.norm(forces[:-1], axis=1) > 0) and not np.any(forces[-1])

    statuses: list = []
    until(lambda: statuses.extend(wire.statuses.take()) or statuses)
    during = [s for s in statuses if _values(s).get("contact") in ("detected", "released")]
    assert during and all(s.status[0].level == WARN for s in during)
    first = _values(during[0])
    assert first["state"] == "contact" and float(first["contact_force_n"]) > 0
    assert math.isfinite(float(first["contact_direction_deg"]))
    assert {_values(s)["contact"] for s in statuses} >= {"none", "detected"}

    with bag.open("rb") as f:
        reader = make_reader(f)
        schemas = {c.topic: reader.get_summary().schemas[c.schema_id].name
                   for c in reader.get_summary().channels.values()}  # fmt: skip
        count = sum(1 for _, c, _ in reader.iter_messages(topics=["/cjik/contact_wrench"]))
    assert schemas["/cjik/contact_wrench"] == "geometry_msgs/msg/WrenchStamped"
    assert count == bridge.wrenches_published

    # the operator's reset on the wire: following again (pulling back), the opening kept
    until(lambda: wire.reset.matched() >= 1)
    moved = np.array(bridge.teleop.constraint.opening)
    wire.reset.write(m.Bool(False))  # (a False is no reset)
    assert wire.cycle(push=-0.02).state.value == "contact" and bridge.resets == 0
    wire.reset.write(m.Bool(True))
    after = [wire.cycle(push=-0.02) for _ in range(8)]
    assert bridge.resets == 1 and after[-1].state.value == "following"
    assert np.array_equal(np.array(bridge.teleop.constraint.opening), moved)
    assert len(sensing.detections) == 1  # pulling away: no new touch
    wire.statuses.take()
    wire.reset.write(m.Bool(True))  # not holding after a contact: ignored, with a warning
    wire.cycle(push=-0.02)
    assert bridge.resets == 1
    late: list = []
    until(lambda: late.extend(wire.statuses.take()) or any(
        "reset ignored" in s.status[0].message for s in late))  # fmt: skip


def test_without_effort_the_bridge_is_as_without_sensing(robot, dds, thresholds_file):
    """Joint states without effort: sensing off (said once), the commands bit for bit those
    of a bridge without ``[sensing]``, no wrench, the level OK."""
    sensed = Bridge(robot, cjik.InsertionConstraint(robot), dds, BridgeConfig(
        flipper_joints=(), status_rate=40.0,
        sensing=BridgeSensing(enabled=True, thresholds=str(thresholds_file)),
    ))  # fmt: skip
    plain = Bridge(robot, cjik.InsertionConstraint(robot), dds,
                   BridgeConfig(flipper_joints=(), status_rate=40.0))  # fmt: skip
    states = dds.publisher("/joint_states", m.JointState, SENSOR_QOS)
    twist = dds.publisher("/cjik/twist", m.TwistStamped)
    enable = dds.publisher("/cjik/enable", m.Bool)
    status = dds.subscriber("/cjik/status", m.DiagnosticArray, m.with_depth(DEFAULT_QOS, 100))
    until(lambda: min(states.matched(), twist.matched(), enable.matched()) >= 2
          and status.matched() >= 2)  # fmt: skip
    t = 100.0
    for _ in range(8):
        t += 0.025
        states.write(m.JointState(header=m.Header(stamp=to_time(t)),
                                  name=list(robot.joint_names),
                                  position=[float(x) for x in robot.q_home]))  # fmt: skip
        enable.write(m.Bool(True))
        header = m.Header(stamp=to_time(t), frame_id="world")
        twist.write(m.TwistStamped(header=header, twist=m.Twist(m.Vector3(0.01, 0, 0))))
        a, b = sensed.spin_once(t), plain.spin_once(t)  # (local delivery: the state is there)
        assert a is not None and b is not None
        assert np.array_equal(a.qdot, b.qdot) and np.array_equal(a.q_target, b.q_target)
        assert a.state is b.state and a.contact is None and a.message == b.message
    assert a.state.value == "following" and np.any(a.qdot)
    assert sensed.effort_status == "absent: contact sensing off" and sensed.sensing_status == ""
    assert sensed.samples_felt == 0 and sensed.wrenches_published == 0
    assert sensed.level == OK and sensed.status_values["contact"] == "off"
    assert "contact" not in plain.status_values
    got: list = []
    until(lambda: got.extend(status.take()) or len(got) >= 8)
    notes = [kv.value for s in got for kv in s.status[0].values if kv.key == "effort"]
    assert notes.count("absent: contact sensing off") == 2  # once from each bridge


# -- the command lines ----------------------------------------------------------------------------
def test_calibrate_contact_at_a_rate_and_the_opening_error_flag(tmp_path, capsys):
    """``cjik calibrate-contact --rate 100`` writes thresholds for 10 ms samples (the file
    records dt); a rate that is not a whole number of physics steps, and a malformed
    ``cjik sim-robot --opening-error``, are one-line errors."""
    from cjik.cli.main import main
    from cjik.sensing.contact import load_thresholds

    out = tmp_path / "th100.json"
    argv = ["calibrate-contact", "paper_sine_x", "--duration", "1", "--rate", "100"]
    assert main([*argv, "--out", str(out)]) == 0
    _, about = load_thresholds(out)
    assert about["dt"] == pytest.approx(0.01) and "every 10 ms" in capsys.readouterr().out
    assert main(["calibrate-contact", "paper_sine_x", "--duration", "1", "--rate", "300",
                 "--out", str(out)]) == 1  # fmt: skip
    assert "not a whole number of physics steps" in capsys.readouterr().err
    assert main(["sim-robot", "--opening-error", "0.01", "--duration", "1"]) == 1
    assert "--opening-error must be two numbers" in capsys.readouterr().err


def test_the_opening_table_gives_the_bridge_its_clearance_and_reregisters(physics, dds,
                                                                           thresholds_file):  # fmt: skip
    """``[opening]`` (the scene's hole: 12 sides, 75 mm, 8 mm): Teleop and the sensing get
    the clearance model. The real opening is 10 mm off along u; the operator pushes onto the
    rim and lets go. The reaction ``reregister`` touches twice (the probe) and moves the
    believed opening onto the real one (within 0.1 mm in the plate), with the supervisor
    watching the link against the reaction's path (its turn into the probe included), and
    the operator is followed again."""
    from cjik.ros.bridge import BridgeOpening

    toml = {"opening": {"hole_sides": 12, "opening_radius": 0.075, "plate_thickness": 0.008}}
    assert BridgeConfig.from_dict(toml).opening == BridgeOpening()
    for table, match in [
        ({"hole_sides": 2}, "sides"),
        ({"opening_radius": -1.0}, "inradius"),
        ({"bodies": []}, "bodies"),
        ({"radius": 0.05}, "unknown key opening.radius"),
    ]:
        with pytest.raises(BridgeConfigError, match=match):
            BridgeConfig.from_dict({"opening": table})
    sensing = BridgeSensing(
        enabled=True, thresholds=str(thresholds_file),
        reaction=cjik.sensing.ReactionOptions(mode="reregister", max_shift=0.015),
    )  # fmt: skip
    config = BridgeConfig(status_rate=40.0, sensing=sensing, opening=BridgeOpening())
    wire = Wire(physics, dds, config, opening_error=(-0.010, 0.0))
    bridge = wire.start()
    assert bridge.teleop.clearance is not None and bridge.teleop.sensing.clearance is not None
    reaction = bridge.teleop.reaction
    felt, states = False, []
    for _ in range(40 * 30):  # 30 s at most
        step = wire.cycle(push=0.0 if felt else 0.05)
        states.append(step.state.value)
        felt = felt or reaction.reactions > 0
        if felt and reaction.following and reaction.outcome:
            break
    assert "stopped" not in states
    assert reaction.outcome.startswith("re-registered"), reaction.outcome
    assert "2 touches" in reaction.outcome and reaction.reactions == 2
    axes = np.asarray(physics.scene.plate_axes)
    off = axes.T @ (np.asarray(bridge.teleop.constraint.opening) - wire.sim.opening_centre)
    assert np.hypot(off[0], off[1]) < 1e-4
    for _ in range(8):
        step = wire.cycle(push=0.0)
    assert step.state.value in ("idle", "following") and wire.sim.contact_steps < 200


def test_the_readmes_bridge_sensing_block_loads(thresholds_file, tmp_path):
    """The README's bridge ``[sensing]`` / ``[opening]`` example, as written, beside a
    thresholds file of that name: sensing on with the defaults, the scene's opening."""
    from pathlib import Path

    from cjik.ros.bridge import BridgeOpening

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    start = readme.index("```toml\n", readme.index("**The bridge.** A `[sensing]` table"))
    block = readme[start + len("```toml\n") : readme.index("```", start + 7)]
    (tmp_path / "contact_thresholds.json").write_bytes(thresholds_file.read_bytes())
    (tmp_path / "bridge.toml").write_text(block)
    config = BridgeConfig.from_toml(tmp_path / "bridge.toml")
    assert config.sensing_on and config.sensing.reaction == cjik.sensing.ReactionOptions()
    assert config.opening == BridgeOpening()
