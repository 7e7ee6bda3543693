r"""The bridge's hot messages in CDR, encoded and decoded directly (no per-field objects).

ROS 2 over Cyclone DDS carries every message as plain CDR (XCDR1) in little-endian order,
behind the 4-byte encapsulation header ``00 01 00 00`` (CDR_LE): primitives aligned to
their size (8 at most) from the first byte after the header, a string as its uint32 length
(the terminating NUL included) then its bytes, a sequence as its uint32 count then its
elements. cyclonedds' Python serialiser walks the message field by field in Python: about
0.1 ms for a JointState, which at 500 Hz is a large part of a 2 ms cycle. Here:

- :class:`CdrWriter` / :class:`CdrReader`: that encoding, one primitive at a time, for the
  few shapes the bridge needs;
- :class:`CommandBuffer`: a JointTrajectory (one point) or Float64MultiArray built once for
  the bridge's joint names, whose positions and velocities are then overwritten in place
  every cycle (:meth:`CommandBuffer.fill`: one ``pack_into`` per array);
- :func:`decode_joint_state`, :func:`decode_twist_stamped`, :func:`decode_twist`,
  :func:`decode_bool`: the incoming messages as plain tuples and arrays; the names of a
  JointState, which do not change from one message to the next, are decoded once and reused
  while their bytes repeat;
- :func:`encode_diagnostic_array`: the bridge's status;
- :func:`encode_wrench_stamped`: the contact force (``/cjik/contact_wrench``).

Every function is checked against cyclonedds' own serialiser in the tests (the same bytes
out, the same fields in); anything that is not CDR_LE (big-endian, XCDR2) or does not parse
raises :class:`CdrError`, and the caller falls back to cyclonedds' deserialiser.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

from cjik.exceptions import InvalidInputError
from cjik.ros.messages import split_seconds

HEADER = b"\x00\x01\x00\x00"  #: encapsulation CDR_LE (XCDR1, little-endian), options 0
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_TIME = struct.Struct("<iI")
_TWIST = struct.Struct("<6d")


class CdrError(InvalidInputError):
    """Bytes that are not a CDR_LE message of the expected type."""


class CdrWriter:
    """Appends CDR_LE primitives to a buffer that starts with the encapsulation header."""

    def __init__(self) -> None:
        self.buf = bytearray(HEADER)

    def align(self, n: int) -> None:
        """Pad with zeros to a multiple of n bytes from the end of the header."""
        self.buf += b"\0" * (-(len(self.buf) - 4) % n)

    def uint32(self, value: int) -> None:
        self.align(4)
        self.buf += _U32.pack(value)

    def time(self, sec: int, nanosec: int) -> None:
        """builtin_interfaces/Time or Duration: int32 sec, uint32 nanosec."""
        self.align(4)
        self.buf += _TIME.pack(sec, nanosec)

    def octet(self, value: int) -> None:
        self.buf.append(value)

    def string(self, text: str) -> None:
        raw = text.encode()
        self.uint32(len(raw) + 1)
        self.buf += raw + b"\0"

    def strings(self, texts: Sequence[str]) -> None:
        self.uint32(len(texts))
        for text in texts:
            self.string(text)

    def float64s(self, values: Sequence[float]) -> int:
        """A sequence<float64>; returns the offset of its first element."""
        self.uint32(len(values))
        if values:
            self.align(8)
        at = len(self.buf)
        self.buf += struct.pack(f"<{len(values)}d", *values)
        return at

    def message(self) -> bytes:
        """The message, padded to a multiple of 4 bytes as cyclonedds writes it."""
        return bytes(self.buf + b"\0" * (-len(self.buf) % 4))


class CdrReader:
    """Reads CDR_LE primitives from a message (encapsulation header checked)."""

    def __init__(self, data: bytes, pos: int = 4) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] != 1:
            raise CdrError("not a CDR_LE message (encapsulation header is not 00 01)")
        self.data = data
        self.pos = pos

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def uint32(self) -> int:
        self.align(4)
        if self.pos + 4 > len(self.data):
            raise CdrError("message ends inside a uint32")
        (value,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return value

    def time(self) -> float:
        """builtin_interfaces/Time as seconds."""
        self.align(4)
        if self.pos + 8 > len(self.data):
            raise CdrError("message ends inside a time stamp")
        sec, nanosec = _TIME.unpack_from(self.data, self.pos)
        self.pos += 8
        return sec + nanosec * 1e-9

    def string(self) -> str:
        n = self.uint32()
        end = self.pos + n
        if n == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise CdrError("malformed string")
        text = bytes(self.data[self.pos : end - 1]).decode(errors="replace")
        self.pos = end
        return text

    def strings(self) -> tuple[str, ...]:
        return tuple(self.string() for _ in range(self.uint32()))


class JointStateData(NamedTuple):
    """A decoded sensor_msgs/JointState: stamp [s], frame, names, and per name position,
    velocity, effort."""

    stamp: float
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class TwistData(NamedTuple):
    """A decoded geometry_msgs/TwistStamped (stamp 0 and frame "" for a bare Twist)."""

    stamp: float
    frame_id: str
    twist: tuple[float, float, float, float, float, float]


class NameCache:
    """The names of the last JointState, reused while their bytes repeat."""

    def __init__(self) -> None:
        self.raw = b""
        self.names: tuple[str, ...] = ()


def _doubles(data: bytes, pos: int) -> tuple[tuple[float, ...], int]:
    """A sequence<float64> at pos (aligned to 4): its values and the offset after it."""
    if pos + 4 > len(data):
        raise CdrError("message ends inside a float64 sequence")
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    if n:
        pos += -(pos - 4) % 8
    end = pos + 8 * n
    if end > len(data):
        raise CdrError("message ends inside a float64 sequence")
    return struct.unpack_from(f"<{n}d", data, pos), end


def decode_joint_state(data: bytes, cache: NameCache | None = None) -> JointStateData:
    """sensor_msgs/JointState {Header header; string[] name; float64[] position, velocity,
    effort} from CDR_LE bytes. The names are decoded only when their bytes differ from the
    cache's (the encoding is self-delimiting: the same bytes from the same offset are the
    same names)."""
    r = CdrReader(data)
    stamp = r.time()
    frame = r.string()
    start = pos = r.pos + (-(r.pos - 4) % 4)
    if cache is not None and cache.raw and data.startswith(cache.raw, start):
        names, pos = cache.names, start + len(cache.raw)
        pos += -(pos - 4) % 4
    else:
        names = r.strings()
        pos = r.pos + (-(r.pos - 4) % 4)
        if cache is not None:
            cache.raw, cache.names = bytes(data[start : r.pos]), names
    position, pos = _doubles(data, pos)
    velocity, pos = _doubles(data, pos + (-(pos - 4) % 4))
    effort, _ = _doubles(data, pos + (-(pos - 4) % 4))
    return JointStateData(stamp, frame, names, position, velocity, effort)


def decode_twist_stamped(data: bytes) -> TwistData:
    """geometry_msgs/TwistStamped {Header header; Twist twist} from CDR_LE bytes."""
    r = CdrReader(data)
    stamp = r.time()
    frame = r.string()
    r.align(8)
    if r.pos + 48 > len(data):
        raise CdrError("message ends inside the twist")
    return TwistData(stamp, frame, _TWIST.unpack_from(data, r.pos))


def decode_twist(data: bytes) -> TwistData:
    """geometry_msgs/Twist {Vector3 linear, angular} from CDR_LE bytes."""
    r = CdrReader(data)
    if len(data) < 52:
        raise CdrError("message too short for a Twist")
    return TwistData(0.0, "", _TWIST.unpack_from(data, r.pos))


def decode_bool(data: bytes) -> bool:
    """std_msgs/Bool {bool data} from CDR_LE bytes."""
    CdrReader(data)
    if len(data) < 5:
        raise CdrError("message too short for a Bool")
    return data[4] != 0


def _time_parts(t: float) -> tuple[int, int]:
    """Seconds as (sec, nanosec) rounded as :func:`cjik.ros.messages.to_time` rounds them;
    (0, 0) where it refuses them (not finite, outside int32 seconds)."""
    try:
        return split_seconds(t, "time")
    except InvalidInputError:
        return 0, 0


class CommandBuffer:
    """A command message for fixed joint names, its numbers overwritten in place.

    ``kind``: ``"trajectory"`` — trajectory_msgs/JointTrajectory {Header header (stamp 0:
    start now); string[] joint_names; JointTrajectoryPoint[1] {positions, velocities,
    accelerations = [], effort = [], Duration time_from_start = period}}; ``"position"`` or
    ``"velocity"`` — std_msgs/Float64MultiArray {MultiArrayLayout {dim = [{"joints", n, n}],
    data_offset 0}; float64[] data} with the positions or the velocities.
    """

    def __init__(self, kind: str, joint_names: Sequence[str], period: float) -> None:
        n = len(joint_names)
        self.kind, self.n = kind, n
        w = CdrWriter()
        zeros = [0.0] * n
        if kind == "trajectory":
            w.time(0, 0)
            w.string("")
            w.strings(list(joint_names))
            w.uint32(1)
            self._positions = w.float64s(zeros)
            self._velocities = w.float64s(zeros)
            w.float64s([])
            w.float64s([])
            w.time(*_time_parts(period))
        elif kind in ("position", "velocity"):
            w.uint32(1)
            w.string("joints")
            w.uint32(n)
            w.uint32(n)
            w.uint32(0)
            at = w.float64s(zeros)
            self._positions = at if kind == "position" else -1
            self._velocities = at if kind == "velocity" else -1
        else:
            raise InvalidInputError(f"unknown command kind {kind!r}")
        self.buf = bytearray(w.message())
        self._pack = struct.Struct(f"<{n}d")

    def fill(self, positions: Sequence[float], velocities: Sequence[float]) -> bytes:
        """The message with these positions and velocities (n each)."""
        if self._positions >= 0:
            self._pack.pack_into(self.buf, self._positions, *positions)
        if self._velocities >= 0:
            self._pack.pack_into(self.buf, self._velocities, *velocities)
        return bytes(self.buf)


def encode_diagnostic_array(
    stamp: float,
    level: int,
    name: str,
    message: str,
    hardware_id: str,
    values: Sequence[tuple[str, str]],
) -> bytes:
    """diagnostic_msgs/DiagnosticArray {Header header (frame ""); DiagnosticStatus[1]
    {byte level; string name, message, hardware_id; KeyValue[] values}} as CDR_LE."""
    w = CdrWriter()
    w.time(*_time_parts(stamp))
    w.string("")
    w.uint32(1)
    w.octet(level)
    w.string(name)
    w.string(message)
    w.string(hardware_id)
    w.uint32(len(values))
    for key, value in values:
        w.string(key)
        w.string(value)
    return w.message()


def encode_wrench_stamped(
    stamp: float, frame_id: str, force: Sequence[float], torque: Sequence[float] = (0.0,) * 3
) -> bytes:
    """geometry_msgs/WrenchStamped {Header header; Wrench {Vector3 force, torque}} as
    CDR_LE: the stamp and the frame, then the six float64 aligned to 8."""
    values = [float(x) for x in force] + [float(x) for x in torque]
    if len(values) != 6:
        raise InvalidInputError(f"a wrench needs 3 force and 3 torque values, got {values}")
    w = CdrWriter()
    w.time(*_time_parts(stamp))
    w.string(frame_id)
    w.align(8)
    w.buf += _TWIST.pack(*values)
    return w.message()
