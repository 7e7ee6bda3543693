"""cjik.ros.cdr against cyclonedds' own serialiser: the same bytes out for the command and
the status, the same fields in for the joint states, twists and bools; anything else
(another encoding, truncated or malformed bytes) is a CdrError, and the bridge then uses
cyclonedds' decoder."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cjik.exceptions import InvalidInputError
from cjik.ros import cdr  # [ros] extra
from cjik.ros import messages as m

names = st.lists(st.text(min_size=1, max_size=12), max_size=12, unique=True)
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
stamps = st.tuples(st.integers(-(2**31), 2**31 - 1), st.integers(0, 999_999_999))


def _padded(msg) -> bytes:
    data = msg.serialize()
    return data.ljust((len(data) + 3) & ~3, b"\0")  # as cyclonedds' DataWriter writes it


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@settings(max_examples=150, deadline=None)
@given(names, st.data(), stamps, st.text(max_size=8))
def test_joint_states_decode_as_cyclonedds_does(joint_names, data, stamp, frame):
    n = len(joint_names)
    position = data.draw(st.lists(floats, min_size=n, max_size=n))
    velocity = data.draw(st.lists(floats, max_size=n))  # ROS allows empty or one per name
    effort = data.draw(st.sampled_from([[], position[::-1]]))
    msg = m.JointState(
        header=m.Header(stamp=m.Time(*stamp), frame_id=frame),
        name=joint_names, position=position, velocity=velocity, effort=effort,
    )  # fmt: skip
    cache = cdr.NameCache()
    for _ in range(2):  # the second time from the cache
        got = cdr.decode_joint_state(msg.serialize(), cache)
        assert got.name == tuple(joint_names) and got.frame_id == frame
        assert got.stamp == stamp[0] + stamp[1] * 1e-9
        for mine, theirs in (
            (got.position, position),
            (got.velocity, velocity),
            (got.effort, effort),
        ):
            assert len(mine) == len(theirs) and all(map(_same, mine, theirs))


def test_the_name_cache_notices_other_names():
    cache = cdr.NameCache()
    a = m.JointState(name=["joint_1", "joint_2"], position=[1.0, 2.0])
    b = m.JointState(name=["joint_2", "joint_1"], position=[3.0, 4.0])
    c = m.JointState(name=["joint_1", "joint_2", "joint_3"], position=[5.0, 6.0, 7.0])
    for msg in (a, b, a, c, a):
        got = cdr.decode_joint_state(msg.serialize(), cache)
        assert got.name == tuple(msg.name) and got.position == tuple(msg.position)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(allow_nan=False, width=64), min_size=6, max_size=6),
    stamps,
    st.text(max_size=10),
)
def test_twists_and_bools_decode_as_cyclonedds_does(v, stamp, frame):
    twist = m.Twist(m.Vector3(*v[:3]), m.Vector3(*v[3:]))
    got = cdr.decode_twist_stamped(
        m.TwistStamped(
            header=m.Header(stamp=m.Time(*stamp), frame_id=frame), twist=twist
        ).serialize()
    )
    assert got.twist == tuple(v) and got.frame_id == frame
    assert got.stamp == stamp[0] + stamp[1] * 1e-9
    assert cdr.decode_twist(twist.serialize()).twist == tuple(v)
    assert cdr.decode_bool(m.Bool(True).serialize()) is True
    assert cdr.decode_bool(m.Bool(False).serialize()) is False


@settings(max_examples=100, deadline=None)
@given(names, st.data(), st.floats(1e-4, 10.0))
def test_commands_encode_as_cyclonedds_does(joint_names, data, period):
    n = len(joint_names)
    positions = data.draw(st.lists(floats, min_size=n, max_size=n))
    velocities = data.draw(st.lists(floats, min_size=n, max_size=n))
    buffer = cdr.CommandBuffer("trajectory", joint_names, period)
    point = m.JointTrajectoryPoint(
        positions=positions, velocities=velocities, time_from_start=m.to_duration(period)
    )
    want = m.JointTrajectory(joint_names=joint_names, points=[point])
    assert buffer.fill(positions, velocities) == _padded(want)
    for kind, values in (("position", positions), ("velocity", velocities)):
        dim = m.MultiArrayDimension("joints", n, n)
        want = m.Float64MultiArray(layout=m.MultiArrayLayout(dim=[dim]), data=values)
        got = cdr.CommandBuffer(kind, joint_names, period).fill(positions, velocities)
        assert got == _padded(want), kind


@settings(max_examples=100, deadline=None)
@given(
    st.floats(0, 2e9), st.integers(0, 3), st.text(max_size=20), st.text(max_size=40),
    st.lists(st.tuples(st.text(max_size=10), st.text(max_size=30)), max_size=8),
)  # fmt: skip
def test_the_status_encodes_as_cyclonedds_does(stamp, level, message, hardware, values):
    want = m.DiagnosticArray(
        header=m.Header(stamp=m.to_time(stamp)),
        status=[m.DiagnosticStatus(
            level=level, name="cjik", message=message, hardware_id=hardware,
            values=[m.KeyValue(k, v) for k, v in values],
        )],
    )  # fmt: skip
    assert cdr.encode_diagnostic_array(stamp, level, "cjik", message, hardware, values) == _padded(
        want
    )


@settings(max_examples=100, deadline=None)
@given(
    st.floats(0, 2e9), st.text(max_size=20),
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=6, max_size=6),
)  # fmt: skip
def test_the_contact_wrench_encodes_as_cyclonedds_does(stamp, frame, values):
    want = m.WrenchStamped(
        header=m.Header(stamp=m.to_time(stamp), frame_id=frame),
        wrench=m.Wrench(force=m.Vector3(*values[:3]), torque=m.Vector3(*values[3:])),
    )
    got = cdr.encode_wrench_stamped(stamp, frame, values[:3], values[3:])
    assert got == _padded(want)
    assert cdr.encode_wrench_stamped(stamp, frame, values[:3]) == _padded(
        m.WrenchStamped(header=want.header, wrench=m.Wrench(force=want.wrench.force))
    )  # the torque zero by default
    with pytest.raises(InvalidInputError):  # not six values
        cdr.encode_wrench_stamped(stamp, frame, values[:2])


def test_other_encodings_and_broken_bytes_are_cdr_errors():
    good = m.JointState(name=["joint_1"], position=[1.0]).serialize()
    big_endian = b"\x00\x00" + good[2:]
    xcdr2 = b"\x00\x07" + good[2:]
    for data in (b"", b"\x00\x01", big_endian, xcdr2, good[:-4], good[:12]):
        with pytest.raises(cdr.CdrError):
            cdr.decode_joint_state(data)
    with pytest.raises(cdr.CdrError):
        cdr.decode_twist_stamped(m.TwistStamped().serialize()[:20])
    with pytest.raises(cdr.CdrError):
        cdr.decode_bool(b"\x00\x01\x00\x00")


def test_the_bridge_falls_back_to_cyclonedds_for_another_encoding():
    from cjik.ros.bridge import _joint_state

    msg = m.JointState(header=m.Header(stamp=m.Time(3, 5)), name=["a", "b"], position=[1.0, 2.0])
    xcdr2 = msg.serialize(use_version_2=True)
    assert xcdr2[:2] != b"\x00\x01"
    got = _joint_state(xcdr2, cdr.NameCache())
    assert got is not None and got.name == ("a", "b") and got.position == (1.0, 2.0)
    assert _joint_state(b"\x00\x01\x00\x00garbage", cdr.NameCache()) is None
    assert np.isclose(got.stamp, 3 + 5e-9)
