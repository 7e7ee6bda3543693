"""cjik.ros: ROS 2 message types over real DDS (Cyclone DDS), on loopback only.

- every message type goes through a DDS writer and reader in this process and comes back
  equal;
- an independent peer (IDL classes written below from the ROS conventions alone, not
  cjik's, run in its own process) reads what cjik writes and writes what cjik reads, for
  JointState and TwistStamped: over UDP between two processes, so the DDS type names,
  the layouts and the encoding (plain CDR) agree with what a ROS node would use;
- the DDS type names, the time conversions and the topic names are ROS's;
- all traffic stays on 127.0.0.1 (the peer's Cyclone trace and the processes' sockets).

Every DDS test uses its own random domain id (1..200) with the loopback configuration.
"""

import importlib.util
import math
import os
import random
import re
import subprocess
import sys
import textwrap
import time

import pytest

import cjik
from cjik.ros import (  # the [ros] extra, in [dev]: a missing cyclonedds fails, never skips
    DEFAULT_QOS,
    SENSOR_QOS,
    Participant,
    from_duration,
    from_time,
    loopback_config,
    to_duration,
    to_time,
    topic_name,
)
from cjik.ros import messages as m  # noqa: E402

WAIT = 5.0  # [s] the longest any DDS exchange may take
POLL = 0.01  # [s]


def _domain() -> int:
    return random.randint(1, 200)


def _wait_for(take, count: int = 1, write=None, timeout: float = WAIT) -> list:
    """Poll ``take()`` every 10 ms until ``count`` messages came; ``write()`` between polls."""
    got: list = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if write is not None:
            write()
        got.extend(take())
        if len(got) >= count:
            return got
        time.sleep(POLL)
    raise AssertionError(f"only {len(got)} of {count} messages within {timeout} s")


def _samples() -> list:
    header = m.Header(stamp=to_time(1_700_000_000.25), frame_id="base_link")
    point = m.JointTrajectoryPoint(
        positions=[0.1, -0.2],
        velocities=[0.0, 1.5],
        accelerations=[],
        effort=[3.0, 4.0],
        time_from_start=to_duration(0.75),
    )
    status = m.DiagnosticStatus(
        level=m.DiagnosticStatus.ERROR,
        name="cjik: solver",
        message="limit reached",
        hardware_id="gen3",
        values=[m.KeyValue("status", "joint_limit"), m.KeyValue("µ", "ünïcode")],
    )
    return [
        to_time(-1.5),
        to_duration(2.000000001),
        header,
        m.Bool(True),
        m.MultiArrayDimension("joints", 7, 7),
        m.MultiArrayLayout(dim=[m.MultiArrayDimension("rows", 2, 6)], data_offset=1),
        m.Float64MultiArray(
            layout=m.MultiArrayLayout(dim=[m.MultiArrayDimension("joints", 3, 3)]),
            data=[1.0, -2.5, math.pi],
        ),
        m.JointState(
            header=header,
            name=["joint_1", "joint_2"],
            position=[0.5, -0.25],
            velocity=[0.01, 0.02],
            effort=[],
        ),
        m.Vector3(1.0, -2.0, 3.5),
        m.Twist(linear=m.Vector3(0.01, 0.0, 0.0), angular=m.Vector3(0.0, 0.0, -0.1)),
        m.TwistStamped(header=header, twist=m.Twist(angular=m.Vector3(z=1.0))),
        m.Wrench(force=m.Vector3(1.5, -2.0, 0.25), torque=m.Vector3(0.0, 0.1, 0.0)),
        m.WrenchStamped(header=header, wrench=m.Wrench(force=m.Vector3(x=3.0))),
        m.Quaternion(0.5, -0.5, 0.5, 0.5),
        m.Transform(translation=m.Vector3(0.1, 0.2, 0.3), rotation=m.Quaternion(w=1.0)),
        m.TransformStamped(header=header, child_frame_id="end_effector"),
        m.TFMessage(
            transforms=[
                m.TransformStamped(child_frame_id="a"),
                m.TransformStamped(child_frame_id="b"),
            ]
        ),  # fmt: skip
        point,
        m.JointTrajectory(header=header, joint_names=["joint_1", "joint_2"], points=[point, point]),
        m.KeyValue("key", "value"),
        status,
        m.DiagnosticArray(header=header, status=[status, m.DiagnosticStatus(name="ok")]),
    ]


def test_the_samples_cover_every_message_type():
    assert {type(s) for s in _samples()} == set(m.MESSAGE_TYPES)


@pytest.mark.parametrize("qos", [DEFAULT_QOS, SENSOR_QOS], ids=["default", "sensor"])
def test_every_message_type_round_trips_through_dds(qos):
    samples = _samples()
    with Participant(_domain(), loopback_config()) as dds:
        pairs = []
        for i, sample in enumerate(samples):
            topic = f"/cjik_test/t{i}_{type(sample).__name__.lower()}"
            pairs.append(
                (
                    dds.publisher(topic, type(sample), qos),
                    dds.subscriber(topic, type(sample), qos),
                )
            )
        for (publisher, subscriber), sample in zip(pairs, samples, strict=True):
            _wait_for(lambda p=publisher, s=subscriber: [1] if p.matched() and s.matched() else [])
            publisher.write(sample)
            got = _wait_for(subscriber.take)
            assert got == [sample], type(sample).__name__


def test_take_is_non_blocking_and_keeps_the_order():
    with Participant(_domain(), loopback_config()) as dds:
        publisher = dds.publisher("/counter", m.JointState)
        subscriber = dds.subscriber("/counter", m.JointState)
        start = time.perf_counter()
        assert subscriber.take() == []
        assert time.perf_counter() - start < 0.1
        for k in range(5):
            publisher.write(m.JointState(name=["j"], position=[float(k)]))
        got = _wait_for(subscriber.take, count=5)
        assert [s.position[0] for s in got] == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_participant_checks_its_input():
    with Participant(_domain(), loopback_config()) as dds:
        publisher = dds.publisher("/check", m.Bool)
        with pytest.raises(cjik.InvalidInputError, match="carries Bool"):
            publisher.write(m.Vector3())
        with pytest.raises(cjik.InvalidInputError, match="already carries Bool"):
            dds.subscriber("/check", m.Vector3)
        with pytest.raises(cjik.InvalidInputError, match="not a valid ROS topic"):
            dds.publisher("/bad//name", m.Bool)
    with pytest.raises(cjik.InvalidInputError, match="closed"):
        dds.publisher("/check", m.Bool)
    dds.close()  # idempotent
    with pytest.raises(cjik.InvalidInputError, match="domain id"):
        Participant(233)


# --- the names and conversions are ROS's ------------------------------------------------

ROS_NAMES = {
    m.Time: "builtin_interfaces::msg::dds_::Time_",
    m.Duration: "builtin_interfaces::msg::dds_::Duration_",
    m.Header: "std_msgs::msg::dds_::Header_",
    m.Bool: "std_msgs::msg::dds_::Bool_",
    m.MultiArrayDimension: "std_msgs::msg::dds_::MultiArrayDimension_",
    m.MultiArrayLayout: "std_msgs::msg::dds_::MultiArrayLayout_",
    m.Float64MultiArray: "std_msgs::msg::dds_::Float64MultiArray_",
    m.JointState: "sensor_msgs::msg::dds_::JointState_",
    m.Vector3: "geometry_msgs::msg::dds_::Vector3_",
    m.Twist: "geometry_msgs::msg::dds_::Twist_",
    m.TwistStamped: "geometry_msgs::msg::dds_::TwistStamped_",
    m.Wrench: "geometry_msgs::msg::dds_::Wrench_",
    m.WrenchStamped: "geometry_msgs::msg::dds_::WrenchStamped_",
    m.Quaternion: "geometry_msgs::msg::dds_::Quaternion_",
    m.Transform: "geometry_msgs::msg::dds_::Transform_",
    m.TransformStamped: "geometry_msgs::msg::dds_::TransformStamped_",
    m.TFMessage: "tf2_msgs::msg::dds_::TFMessage_",
    m.JointTrajectoryPoint: "trajectory_msgs::msg::dds_::JointTrajectoryPoint_",
    m.JointTrajectory: "trajectory_msgs::msg::dds_::JointTrajectory_",
    m.KeyValue: "diagnostic_msgs::msg::dds_::KeyValue_",
    m.DiagnosticStatus: "diagnostic_msgs::msg::dds_::DiagnosticStatus_",
    m.DiagnosticArray: "diagnostic_msgs::msg::dds_::DiagnosticArray_",
}


def test_dds_type_names_are_the_ros_ones():
    assert set(ROS_NAMES) == set(m.MESSAGE_TYPES)
    for message_type, name in ROS_NAMES.items():
        assert m.ros_type_name(message_type) == name
        # what cyclonedds puts on the wire (the sertype's name)
        assert message_type.__idl__.idl_transformed_typename == name


def test_messages_are_plain_cdr():
    # encapsulation CDR_LE (0x0001, XCDR1), not XCDR2 (0x0007 / D_CDR2 0x0009)
    for sample in _samples():
        assert sample.serialize()[:2] == b"\x00\x01", type(sample).__name__
    # Vector3: 3 float64 after the 4-byte header; JointState: float64 sequences 8-aligned
    assert len(m.Vector3().serialize()) == 4 + 24
    assert m.DiagnosticStatus.OK == 0 and m.DiagnosticStatus.STALE == 3
    assert "OK" not in {f for f in m.DiagnosticStatus.__dataclass_fields__}


@pytest.mark.parametrize(
    ("seconds", "sec", "nanosec"),
    [
        (0.0, 0, 0),
        (1.5, 1, 500_000_000),
        (-1.5, -2, 500_000_000),
        (-0.25, -1, 750_000_000),
        (-1e-9, -1, 999_999_999),
        (2.000000001, 2, 1),
        (3, 3, 0),
        (-(2**31), -(2**31), 0),
    ],
)
def test_time_conversion_is_rclpys(seconds, sec, nanosec):
    # rclpy: sec, nanosec = divmod(nanoseconds, 10**9), nanosec in [0, 1e9)
    assert to_time(seconds) == m.Time(sec=sec, nanosec=nanosec)
    assert to_duration(seconds) == m.Duration(sec=sec, nanosec=nanosec)
    assert from_time(to_time(seconds)) == pytest.approx(seconds, abs=1e-9)
    assert from_duration(to_duration(seconds)) == pytest.approx(seconds, abs=1e-9)


def test_time_conversion_round_trips():
    rng = random.Random(3)
    for _ in range(1000):
        t = rng.uniform(-1e6, 1e6)
        stamp = to_time(t)
        assert 0 <= stamp.nanosec < 1_000_000_000
        assert from_time(stamp) == pytest.approx(t, abs=1e-9)
    now = 1_700_000_000.123456  # an epoch stamp: float64 holds it to ~0.2 µs
    assert from_time(to_time(now)) == pytest.approx(now, abs=1e-6)


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan, 2.0**31, -(2.0**31) - 1, "1"])
def test_time_conversion_rejects_what_int32_seconds_cannot_hold(bad):
    with pytest.raises(cjik.InvalidInputError):
        to_time(bad)


def test_topic_names():
    assert topic_name("/joint_states") == "rt/joint_states"
    assert topic_name("joint_states") == "rt/joint_states"
    assert topic_name("/kinova/cjik/cmd_twist") == "rt/kinova/cjik/cmd_twist"
    for bad in ["", "/", "/a/", "//a", "/a//b", "/1abc", "/a-b", "~/private", "/a b", 3]:
        with pytest.raises(cjik.InvalidInputError):
            topic_name(bad)


# --- an independent peer in its own process ---------------------------------------------

PEER = textwrap.dedent(
    '''
    """A ROS-convention DDS peer that knows nothing of cjik (IDL straight from the .msg files)."""
    import sys
    import time
    from dataclasses import dataclass, field

    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.annotations import final
    from cyclonedds.idl.types import float64, int32, sequence, uint32
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic


    @final
    @dataclass
    class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
        sec: int32
        nanosec: uint32


    @final
    @dataclass
    class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
        stamp: Time
        frame_id: str


    @final
    @dataclass
    class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
        header: Header
        name: sequence[str]
        position: sequence[float64]
        velocity: sequence[float64]
        effort: sequence[float64]


    @final
    @dataclass
    class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
        x: float64
        y: float64
        z: float64


    @final
    @dataclass
    class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
        linear: Vector3
        angular: Vector3


    @final
    @dataclass
    class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
        header: Header
        twist: Twist


    def echo(message):
        """The reply to what cjik sent: recognisably transformed."""
        if isinstance(message, JointState):
            return JointState(
                header=Header(Time(message.header.stamp.sec + 1, message.header.stamp.nanosec),
                              "peer:" + message.header.frame_id),
                name=list(reversed(message.name)),
                position=[2.0 * p for p in message.position],
                velocity=[-v for v in message.velocity],
                effort=[1.0],
            )
        t = message.twist
        return TwistStamped(
            header=Header(message.header.stamp, "peer:" + message.header.frame_id),
            twist=Twist(Vector3(-t.linear.x, -t.linear.y, -t.linear.z), t.angular),
        )


    def main(domain, trace):
        config = (
            "<CycloneDDS><Domain><General><Interfaces><NetworkInterface address='127.0.0.1'/>"
            "</Interfaces><AllowMulticast>false</AllowMulticast></General>"
            "<Discovery><Peers><Peer address='127.0.0.1'/></Peers>"
            "<ParticipantIndex>auto</ParticipantIndex></Discovery>"
            f"<Tracing><Category>config,discovery</Category><OutputFile>{trace}</OutputFile>"
            "</Tracing></Domain></CycloneDDS>"
        )
        dds_domain = Domain(domain, config)
        participant = DomainParticipant(domain)
        qos = Qos(Policy.Reliability.Reliable(100_000_000), Policy.Durability.Volatile,
                  Policy.History.KeepLast(10))
        pairs = []
        for name, kind in (("joint_states", JointState), ("twist", TwistStamped)):
            reader = DataReader(participant, Topic(participant, f"rt/cjik_to_peer/{name}", kind), qos=qos)
            writer = DataWriter(participant, Topic(participant, f"rt/peer_to_cjik/{name}", kind), qos=qos)
            pairs.append((reader, writer))
        publications, known = None, set()
        if not hasattr(DataReader, "get_matched_publications"):  # cyclonedds 0.10: discovery data
            from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication

            publications = BuiltinDataReader(participant, BuiltinTopicDcpsPublication)
        print("ready", flush=True)
        end = time.monotonic() + 8.0
        while time.monotonic() < end and sys.stdin.readline().strip() != "stop":
            for reader, writer in pairs:
                for message in reader.take(N=16):
                    if isinstance(message, (JointState, TwistStamped)):
                        writer.write(echo(message))
            # one reply line per poll: the DDS type names cjik's writers announced (discovery)
            if publications is None:
                seen = sorted(
                    reader.get_matched_publication_data(handle).type_name
                    for reader, _ in pairs
                    for handle in reader.get_matched_publications()
                )
            else:
                for sample in publications.take(N=64):
                    if sample.topic_name.startswith("rt/cjik_to_peer/"):
                        known.add(sample.type_name)
                seen = sorted(known)
            print(",".join(seen), flush=True)
        del participant, dds_domain


    if __name__ == "__main__":
        main(int(sys.argv[1]), sys.argv[2])
    '''
)


@pytest.fixture(scope="module")
def peer_module(tmp_path_factory):
    path = tmp_path_factory.mktemp("ros_peer") / "ros_peer.py"
    path.write_text(PEER)
    spec = importlib.util.spec_from_file_location("ros_peer", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["ros_peer"] = module
    spec.loader.exec_module(module)
    yield module
    del sys.modules["ros_peer"]


def test_the_peer_writes_the_same_bytes(peer_module):
    """Same values, same CDR bytes: the independent IDL and cjik's agree field for field."""
    p = peer_module
    stamp = to_time(12.5)
    ours = m.JointState(
        header=m.Header(stamp, "base"), name=["a", "bc"], position=[1.0], velocity=[], effort=[2.0]
    )
    theirs = p.JointState(p.Header(p.Time(12, 500_000_000), "base"), ["a", "bc"], [1.0], [], [2.0])
    assert ours.serialize() == theirs.serialize()
    ours = m.TwistStamped(m.Header(stamp, "tool"), m.Twist(m.Vector3(1, 2, 3), m.Vector3(4, 5, 6)))
    theirs = p.TwistStamped(
        p.Header(p.Time(12, 500_000_000), "tool"),
        p.Twist(p.Vector3(1, 2, 3), p.Vector3(4, 5, 6)),
    )
    assert ours.serialize() == theirs.serialize()
    for mine, other in [(m.JointState, p.JointState), (m.TwistStamped, p.TwistStamped)]:
        assert mine.__idl__.idl_transformed_typename == other.__idl__.idl_transformed_typename


def _udp_bindings(pid: int) -> set[str]:
    """The local addresses of the UDP sockets process ``pid`` holds (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = set()
    for table in ("udp", "udp6"):
        with open(f"/proc/{pid}/net/{table}") as rows:
            for row in list(rows)[1:]:
                cols = row.split()
                if cols[9] in inodes:
                    address = cols[1].split(":")[0]
                    if table == "udp":
                        found.add(".".join(str(int(address[i : i + 2], 16)) for i in (6, 4, 2, 0)))
                    else:
                        found.add("udp6:" + address)
    return found


def test_an_independent_peer_exchanges_messages_both_ways(peer_module, tmp_path):
    domain = _domain()
    trace = tmp_path / "peer_trace.log"
    peer = subprocess.Popen(
        [sys.executable, peer_module.__file__, str(domain), str(trace)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert peer.stdout.readline().strip() == "ready", peer.stderr.read()
        with Participant(domain, loopback_config()) as dds:
            sent_state = m.JointState(
                header=m.Header(to_time(100.25), "base"),
                name=["joint_1", "joint_2", "joint_3"],
                position=[0.5, -1.0, 2.0],
                velocity=[0.1, 0.2, 0.3],
            )
            sent_twist = m.TwistStamped(
                m.Header(to_time(-3.5), "tool"),
                m.Twist(m.Vector3(0.01, -0.02, 0.03), m.Vector3(0.0, 0.1, 0.0)),
            )
            out_state = dds.publisher("/cjik_to_peer/joint_states", m.JointState)
            out_twist = dds.publisher("/cjik_to_peer/twist", m.TwistStamped)
            in_state = dds.subscriber("/peer_to_cjik/joint_states", m.JointState)
            in_twist = dds.subscriber("/peer_to_cjik/twist", m.TwistStamped)

            def step():  # write until the peer has answered (volatile: early writes may miss)
                out_state.write(sent_state)
                out_twist.write(sent_twist)
                peer.stdin.write("poll\n")
                peer.stdin.flush()
                announced[:] = peer.stdout.readline().strip().split(",")

            announced: list[str] = []
            states = _wait_for(in_state.take, write=step)
            twists = _wait_for(in_twist.take, write=step)
            bindings = _udp_bindings(os.getpid()) | _udp_bindings(peer.pid)
        peer.stdin.write("stop\n")
        peer.stdin.flush()
        assert peer.wait(timeout=WAIT) == 0, peer.stderr.read()
    finally:
        if peer.poll() is None:
            peer.kill()
            peer.wait()

    # what cjik wrote, the peer read with its own classes and answered with them
    assert states[0] == m.JointState(
        header=m.Header(to_time(101.25), "peer:base"),
        name=["joint_3", "joint_2", "joint_1"],
        position=[1.0, -2.0, 4.0],
        velocity=[-0.1, -0.2, -0.3],
        effort=[1.0],
    )
    assert twists[0] == m.TwistStamped(
        m.Header(to_time(-3.5), "peer:tool"),
        m.Twist(m.Vector3(-0.01, 0.02, -0.03), m.Vector3(0.0, 0.1, 0.0)),
    )

    # the type names cjik's writers announced in discovery, as the peer saw them: ROS's
    # (Cyclone matches two Cyclone peers by XTypes type information, name aside; ROS's
    # rmw_cyclonedds compares the names, so this is checked on its own)
    assert announced == [
        "geometry_msgs::msg::dds_::TwistStamped_",
        "sensor_msgs::msg::dds_::JointState_",
    ]

    # loopback only: Cyclone selected lo, and every address it sends to or learned is
    # 127.0.0.1 (the interface list and the unused multicast defaults aside)
    log = trace.read_text()
    assert "selected interfaces: lo " in log
    used = set()
    for line in log.splitlines():
        if "config:" in line or " interfaces: " in line or " MC: " in line:
            continue
        used.update(re.findall(r"udp/([0-9.]+)", line))
    assert used == {"127.0.0.1"}, used
    # sockets: the transmit socket on 127.0.0.1; Cyclone binds its unicast receive
    # sockets to the wildcard address (it always does); nothing else, no IPv6
    assert "127.0.0.1" in bindings and bindings <= {"127.0.0.1", "0.0.0.0"}, bindings


def test_without_cyclonedds_the_error_names_the_extra():
    code = textwrap.dedent(
        """
        import importlib.abc, sys

        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "cyclonedds":
                    raise ModuleNotFoundError(name, name=name)

        sys.meta_path.insert(0, Block())
        import cjik
        try:
            import cjik.ros
        except cjik.MissingExtraError as exc:
            print(exc)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert 'pip install "cjik[ros]"' in done.stdout
    assert "cjik.ros needs the Python package 'cyclonedds'" in done.stdout
