"""ROS 2 bags (MCAP, ROS 2 profile): :mod:`cjik.ros.bag` and ``--record FILE.mcap``.

Every bag is read back with rosbags (``rosbags.highlevel.AnyReader``, the ROS 2 Humble
typestore), a reader independent of cjik's, and with the ``mcap`` package's own reader for
the records' fields. DDS runs on loopback only (127.0.0.1, multicast off: the fixture's
and the CLI's default configuration), each test on its own random domain; every wait and
every process is bounded in time.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import Procs, until

pytest.importorskip("cyclonedds")
pytest.importorskip("mcap")
pytest.importorskip("rosbags")

from mcap.exceptions import EndOfFile  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from cjik.cli import main  # noqa: E402
from cjik.ros import Participant, loopback_config, to_duration, to_time  # noqa: E402
from cjik.ros import messages as m  # noqa: E402
from cjik.ros.bag import (  # noqa: E402
    SEPARATOR,
    Recorder,
    TransformSource,
    message_definition,
    read_operator_stream,
    ros_type,
)

HUMBLE = get_typestore(Stores.ROS2_HUMBLE)
ROOT = Path(__file__).resolve().parent.parent


# -- reading a bag back --------------------------------------------------------------------------
def _plain(value):
    """A message (cjik's IDL dataclass or rosbags') as plain lists, dicts and numbers (NaN as
    the string "nan", so that equal messages compare equal)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: _plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if not f.name.startswith("__") and not f.name.isupper()  # (rosbags: constants)
        }
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return value


def _read(path: Path) -> dict:
    """{topic: (ROS type, [(log time ns, raw bytes, message)])} of a bag, read by rosbags."""
    out: dict = {}
    with AnyReader([path], default_typestore=HUMBLE) as reader:
        for c in reader.connections:
            out[c.topic] = (c.msgtype, [])
        for c, stamp, raw in reader.messages():
            out[c.topic][1].append((stamp, bytes(raw), reader.deserialize(raw, c.msgtype)))
        counts = {c.topic: c.msgcount for c in reader.connections}
    for topic, (_, messages) in out.items():
        assert counts[topic] == len(messages), topic  # the summary's counts are the messages'
    return out


def _samples() -> list:
    header = m.Header(stamp=to_time(1_700_000_000.25), frame_id="world")
    point = m.JointTrajectoryPoint(positions=[0.1, math.nan], velocities=[0.0, 1.5],
                                   time_from_start=to_duration(0.025))  # fmt: skip
    status = m.DiagnosticStatus(level=m.DiagnosticStatus.WARN, name="cjik", message="halting",
                                hardware_id="rosi_gen3",
                                values=[m.KeyValue("state", "halting"), m.KeyValue("µ", "ü")])  # fmt: skip
    transform = m.TransformStamped(
        header=header, child_frame_id="end_effector",
        transform=m.Transform(m.Vector3(0.5, -0.25, 0.75), m.Quaternion(0.0, 0.0, 0.6, 0.8)),
    )  # fmt: skip
    return [
        m.JointState(
            header=header,
            name=["joint_1", "flipper_front_left"],
            position=[0.5, 1.2],
            velocity=[0.01, -0.02],
            effort=[3.5, math.nan],
        ),  # fmt: skip
        m.JointState(header=header, name=["joint_1"], position=[-0.5]),  # effort empty
        m.TwistStamped(header=header, twist=m.Twist(m.Vector3(0.01, 0, 0), m.Vector3(0, 0, -0.1))),
        m.Twist(linear=m.Vector3(0.0, 0.02, 0.0)),
        m.Bool(True),
        m.Bool(False),
        m.JointTrajectory(joint_names=["joint_1", "joint_2"], points=[point]),
        m.Float64MultiArray(
            layout=m.MultiArrayLayout(dim=[m.MultiArrayDimension("joints", 2, 2)]), data=[1.0, 2.0]
        ),
        m.DiagnosticArray(header=header, status=[status]),
        m.TFMessage(transforms=[transform, m.TransformStamped(child_frame_id="opening")]),
    ]


# -- the format ----------------------------------------------------------------------------------
def test_every_schema_is_the_ros2_definition_of_its_type():
    for message_type in m.MESSAGE_TYPES:
        name = ros_type(message_type)
        text = message_definition(message_type)
        types = get_types_from_msg(text, name)  # rosbags' .msg parser, dependencies included
        assert name in types
        for typename, (_, fields) in types.items():  # field for field, Humble's definitions
            ours = [(f[0], f[1]) for f in fields]
            assert ours == [(f[0], f[1]) for f in HUMBLE.fielddefs[typename][1]], typename
        for block in text.split(SEPARATOR + "\n")[1:]:  # each dependency after its header
            assert re.match(r"MSG: [a-z0-9_]+/msg/[A-Za-z0-9]+\n", block), block
    assert ros_type(m.JointState) == "sensor_msgs/msg/JointState"
    assert message_definition(m.TFMessage).startswith(
        "geometry_msgs/TransformStamped[] transforms\n"
    )
    assert len(SEPARATOR) == 80 and set(SEPARATOR) == {"="}


def test_the_writer_round_trips_every_type_through_rosbags(tmp_path):
    path = tmp_path / "unit.mcap"
    samples = _samples()
    topics = [f"/t{k}" for k in range(len(samples))]
    with Recorder(path, metadata={"command": "test"}) as rec:
        for k, (topic, sample) in enumerate(zip(topics, samples, strict=True)):
            rec.write(topic, sample, 1_000_000_000 + k)
            rec.write(topic, sample, 2_000_000_000 + k)  # twice: sequence 1, 2
        made = rec.channel("/made", m.Bool)
        rec.add(made, 3_000_000_000, lambda: m.Bool(True))  # made in the writer thread
        rec.add(made, 3_000_000_001, lambda: 1 / 0)  # a maker that fails: dropped, said
    assert rec.closed and rec.dropped == 1 and "division by zero" in rec.error
    got = _read(path)
    assert set(got) == {*topics, "/made"}
    for topic, sample in zip(topics, samples, strict=True):
        kind, messages = got[topic]
        assert kind == ros_type(type(sample))
        assert [t for t, _, _ in messages] == [1_000_000_000 + int(topic[2:]),
                                               2_000_000_000 + int(topic[2:])]  # fmt: skip
        for _, raw, msg in messages:
            assert _plain(msg) == _plain(sample), topic  # the values, as rosbags reads them
            padded = sample.serialize() + b"\0" * (-len(sample.serialize()) % 4)
            assert raw == padded and raw[:4] == b"\x00\x01\x00\x00"  # CDR_LE, as DDS carries
    assert [_plain(msg) for *_, msg in got["/made"][1]] == [{"data": True}]
    assert rec.counts["/made"] == 1 and sum(rec.counts.values()) == 2 * len(samples) + 1

    # the records themselves, with the mcap package's reader
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert summary.statistics.message_count == 2 * len(samples) + 1
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
        assert meta == {"cjik": {"command": "test"}}
        sequences = [msg.sequence for _, c, msg in reader.iter_messages() if c.topic == "/t0"]
        assert sequences == [1, 2]


def test_a_crash_loses_only_what_was_not_flushed(tmp_path):
    """Killed before close (no summary, no footer): the chunks flushed every flush_every are
    in the file and read back by a streaming reader (``mcap recover`` does the same)."""
    path = tmp_path / "crash.mcap"
    rec = Recorder(path, flush_every=0.1)
    for k in range(50):
        rec.write("/joint_states", m.JointState(name=["j"], position=[float(k)]), k)
        rec.write("/cjik/enable", m.Bool(k % 2 == 0), k)
    until(lambda: not rec._queue and path.stat().st_size > 500, timeout=5.0)
    time.sleep(0.3)  # one more flush period: the thread has written and flushed
    crashed = path.read_bytes()  # the file as a crash would leave it now
    rec.close()
    with open(tmp_path / "copy.mcap", "wb") as f:
        f.write(crashed)
    got = []
    with open(tmp_path / "copy.mcap", "rb") as f:
        try:
            topics = {}
            for record in StreamReader(f, skip_magic=False).records:
                if type(record).__name__ == "Channel":
                    topics[record.id] = record.topic
                elif type(record).__name__ == "Message":
                    if topics[record.channel_id] == "/joint_states":
                        got.append(m.JointState.deserialize(record.data).position[0])
        except EndOfFile:  # where the crash cut it: no summary, no footer
            pass
    assert got == [float(k) for k in range(50)]
    stream = read_operator_stream(tmp_path / "copy.mcap")  # what cjik replay reads: all of it
    assert stream.enables == [(k, k % 2 == 0) for k in range(50)]
    assert len(_read(path)["/joint_states"][1]) == 50  # and the closed file has them all


def test_taps_record_the_bytes_written_and_taken(dds, tmp_path):
    """A recording participant's publishers and subscribers hand the recorder the very
    bytes they send and receive; a peer participant (not recorded) sees the same."""
    path = tmp_path / "taps.mcap"
    states = [m.JointState(header=m.Header(stamp=to_time(10.0 + k)), name=["a", "b"],
                           position=[0.1 * k, math.nan], velocity=[1.0, 2.0], effort=[])
              for k in range(5)]  # fmt: skip
    with Recorder(path) as rec:
        dds.record(rec)
        out = dds.publisher("/joint_states", m.JointState)
        commands = dds.subscriber("/cmd", m.JointTrajectory)
        with Participant(dds.domain_id) as peer:  # (the process's configuration: loopback)
            heard = peer.subscriber("/joint_states", m.JointState)
            send = peer.publisher("/cmd", m.JointTrajectory)
            until(lambda: out.matched() and send.matched() and heard.matched())
            for state in states:
                out.write(state)
            command = m.JointTrajectory(joint_names=["a"], points=[m.JointTrajectoryPoint(
                positions=[1.0], velocities=[0.5], time_from_start=to_duration(0.025))])  # fmt: skip
            raw = command.serialize()
            send.write(command)
            got_states: list = []
            until(lambda: got_states.extend(heard.take()) or len(got_states) == 5)
            taken: list = []
            until(lambda: taken.extend(commands.take()) or taken)
    assert _plain(got_states) == _plain(states) and _plain(taken) == _plain([command])
    got = _read(path)
    assert got["/joint_states"][0] == "sensor_msgs/msg/JointState"
    assert [_plain(msg) for *_, msg in got["/joint_states"][1]] == _plain(states)
    assert [bytes(r) for _, r, _ in got["/cmd"][1]] == [raw + b"\0" * (-len(raw) % 4)]


def test_transforms_are_the_end_effector_the_insertion_frame_and_the_opening(robot, constraint):
    q = robot.q_home
    constraint.engage(q)
    tf = TransformSource(robot, constraint).later(q, 12.5)()  # taken now, made later
    frames = {t.child_frame_id: t for t in tf.transforms}
    assert set(frames) == {robot.ee_site, "insertion", "opening"}
    assert {t.header.frame_id for t in tf.transforms} == {"world"}
    ee = frames[robot.ee_site].transform
    assert np.allclose([ee.translation.x, ee.translation.y, ee.translation.z],
                       robot.ee_pose(q).translation, atol=1e-12)  # fmt: skip
    fr = frames["insertion"].transform.translation
    assert np.allclose([fr.x, fr.y, fr.z], constraint.pose(q).translation, atol=1e-12)
    hole = frames["opening"].transform.translation
    assert np.allclose([hole.x, hole.y, hole.z], constraint.opening, atol=1e-12)
    assert tf.transforms[0].header.stamp == to_time(12.5)


# -- cjik teleop / cjik run / cjik replay --------------------------------------------------------
@pytest.fixture(scope="module")
def operator_file(tmp_path_factory):
    """0.6 s along x at 1 cm/s with the deadman, then the deadman released."""
    from cjik.teleop.devices import write_device_csv

    rows = [[k / 40, 0.01, 0, 0, 0, 0, 0, 1] for k in range(24)]
    rows += [[0.6, 0, 0, 0, 0, 0, 0, 0]]
    return write_device_csv(tmp_path_factory.mktemp("op") / "operator.csv", np.array(rows))


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if "solve_time" not in k}
    return value


def test_a_teleop_bag_holds_the_run_and_replays_it(operator_file, tmp_path, capsys, robot):
    from cjik.ros.bridge import FLIPPER_JOINTS, flipper_command

    bag, live, again = tmp_path / "rec.mcap", tmp_path / "live", tmp_path / "again"
    assert main(["teleop", "paper_sine_x", "--device", str(operator_file), "--headless",
                 "--duration", "1.0", "--record", str(bag), "--out", str(live), "--json",
                 "--no-progress"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert re.search(r"teleop record: recorded \d+ messages on 6 topics to ", err), err
    log = np.load(live / "trajectory.npz")
    got = _read(bag)
    samples = len(log["t"])
    expected = {
        "/joint_states": ("sensor_msgs/msg/JointState", samples),
        "/joint_trajectory_controller/joint_trajectory": ("trajectory_msgs/msg/JointTrajectory",
                                                          samples),
        "/cjik/status": ("diagnostic_msgs/msg/DiagnosticArray", samples),
        "/tf": ("tf2_msgs/msg/TFMessage", samples),
        "/cjik/twist": ("geometry_msgs/msg/TwistStamped", 25),
        "/cjik/enable": ("std_msgs/msg/Bool", 25),
    }  # fmt: skip
    assert {t: (kind, len(msgs)) for t, (kind, msgs) in got.items()} == expected
    # the joint states are the run's q, q̇ (simulated time; the flipper as four angles)
    fi = robot.flipper_index
    for k, (stamp, _, msg) in enumerate(got["/joint_states"][1]):
        assert stamp == round(log["t"][k] * 1e9)
        q, qdot = log["q"][k], log["qdot"][k]
        alpha, rate = flipper_command(robot.flipper, q[fi], qdot[fi])
        assert list(msg.name) == [
            *robot.joint_names[:fi],
            *FLIPPER_JOINTS,
            *robot.joint_names[fi + 1 :],
        ]
        assert msg.position.tolist() == [*q[:fi], alpha, alpha, alpha, alpha, *q[fi + 1 :]]
        assert msg.velocity.tolist() == [*qdot[:fi], rate, rate, rate, rate, *qdot[fi + 1 :]]
    # the deadman and the twists are the device file's, at their control steps
    enables = [bool(msg.data) for *_, msg in got["/cjik/enable"][1]]
    assert enables == [True] * 24 + [False]
    assert [msg.twist.linear.x for *_, msg in got["/cjik/twist"][1]] == [0.01] * 24 + [0.0]
    # /tf: the end effector where the run's q puts it
    last = got["/tf"][1][-1][2].transforms[0].transform.translation
    assert np.allclose([last.x, last.y, last.z], robot.ee_pose(log["q"][-1]).translation)

    assert main(["replay", str(bag), "--out", str(again), "--json", "--no-progress"]) == 0
    capsys.readouterr()
    replayed = json.loads((again / "metrics.json").read_text())
    metrics = json.loads((live / "metrics.json").read_text())
    assert _without_timings(replayed) == _without_timings(metrics)  # figure for figure


def test_a_run_bag_holds_its_samples(tmp_path, capsys, robot):
    bag = tmp_path / "run.mcap"
    assert main(["run", "paper_sine_x", "--duration", "0.25", "--out", str(tmp_path / "r"),
                 "--record", str(bag), "--no-progress", "--no-check", "--json"]) == 0  # fmt: skip
    out, err = capsys.readouterr()
    json.loads(out)  # stdout stays the metrics' JSON; the recording's line is on stderr
    assert "run record: recorded 44 messages on 4 topics" in err, err
    got = _read(bag)
    assert {t: len(msgs) for t, (_, msgs) in got.items()} == {
        "/joint_states": 11, "/joint_trajectory_controller/joint_trajectory": 11,
        "/cjik/status": 11, "/tf": 11,
    }  # fmt: skip
    log = np.load(tmp_path / "r" / "trajectory.npz")
    period = 1.0 / float(log["rate"])
    trajectory = got["/joint_trajectory_controller/joint_trajectory"][1][3][2]
    q, qdot = log["q_measured"][3], log["qdot_cmd"][3]
    i, k = robot.joint_names.index("joint_2"), list(trajectory.joint_names).index("joint_2")
    point = trajectory.points[0]  # q + θ̇T and θ̇, as the bridge commands
    assert point.velocities[k] == qdot[i] and point.positions[k] == q[i] + qdot[i] * period
    with bag.open("rb") as f:
        meta = {r.name: r.metadata for r in make_reader(f).iter_metadata()}["cjik"]
    assert meta["command"] == "run" and meta["task"] == "paper_sine_x"
    assert meta["clock"] == "simulation"


# -- bad input -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["run", "paper_sine_x", "--record", "x.json"], "--record: 'x.json' is not an .mcap path"),
        (["bridge", "--record", "bag.db3", "--duration", "1"], "is not an .mcap path"),
        (["sim-robot", "--record", "x", "--duration", "1"], "is not an .mcap path"),
        (["bridge", "--record", "FILE/x.mcap", "--duration", "1"], "cannot write the recording"),
        (["sim-robot", "--record", "FILE/x.mcap", "--duration", "1"], "cannot write the recording"),
        (["run", "paper_sine_x", "--duration", "0.1", "--record", "FILE/x.mcap"],
         "cannot write the recording"),
        (["replay", "GARBAGE"], "not a readable MCAP file"),
        (["replay", "EMPTY"], "no operator stream"),
        (["replay", "missing.mcap"], "cannot read the bag"),
        (["replay", "rec.json", "--task", "teleop"], "--task is for a bag"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_and_exit_1(argv, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("a file, not a folder\n")
    (tmp_path / "GARBAGE.mcap").write_bytes(b"\x89MCAP0\r\n not an mcap file at all")
    with Recorder(tmp_path / "EMPTY.mcap") as rec:  # a bag without the operator's topics
        rec.write("/joint_states", m.JointState(), 0)
    files = {"GARBAGE": "GARBAGE.mcap", "EMPTY": "EMPTY.mcap"}
    argv = [files.get(a, a) for a in argv]
    assert main([*argv, "--no-progress"] if argv[0] in ("run", "replay") else argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cjik: error: ") and words in err, err
    assert not (tmp_path / "x.json").exists()


def test_a_bag_without_its_task_needs_one(tmp_path, capsys):
    bag = tmp_path / "foreign.mcap"
    with Recorder(bag) as rec:  # no cjik metadata: as a bag ros2 bag record wrote
        for k in range(4):
            rec.write("/cjik/enable", m.Bool(True), k * 25_000_000)
            twist = m.TwistStamped(header=m.Header(frame_id="base_link"))
            rec.write("/cjik/twist", twist, k * 25_000_000)
    assert main(["replay", str(bag), "--no-progress"]) == 1
    assert "does not name its task" in capsys.readouterr().err
    stream = read_operator_stream(bag)
    assert len(stream.twists) == 4 and stream.enables[-1] == (75_000_000, True)
    assert main(["replay", str(bag), "--task", "teleop", "--out", str(tmp_path / "o"),
                 "--no-progress", "--json"]) == 0  # fmt: skip


# -- the README's three terminals, recorded ------------------------------------------------------
def _env() -> dict[str, str]:
    import os

    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    env["CYCLONEDDS_URI"] = loopback_config()
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _number(pattern: str, text: str) -> int:
    found = re.search(pattern, text)
    assert found is not None, (pattern, text)
    return int(found.group(1))


def test_a_robot_computer_records_without_the_simulator(tmp_path):
    """``cjik bridge --record`` with MuJoCo, matplotlib and tqdm not importable (the core and
    ``[ros]`` only): the bag is written (no joint states came: exit 4, a STALE status)."""
    from test_ros_install import BLOCKED, SITECUSTOMIZE

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE.format(blocked=BLOCKED))
    env = _env()
    env["PYTHONPATH"] = str(site)
    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "bridge", "--domain", str(random.randint(1, 200)),
         "--duration", "1", "--record", "b.mcap"],
        capture_output=True, text=True, timeout=120, check=False, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 4, done.stdout + done.stderr
    assert done.stderr.splitlines()[-1] == "blocked imports: []", done.stderr
    cycles = _number(r"bridge: (\d+) cycles", done.stdout)
    got = _read(tmp_path / "b.mcap")
    statuses = [msg.status[0].level for *_, msg in got["/cjik/status"][1]]
    assert 1 <= len(statuses) <= cycles and set(statuses) == {m.DiagnosticStatus.STALE}
    assert got["/tf"][1] == [] and got["/joint_states"][1] == []


def test_sigterm_leaves_a_readable_bag(tmp_path):
    """A sim-robot recording alone (no bridge: exit 4, never commanded), ended by SIGTERM."""
    domain = str(random.randint(1, 200))
    procs = Procs(tmp_path, _env(), bound=60.0)
    try:
        procs.start("sim", ["-m", "cjik.cli", "sim-robot", "--domain", domain, "--duration", "30",
                            "--metrics", "m.json", "--record", "sim.mcap"])  # fmt: skip
        procs.line("sim", "sim-robot 1.0 s:", timeout=45)
        procs.procs["sim"].send_signal(signal.SIGTERM)
        code = procs.wait("sim", 15)
    finally:
        procs.close()
    assert code == 4, procs.out("sim") + procs.err("sim")
    metrics = json.loads((tmp_path / "m.json").read_text())
    got = _read(tmp_path / "sim.mcap")
    assert len(got["/joint_states"][1]) == metrics["states_published"] > 100
    assert len(got["/tf"][1]) == metrics["states_published"]
    assert got["/joint_trajectory_controller/joint_trajectory"] == (
        "trajectory_msgs/msg/JointTrajectory",
        [],
    )
    assert f"recorded {2 * metrics['states_published']} messages on 3 topics" in procs.out("sim")


def test_the_three_terminals_recorded(tmp_path, robot):
    """``cjik sim-robot`` and ``cjik bridge`` with ``--record``, ``cjik operator`` playing a
    push, as in the README; SIGTERM ends the two recorders after the operator. The bags
    hold what the processes say they sent and received, byte for byte on the wire."""
    from cjik.ros.bridge import flipper_command
    from cjik.teleop.devices import write_device_csv

    rows = [[k / 40, 0.01, 0, 0, 0, 0, 0, 1] for k in range(40)]  # 1 s at 1 cm/s along x
    rows += [[1.0 + k / 40, 0, 0, 0, 0, 0, 0, 0] for k in range(20)]  # 0.5 s released
    write_device_csv(tmp_path / "push.csv", np.array(rows))
    domain = str(random.randint(1, 200))
    procs = Procs(tmp_path, _env(), bound=120.0)
    try:
        procs.start("sim", ["-m", "cjik.cli", "sim-robot", "paper_sine_x", "--domain", domain,
                            "--duration", "60", "--metrics", "sim.json",
                            "--record", "sim.mcap"])  # fmt: skip
        procs.start("bridge", ["-m", "cjik.cli", "bridge", "paper_sine_x", "--domain", domain,
                               "--duration", "60", "--record", "bridge.mcap"])  # fmt: skip
        procs.start("operator", ["-m", "cjik.cli", "operator", "--domain", domain,
                                 "--device", "csv", "push.csv", "--duration", "60"])  # fmt: skip
        assert procs.wait("operator", 90) == 0, procs.out("operator") + procs.err("operator")
        time.sleep(0.5)  # the arm at rest, the last statuses out
        codes = {}
        for name in ("bridge", "sim"):  # the bridge first: its halt reaches the robot
            procs.procs[name].send_signal(signal.SIGTERM)
            codes[name] = procs.wait(name, 20)
            time.sleep(0.2)
    finally:
        procs.close()
    outputs = {n: procs.out(n) + procs.err(n) for n in ("sim", "bridge", "operator")}
    for name, text in outputs.items():
        print(f"--- {name}\n{text}")
    assert codes == {"bridge": 0, "sim": 0}, outputs
    metrics = json.loads((tmp_path / "sim.json").read_text())
    sim, bridge = _read(tmp_path / "sim.mcap"), _read(tmp_path / "bridge.mcap")
    command = "/joint_trajectory_controller/joint_trajectory"
    assert {t: kind for t, (kind, _) in sim.items()} == {
        "/joint_states": "sensor_msgs/msg/JointState",
        command: "trajectory_msgs/msg/JointTrajectory",
        "/tf": "tf2_msgs/msg/TFMessage",
    }
    assert {t: kind for t, (kind, _) in bridge.items()} == {
        "/joint_states": "sensor_msgs/msg/JointState",
        "/cjik/twist": "geometry_msgs/msg/TwistStamped",
        "/spacenav/twist": "geometry_msgs/msg/Twist",
        "/cjik/enable": "std_msgs/msg/Bool",
        "/cjik/reset": "std_msgs/msg/Bool",
        command: "trajectory_msgs/msg/JointTrajectory",
        "/cjik/status": "diagnostic_msgs/msg/DiagnosticArray",
        "/tf": "tf2_msgs/msg/TFMessage",
    }

    # the counts the processes report
    published = _number(r"(\d+) commands published", outputs["bridge"])
    cycles = _number(r"bridge: (\d+) cycles", outputs["bridge"])
    twists = _number(r"(\d+) twists published", outputs["operator"])
    halts = _number(r"and (\d+) halt", outputs["operator"])
    states = sim["/joint_states"][1]
    assert len(states) == len(sim["/tf"][1]) == metrics["states_published"]
    assert len(sim[command][1]) == metrics["commands_received"] == published
    assert len(bridge[command][1]) == published
    assert len(bridge["/cjik/twist"][1]) == len(bridge["/cjik/enable"][1]) == twists + halts
    assert len(bridge["/tf"][1]) == published - 1  # one per Teleop cycle; the last command: a halt
    assert 1 <= len(bridge["/cjik/status"][1]) <= cycles
    assert bridge["/spacenav/twist"][1] == []

    # the very bytes on the wire: the commands the bridge sent are those the robot took, in
    # order; every joint state the bridge took is one the robot sent
    assert [raw for _, raw, _ in bridge[command][1]] == [raw for _, raw, _ in sim[command][1]]
    sent = {raw for _, raw, _ in states}
    assert all(raw in sent for _, raw, _ in bridge["/joint_states"][1])
    assert len(bridge["/joint_states"][1]) > 100

    # the robot's joint states are its own record of the run (its metrics)
    first = states[0][2]
    assert first.header.stamp.sec + first.header.stamp.nanosec * 1e-9 == pytest.approx(
        metrics["start_time"], abs=1e-6
    )
    fi = robot.flipper_index
    q0 = np.array(metrics["q0"])
    alpha0, _ = flipper_command(robot.flipper, q0[fi], 0.0)
    assert first.position.tolist() == [*q0[:fi], *[alpha0] * 4, *q0[fi + 1 :]]
    angles = [a for *_, msg in states for a in msg.position[fi : fi + 4]]
    assert [min(angles), max(angles)] == metrics["flipper_alpha_range"]
    last = states[-1][2].position
    q = np.array(metrics["q"])
    assert np.allclose([*last[:fi], *last[fi + 4 :]], [*q[:fi], *q[fi + 1 :]], atol=1e-5)
    arm = [k for k, name in enumerate(first.name) if name.startswith("joint_")]
    assert len(arm) == 7 and all(np.isfinite(msg.effort[arm]).all() for *_, msg in states)

    # the operator's push, and /tf: the end effector moved along x, the opening held
    assert [msg.twist.linear.x for *_, msg in bridge["/cjik/twist"][1]][:40] == [0.01] * 40
    tf = {t.child_frame_id: t.transform.translation for t in bridge["/tf"][1][-1][2].transforms}
    ee = robot.ee_pose(q).translation
    assert np.allclose([tf[robot.ee_site].x, tf[robot.ee_site].y, tf[robot.ee_site].z], ee,
                       atol=1e-4)  # fmt: skip
    assert np.allclose([tf["opening"].x, tf["opening"].y, tf["opening"].z],
                       metrics["opening_centre"], atol=1e-6)  # fmt: skip
    moved = sim["/tf"][1][-1][2].transforms[0].transform.translation.x - (
        sim["/tf"][1][0][2].transforms[0].transform.translation.x
    )
    assert moved == pytest.approx(0.01, rel=0.15)  # 1 s at 1 cm/s

    # and the bridge's bag replays (the operator's stream in the simulation)
    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "replay", "bridge.mcap", "--out", "replayed",
         "--json", "--no-progress", "--no-check"],
        capture_output=True, text=True, timeout=120, check=False, cwd=tmp_path, env=_env(),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    replayed = json.loads((tmp_path / "replayed" / "metrics.json").read_text())
    assert replayed["teleop"]["moved_mm"] == pytest.approx(10.0, rel=0.15)
