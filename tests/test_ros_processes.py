"""Three processes on the ROS 2 wire: ``cjik sim-robot``, ``cjik bridge`` and a scripted operator.

The sim-robot publishes the flipper as four revolute joints (angles) and the bridge is
configured with the same ``flipper_joints``, so the whole wire carries angles; the operator
is an independent DDS participant with its own IDL (it does not import cjik).

Every process talks Cyclone DDS with the loopback configuration (127.0.0.1, multicast off)
on a random domain id; every process is started with a time bound and killed in a finally
block. Times compared across processes are wall clock (``time.time()``) on this host.
"""

from __future__ import annotations

import json
import os
import random
import signal
import time

import numpy as np
import pytest
from conftest import Procs

pytest.importorskip("cyclonedds")

TASK = "paper_sine_x"
SIM_DURATION = 6.0
OPERATOR_TIME = 2.0  # [s] the operator publishes for this long
SPEED = 0.01  # [m/s] along world x
COMMAND_TIMEOUT = 0.1  # the bridge's (Teleop's) stale-command timeout [s]
HALT_TIME = 0.15  # Teleop's halting ramp [s]
PERIOD = 1 / 40  # the bridge's period [s]
HOLD_AFTER = 0.1  # the sim-robot's watchdog [s]
DT = 1e-3  # physics step [s]
# operator's last twist -> arm still (max |qdot| <= 1e-4): the bridge's stale timeout, its
# halting ramp, one period, transport, and the servo settling (measured ~0.34-0.36 s)
# and the braking of the bridge's default limit profile, ros2_kortex (1 rad/s² on joints 1-4:
# the halt cannot take the arm's speeds to zero faster), measured +0.09-0.13 s
BRAKE = 0.15
STOP_BAR = COMMAND_TIMEOUT + HALT_TIME + PERIOD + 0.3 + BRAKE  # measured 0.45-0.61 s
# bridge killed: the last command -> the arm still (max |qdot| <= 1e-4): the watchdog 0.1 s,
# then the servos stop the arm from full speed (measured ~0.23 s after the hold)
SETTLE_BAR = HOLD_AFTER + 0.4  # measured 0.33-0.34 s
PROCESS_BOUND = 20.0  # [s] no process lives longer

# the sim-robot's default flipper joints (spelled out: a changed default breaks this test)
FLIPPERS = ("flipper_front_left", "flipper_front_right", "flipper_rear_left", "flipper_rear_right")
BRIDGE_CONFIG = "flipper_joints = [{}]\n".format(", ".join(f'"{n}"' for n in FLIPPERS))

# The scripted operator: an independent DDS participant that knows nothing of cjik. Its IDL is
# written here straight from the ROS .msg files in rmw_cyclonedds' conventions (DDS type
# ``pkg::msg::dds_::Type_``, fields in the message's order, @final: plain XCDR1 CDR), as the
# peer in test_ros_messages.py. It waits for the bridge's status to leave stale/fault, streams
# world-frame twists and the deadman at 40 Hz, and watches /joint_states for the flipper angles.
OPERATOR = r"""
import math, sys, time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
from cyclonedds.idl.types import float64, int32, sequence, uint32
from cyclonedds.pub import DataWriter

try:  # IDL octet: cyclonedds 11's byte; 0.10's uint8 is the octet
    from cyclonedds.idl.types import byte
except ImportError:
    from cyclonedds.idl.types import uint8 as byte
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@final
@dataclass
class Header(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@final
@dataclass
class Bool(IdlStruct, typename="std_msgs.msg.dds_.Bool_"):
    data: bool = False


@final
@dataclass
class Vector3(IdlStruct, typename="geometry_msgs.msg.dds_.Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@final
@dataclass
class Twist(IdlStruct, typename="geometry_msgs.msg.dds_.Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@final
@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs.msg.dds_.TwistStamped_"):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@final
@dataclass
class JointState(IdlStruct, typename="sensor_msgs.msg.dds_.JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@final
@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs.msg.dds_.KeyValue_"):
    key: str = ""
    value: str = ""


@final
@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticStatus_"):
    level: byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@final
@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


def stamp(t):
    ns = round(t * 1e9)
    return Time(ns // 1_000_000_000, ns % 1_000_000_000)


domain, seconds, speed = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
config, flippers = sys.argv[4], sys.argv[5].split(",")
dds_domain = Domain(domain, config)
dds = DomainParticipant(domain)
reliable = Qos(Policy.Reliability.Reliable(100_000_000), Policy.Durability.Volatile,
               Policy.History.KeepLast(10))
sensor = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5))
matched = {}


def counting(name):  # cyclonedds 0.10 cannot list a writer's matches: a listener counts them
    if hasattr(DataWriter, "get_matched_subscriptions"):
        return None
    from cyclonedds.core import Listener

    def on_publication_matched(writer, status):
        matched[name] = status.current_count

    return Listener(on_publication_matched=on_publication_matched)


def subscribers(name, writer):
    if hasattr(writer, "get_matched_subscriptions"):
        return len(writer.get_matched_subscriptions())
    return matched.get(name, 0)


twist = DataWriter(dds, Topic(dds, "rt/cjik/twist", TwistStamped), qos=reliable,
                   listener=counting("twist"))
enable = DataWriter(dds, Topic(dds, "rt/cjik/enable", Bool), qos=reliable,
                    listener=counting("enable"))
status = DataReader(dds, Topic(dds, "rt/cjik/status", DiagnosticArray), qos=reliable)
states = DataReader(dds, Topic(dds, "rt/joint_states", JointState), qos=sensor)
seen = {"states": 0, "lo": math.inf, "hi": -math.inf, "bad": 0}


def watch():
    for msg in states.take(N=64):
        if not isinstance(msg, JointState):
            continue
        seen["states"] += 1
        index = {n: i for i, n in enumerate(msg.name)}
        if "flipper_height" in index or not all(n in index for n in flippers):
            seen["bad"] += 1
            continue
        for n in flippers:
            seen["lo"] = min(seen["lo"], msg.position[index[n]])
            seen["hi"] = max(seen["hi"], msg.position[index[n]])


end = time.monotonic() + 15.0
engaged = False
while time.monotonic() < end and not engaged:  # the bridge is up and sees the robot
    watch()
    for msg in status.take(N=64):
        if isinstance(msg, DiagnosticArray):
            state = {v.key: v.value for s in msg.status for v in s.values}.get("state")
            engaged = engaged or state not in (None, "stale", "fault")
    engaged = engaged and subscribers("twist", twist) >= 1 and subscribers("enable", enable) >= 1
    time.sleep(0.01)
if not engaged:
    print("no bridge", flush=True)
    sys.exit(2)
start = time.monotonic()
print(f"go {time.time():.6f}", flush=True)
k, last = 0, 0.0
while True:
    wake = start + k / 40.0
    if wake - start > seconds:
        break
    time.sleep(max(0.0, wake - time.monotonic()))
    watch()
    last = time.time()
    vel = Twist(linear=Vector3(speed, 0.0, 0.0), angular=Vector3(0.0, 0.0, 0.0))
    twist.write(TwistStamped(header=Header(stamp(last), "world"), twist=vel))
    enable.write(Bool(True))
    k += 1
print(f"last {last:.6f} {k}", flush=True)
stop = time.monotonic() + 1.0  # keep watching the joint states a while
while time.monotonic() < stop:
    watch()
    time.sleep(0.01)
print(f"flippers {seen['states']} {seen['bad']} {seen['lo']!r} {seen['hi']!r}", flush=True)
del dds, dds_domain
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    for key in ("ROS_DOMAIN_ID", "CYCLONEDDS_URI"):  # only the loopback configuration
        env.pop(key, None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path, _env(), PROCESS_BOUND)
    try:
        yield p
    finally:
        p.close()


def _launch(
    procs: Procs,
    domain: int,
    bridge_duration: float | None,
    sim_duration: float = SIM_DURATION,
    operator_time: float = OPERATOR_TIME,
    command_type: str | None = None,
) -> None:
    """The sim-robot (its default flipper joints), the bridge (``bridge.toml``: the same
    flipper joints) and the operator; with ``command_type`` both ends get ``--command-type``
    and the sim-robot reads the bridge's config too."""
    from cjik.ros.transport import loopback_config

    d = str(domain)
    (procs.folder / "bridge.toml").write_text(BRIDGE_CONFIG)
    sim = ["sim-robot", TASK, "--domain", d, "--duration", str(sim_duration)]
    bridge = ["-m", "cjik.cli", "bridge", TASK, "--domain", d, "--config", "bridge.toml"]
    if command_type is not None:
        sim += ["--config", "bridge.toml", "--command-type", command_type]
        bridge += ["--command-type", command_type]
    procs.start("sim", ["-m", "cjik.cli", *sim, "--metrics", "m.json"])
    if bridge_duration is not None:
        bridge += ["--duration", str(bridge_duration)]
    procs.start("bridge", bridge)
    operator = [d, str(operator_time), str(SPEED), loopback_config(), ",".join(FLIPPERS)]
    procs.start("operator", ["-c", OPERATOR, *operator])


def _check_flippers(procs: Procs, metrics: dict) -> None:
    """The flipper went on the wire as the four angles, each within [0, 90] deg."""
    assert metrics["flipper_joints"] == list(FLIPPERS)
    assert "flipper_height" not in metrics["wire_joint_names"]
    lo, hi = metrics["flipper_alpha_range"]
    n, bad, seen_lo, seen_hi = procs.line("operator", "flippers ", 1).split()[1:]
    seen_lo, seen_hi = float(seen_lo), float(seen_hi)
    print(f"flipper angles published {np.degrees(lo):.3f}..{np.degrees(hi):.3f} deg; the "
          f"operator saw {n} joint states ({bad} without the four flippers), angles "
          f"{np.degrees(seen_lo):.3f}..{np.degrees(seen_hi):.3f} deg")  # fmt: skip
    assert 0.0 <= lo <= hi <= np.pi / 2
    assert int(n) > 100 and int(bad) == 0
    assert lo - 1e-12 <= seen_lo <= seen_hi <= hi + 1e-12


def _robot():
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task

    return build_loop(load_task(TASK), mode="kinematic", duration=1.0).robot


def _metrics(procs: Procs) -> dict:
    assert procs.wait("sim") == 0, procs.err("sim")
    return json.loads((procs.folder / "m.json").read_text())


def test_operator_drives_the_simulated_robot(procs):
    t0 = time.monotonic()
    _launch(procs, random.randint(1, 232), SIM_DURATION)
    assert procs.wait("operator") == 0, procs.out("operator") + procs.err("operator")
    go = float(procs.line("operator", "go ", 1).split()[1])
    last = float(procs.line("operator", "last ", 1).split()[1])
    metrics = _metrics(procs)
    assert procs.wait("bridge") == 0, procs.err("bridge")
    summary = procs.line("bridge", "bridge:", 1)
    print(summary)
    print(f"wall {time.monotonic() - t0:.1f} s; operator go {go - metrics['start_time']:.2f} s "
          f"after the sim-robot started")  # fmt: skip

    robot = _robot()
    p0 = robot.ee_pose(np.array(metrics["q0"])).translation
    p1 = robot.ee_pose(np.array(metrics["q"])).translation
    moved = p1 - p0
    print(f"ee moved {1e3 * moved} mm; max axis distance "
          f"{1e3 * metrics['max_axis_distance']:.5f} mm; contacts {metrics['contact_steps']}")  # fmt: skip
    assert moved[0] > 0.01, moved
    assert moved[0] < SPEED * OPERATOR_TIME + 0.005, moved
    assert np.linalg.norm(moved[1:]) < 0.3 * moved[0], moved
    assert metrics["max_axis_distance"] < 1e-4
    assert metrics["contact_steps"] == 0
    assert metrics["commands_rejected"] == 0, metrics["rejections"]
    stopped = metrics["last_motion_time"] - last
    print(f"arm still {stopped:.3f} s after the operator's last twist (bar {STOP_BAR:.3f} s); "
          f"last moving command {metrics['last_moving_command_time'] - last:.3f} s after it; "
          f"sim behind the wall clock at most {1e3 * metrics['max_behind']:.1f} ms")  # fmt: skip
    assert 0 < stopped < STOP_BAR
    assert metrics["end_time"] - metrics["last_motion_time"] > 0.5  # the sim saw it stay still
    assert metrics["max_behind"] < 0.05
    _check_flippers(procs, metrics)


def test_bridge_killed_mid_motion_robot_holds(procs):
    _launch(procs, random.randint(1, 232), None)
    go = float(procs.line("operator", "go ", 15).split()[1])
    time.sleep(max(0.0, go + 1.0 - time.time()))  # 1 s into the motion
    procs.procs["bridge"].send_signal(signal.SIGKILL)
    killed = time.time()
    procs.procs["bridge"].wait(timeout=5)
    metrics = _metrics(procs)
    assert procs.wait("operator") == 0, procs.err("operator")

    robot = _robot()
    p0 = robot.ee_pose(np.array(metrics["q0"])).translation
    p1 = robot.ee_pose(np.array(metrics["q"])).translation
    assert p1[0] - p0[0] > 0.003  # it was moving when the bridge died
    last_cmd = metrics["last_command_time"]
    assert go < last_cmd <= killed
    held = metrics["last_reference_change_time"] - last_cmd
    settled = metrics["last_motion_time"] - last_cmd
    print(f"bridge killed {killed - go:.3f} s into the motion; servo reference last moved "
          f"{1e3 * held:.1f} ms after the last command (watchdog {1e3 * HOLD_AFTER:.0f} ms + "
          f"{1e3 * DT:.0f} ms step); arm still {1e3 * settled:.1f} ms after it")  # fmt: skip
    # (measured 99-100 ms; a loaded machine may run the sim's watchdog a few ms late)
    assert HOLD_AFTER - 2 * DT <= held <= HOLD_AFTER + 0.03
    assert settled < SETTLE_BAR
    drift = np.linalg.norm(robot.ee_pose(np.array(metrics["q_hold"])).translation - p1)
    print(f"end effector moved {1e6 * drift:.1f} um after the hold")
    assert drift < 5e-4
    assert metrics["watchdog_holds"] >= 1
    assert metrics["max_axis_distance"] < 1e-4
    assert metrics["contact_steps"] == 0
    assert metrics["commands_rejected"] == 0, metrics["rejections"]
    _check_flippers(procs, metrics)


FORWARD_SIM_DURATION = 3.0  # [s] (the operator starts 0.02-0.3 s after the sim-robot)
FORWARD_OPERATOR_TIME = 1.0  # [s]


def test_forward_position_commands_drive_the_simulated_robot(procs):
    """The bridge and the sim-robot on a forward position controller's Float64MultiArray
    (``--command-type position``; the sim-robot reads the bridge's TOML for the flipper
    joints): the arm follows the operator with the opening within 0.1 mm of the axis and
    stops when the stream ends. (Velocities: test_ros_sim_robot.py, in one process.)

    Measured: 10.4-10.5 mm along x, the opening within 0.042-0.048 mm (the bridge's
    setpoints q + θ̇T start from the measured q, so the servos' lag is not undone as it is
    with trajectories' 0.010 mm), the arm still 0.46-0.49 s after the last twist.
    """
    command_type = "position"
    t0 = time.monotonic()
    _launch(
        procs,
        random.randint(1, 232),
        FORWARD_SIM_DURATION,
        FORWARD_SIM_DURATION,
        FORWARD_OPERATOR_TIME,
        command_type,
    )
    assert procs.wait("operator") == 0, procs.out("operator") + procs.err("operator")
    last = float(procs.line("operator", "last ", 1).split()[1])
    metrics = _metrics(procs)
    assert procs.wait("bridge") == 0, procs.err("bridge")
    print(procs.line("bridge", "bridge:", 1))
    print(procs.line("sim", "sim-robot:", 1))
    assert metrics["command_type"] == command_type

    robot = _robot()
    p0 = robot.ee_pose(np.array(metrics["q0"])).translation
    p1 = robot.ee_pose(np.array(metrics["q"])).translation
    moved = p1 - p0
    stopped = metrics["last_motion_time"] - last
    print(f"{command_type}: wall {time.monotonic() - t0:.1f} s; ee moved {1e3 * moved} mm; max "
          f"axis distance {1e3 * metrics['max_axis_distance']:.5f} mm; contacts "
          f"{metrics['contact_steps']}; arm still {stopped:.3f} s after the last twist; sim "
          f"behind the wall clock at most {1e3 * metrics['max_behind']:.1f} ms")  # fmt: skip
    assert metrics["commands_received"] > 20
    assert metrics["commands_rejected"] == 0, metrics["rejections"]
    assert moved[0] > 0.5 * SPEED * FORWARD_OPERATOR_TIME, moved
    assert moved[0] < SPEED * FORWARD_OPERATOR_TIME + 0.005, moved
    assert np.linalg.norm(moved[1:]) < 0.3 * moved[0], moved
    assert metrics["max_axis_distance"] < 1e-4
    assert metrics["contact_steps"] == 0
    assert 0 < stopped < STOP_BAR
    assert metrics["end_time"] - metrics["last_motion_time"] > 0.5  # the sim saw it stay still
    _check_flippers(procs, metrics)
