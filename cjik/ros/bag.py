r"""Recordings as ROS 2 bags: MCAP files in the ROS 2 profile, written off the control cycle.

The file is what ``ros2 bag record -s mcap`` writes, so ``ros2 bag info`` / ``play``,
rosbags, Foxglove / Lichtblick and Rerun open it:

- the MCAP header's profile is ``ros2``;
- one Schema per message type: name ``pkg/msg/Type`` (``sensor_msgs/msg/JointState``),
  encoding ``ros2msg``, data the message definition in ``.msg`` text followed by every type
  it depends on, each after a line of 80 ``=`` and a line ``MSG: pkg/msg/Type`` (the way
  rosbag2 concatenates them; :func:`message_definition`, generated from the IDL classes of
  :mod:`cjik.ros.messages`, so the schema is the layout of the bytes);
- one Channel per topic: the ROS name (``/joint_states``), message encoding ``cdr``;
- each Message's data is the CDR of the sample with its 4-byte encapsulation header
  (``00 01 00 00``: plain CDR, little-endian), exactly the bytes DDS carries; ``log_time``
  is when it was written or taken [ns, ROS time: the wall clock since the epoch, or the
  simulated time since the start for ``cjik run`` / ``cjik teleop``], ``publish_time`` the
  same, ``sequence`` counts per channel from 1;
- chunks compressed with zstd, message indexes, and the summary (schemas, channels,
  statistics, chunk indexes) and footer written on :meth:`Recorder.close`;
- a Metadata record ``cjik`` says what wrote the file (command, task, solver, rate, clock),
  which ``cjik replay`` reads.

**Off the cycle.** A :class:`Recorder` keeps a queue: the control cycle hands it the bytes
it sent or received, the channel and the time (:meth:`Recorder.tap`: one ``deque.append``)
or, for a message that is not on the wire (``/tf``), a function that makes it
(:meth:`Recorder.add`), and a writer thread moves the queue into the file every
``flush_every`` (1 s): messages into a chunk, the chunk compressed, the file flushed to the
operating system. A crash loses at most the last second (what was flushed is in the file
without a summary: ``mcap recover FILE`` rebuilds the index); :meth:`Recorder.close` (also
on SIGINT / SIGTERM in the CLIs, which end their loops and close) writes the rest, the
summary and the footer. The writer thread lets the cycle's thread run between every few
messages (``time.sleep(0)``), so the GIL is never held long.

**/tf.** :class:`TransformSource` gives tf2_msgs/TFMessage with three
geometry_msgs/TransformStamped in the frame ``world``: the end effector (child frame: the
robot's ``ee_site``, e.g. ``end_effector``), the insertion frame F_r (``insertion``) and the
opening (``opening``: the opening's centre with F_r's rotation at engagement), computed
with its own Pinocchio data in the writer thread.

:func:`record_run` writes a finished simulation (``cjik run``, ``cjik teleop``) on the same
topics from the run log's samples; :func:`read_operator_stream` reads a bag's operator
stream (``/cjik/twist``, ``/cjik/enable``) back for ``cjik replay``.
"""

from __future__ import annotations

import collections
import functools
import math
import os
import struct
import threading
import time
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cjik.exceptions import InvalidInputError
from cjik.optional import require
from cjik.ros import messages as m

require("mcap", "ros", "recording an MCAP bag")

import pinocchio as pin  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl import types as idl_types  # noqa: E402
from mcap.exceptions import EndOfFile, McapError  # noqa: E402
from mcap.records import Channel, Header, Message, Metadata, Schema  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402

if TYPE_CHECKING:
    from cjik.constraints.insertion import InsertionConstraint
    from cjik.model.robot import Robot

__all__ = [
    "BAG_FORMAT",
    "BAG_SUFFIX",
    "METADATA_NAME",
    "OperatorStream",
    "Recorder",
    "TransformSource",
    "bag_metadata",
    "check_bag_path",
    "message_definition",
    "read_operator_stream",
    "record_run",
    "ros_type",
    "task_reference",
    "wire_joint_names",
]

BAG_SUFFIX = ".mcap"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
METADATA_NAME = "cjik"  #: the Metadata record that says what wrote the bag
SEPARATOR = "=" * 80
CHUNK_SIZE = 4 * 1024 * 1024  # [bytes] a chunk closes at this size or at every flush
TF_TOPIC = "/tf"
WORLD_FRAME = "world"

#: a recorder's hook for one topic: tap(data, log_time, publish_time), the CDR bytes
#: (encapsulation header first) and the times [ns]
Tap = Callable[[bytes, int, int], None]
#: what the queue holds per message: channel, log time, publish time, bytes or a maker
_Item = tuple[int, int, int, "bytes | Callable[[], IdlStruct]"]

# the ROS message constants, which the IDL classes keep out of their fields
_CONSTANTS: dict[type, tuple[str, ...]] = {
    m.DiagnosticStatus: ("byte OK=0", "byte WARN=1", "byte ERROR=2", "byte STALE=3"),
}
_PRIMITIVES = {"int32", "uint32", "float64", "byte", "uint8", "int8", "int16", "uint16",
               "int64", "uint64", "float32"}  # fmt: skip


# -- message definitions -----------------------------------------------------------------------
def ros_type(message_type: type[IdlStruct]) -> str:
    """The ROS 2 name of an IDL message class: ``sensor_msgs/msg/JointState``."""
    package, kind, _, name = message_type.__idl_typename__.split(".")
    return f"{package}/{kind}/{name.rstrip('_')}"


def _short(message_type: type[IdlStruct]) -> str:
    """The name a field of this type has in ``.msg`` text: ``std_msgs/Header``."""
    package, _, name = ros_type(message_type).split("/")
    return f"{package}/{name}"


def _field_type(hint: Any) -> tuple[str, type[IdlStruct] | None]:
    """(the ``.msg`` type of a field, the message class it refers to or None)."""
    if hint is m.byte:
        return "byte", None
    if hint is bool:
        return "bool", None
    if hint is str:
        return "string", None
    if isinstance(hint, type) and issubclass(hint, IdlStruct):
        return _short(hint), hint
    if typing.get_origin(hint) is typing.Annotated:
        meta = typing.get_args(hint)[1]
        if isinstance(meta, str) and meta in _PRIMITIVES:
            return meta, None
        if isinstance(meta, idl_types.sequence):
            inner, ref = _field_type(meta.subtype)
            bound = "" if meta.max_length is None else f"<={meta.max_length}"
            return f"{inner}[{bound}]", ref
    raise InvalidInputError(f"no ROS .msg type for the IDL field type {hint!r}")


def _own_definition(message_type: type[IdlStruct]) -> tuple[str, list[type[IdlStruct]]]:
    hints = typing.get_type_hints(message_type, include_extras=True)
    lines = list(_CONSTANTS.get(message_type, ()))
    refs: list[type[IdlStruct]] = []
    for name, hint in hints.items():
        kind, ref = _field_type(hint)
        lines.append(f"{kind} {name}")
        if ref is not None and ref not in refs:
            refs.append(ref)
    return "\n".join(lines) + "\n", refs


@functools.cache
def message_definition(message_type: type[IdlStruct]) -> str:
    """The ``ros2msg`` schema of a message class: its ``.msg`` definition, then each type it
    depends on (depth first, each once) after ``SEPARATOR`` and ``MSG: pkg/msg/Type``::

        std_msgs/Header header
        string[] name
        ...
        ================================================================================
        MSG: std_msgs/msg/Header
        builtin_interfaces/Time stamp
        string frame_id
        ...
    """
    text, refs = _own_definition(message_type)
    parts = [text]
    seen: list[type[IdlStruct]] = []
    stack = list(reversed(refs))
    while stack:
        ref = stack.pop()
        if ref in seen:
            continue
        seen.append(ref)
        own, more = _own_definition(ref)
        parts.append(f"{SEPARATOR}\nMSG: {ros_type(ref)}\n{own}")
        stack.extend(reversed(more))
    return "".join(parts)


def _padded(data: bytes) -> bytes:
    """CDR bytes padded to a multiple of 4, as cyclonedds writes them."""
    return data + b"\0" * (-len(data) % 4)


def check_bag_path(path: str | Path, flag: str = "--record") -> Path:
    """``path`` as a Path when it ends in ``.mcap``, else InvalidInputError naming ``flag``."""
    path = Path(path)
    if path.suffix.lower() != BAG_SUFFIX:
        raise InvalidInputError(
            f"{flag}: {str(path)!r} is not an {BAG_SUFFIX} path (a recording is an MCAP file, "
            "a ROS 2 bag)"
        )
    return path


BAG_FORMAT = "cjik bag"  #: the ``format`` of the ``cjik`` Metadata record


def task_reference(task_path: str | Path, bag: str | Path) -> str:
    """How a bag names its task: a shipped task by its name, a task file by its path
    relative to the bag's folder (as :class:`cjik.experiments.teleop.Recording` does)."""
    from cjik.model.robot import data_dir

    path = Path(task_path).resolve()
    shipped = data_dir("tasks") / f"{path.stem}.toml"
    if path.suffix == ".toml" and shipped.is_file() and shipped.resolve() == path:
        return path.stem
    try:
        return Path(os.path.relpath(path, Path(bag).parent.resolve())).as_posix()
    except ValueError:  # another drive
        return str(path)


def bag_metadata(
    command: str, bag: str | Path, task_path: str | Path, **values: object
) -> dict[str, str]:
    """The ``cjik`` Metadata record of a bag: ``format``, ``version``, ``command`` (what
    wrote it), ``task`` (:func:`task_reference`) and ``values`` (``solver``, ``rate`` [Hz],
    ``clock``: ``wall`` or ``simulation``, ...), as strings."""
    doc = {"format": BAG_FORMAT, "version": "1", "command": command,
           "task": task_reference(task_path, bag)}  # fmt: skip
    doc.update({k: str(v) for k, v in values.items() if v is not None})
    return doc


def _library() -> str:
    """The MCAP header's ``library``: ``cjik <version>``."""
    import importlib.metadata

    try:
        return f"cjik {importlib.metadata.version('cjik')}"
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - a source tree
        return "cjik"


# -- the recorder ------------------------------------------------------------------------------
class Recorder:
    """An MCAP file in the ROS 2 profile (module docstring), written by a thread of its own.

    Args:
        path: the file (``.mcap``; its folder is made). A path that cannot be written is
            InvalidInputError at once.
        metadata: written as the Metadata record ``cjik`` (values as strings).
        flush_every: [s] how often the writer thread moves the queue into the file (a
            chunk) and flushes it: at most this much is lost in a crash.

    Attributes:
        path: the file. counts: messages written per topic (final after :meth:`close`).
        dropped: messages whose maker failed (not written); error: the first such failure,
            or the I/O error that stopped writing ("" for none).

    A context manager; :meth:`close` is idempotent. Register topics (:meth:`tap`,
    :meth:`channel`) before or while recording; :meth:`tap`'s function and :meth:`add`
    may be called from any thread.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, object] | None = None,
        flush_every: float = 1.0,
    ) -> None:
        self.path = check_bag_path(path, "recording")
        if not (math.isfinite(flush_every) and flush_every > 0):
            raise InvalidInputError(f"flush_every must be > 0 s, got {flush_every!r}")
        self.flush_every = float(flush_every)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("wb")
        except OSError as exc:
            raise InvalidInputError(
                f"cannot write the recording {self.path}: {exc.strerror or exc}"
            ) from None
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._lock = threading.Lock()  # the mcap Writer: channels (any thread), the thread, close
        self._queue: collections.deque[_Item] = collections.deque()
        self._schemas: dict[type, int] = {}
        self._channels: dict[str, tuple[int, type]] = {}
        self._topics: dict[int, str] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.dropped = 0
        self.error = ""
        self._failed = False
        self._closed = False
        try:
            self._writer.start(profile=PROFILE, library=_library())
            if metadata:
                self._writer.add_metadata(METADATA_NAME, {k: str(v) for k, v in metadata.items()})
            self._file.flush()
        except OSError as exc:
            self._file.close()
            raise InvalidInputError(
                f"cannot write the recording {self.path}: {exc.strerror or exc}"
            ) from None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cjik-bag-writer", daemon=True)
        self._thread.start()

    # -- registration ------------------------------------------------------------------
    def channel(self, topic: str, message_type: type[IdlStruct]) -> int:
        """The channel id of ``topic`` carrying ``message_type`` (registered at the first
        call; the same topic with another type: InvalidInputError)."""
        found = self._channels.get(topic)  # (registered: no lock, the writer thread keeps it)
        if found is not None and found[1] is message_type:
            return found[0]
        m.topic_name(topic)  # a valid ROS name
        with self._lock:
            found = self._channels.get(topic)
            if found is not None:
                if found[1] is not message_type:
                    raise InvalidInputError(
                        f"the recording already has {topic} as {ros_type(found[1])}, not "
                        f"{ros_type(message_type)}"
                    )
                return found[0]
            schema = self._schemas.get(message_type)
            if schema is None:
                definition = message_definition(message_type).encode()
                schema = self._writer.register_schema(
                    ros_type(message_type), SCHEMA_ENCODING, definition
                )
                self._schemas[message_type] = schema
            channel = self._writer.register_channel(topic, MESSAGE_ENCODING, schema)
            self._channels[topic] = (channel, message_type)
            self._topics[channel] = topic
            self._sequence[channel] = 0
            self.counts[topic] = 0
            return channel

    def tap(self, topic: str, message_type: type[IdlStruct]) -> Tap:
        """The function a DDS endpoint calls with every message it writes or takes:
        ``tap(data, log_time, publish_time)`` queues the bytes (one append)."""
        channel = self.channel(topic, message_type)
        append = self._queue.append

        def tap(data: bytes, log_time: int, publish_time: int) -> None:
            append((channel, log_time, publish_time, data))

        return tap

    def add(
        self,
        channel: int,
        log_time: int,
        payload: bytes | Callable[[], IdlStruct],
        publish_time: int | None = None,
    ) -> None:
        """Queue one message: its CDR bytes, or a function the writer thread calls to make
        it (off the cycle); times [ns]."""
        self._queue.append((channel, log_time, log_time if publish_time is None else publish_time,
                            payload))  # fmt: skip

    def write(self, topic: str, message: IdlStruct, log_time: int) -> None:
        """Serialise ``message`` now and queue it on ``topic`` (registered as its type)."""
        channel = self.channel(topic, type(message))
        self._queue.append((channel, log_time, log_time, _padded(message.serialize())))

    # -- the writer thread -------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self.flush_every):
            self._drain()

    def _drain(self) -> None:
        """Write what is queued (at most what was there when it began), close the chunk,
        flush the file."""
        queue = self._queue
        with self._lock:
            for k in range(len(queue)):
                channel, log_time, publish_time, payload = queue.popleft()
                if self._failed:
                    continue
                if not isinstance(payload, bytes):
                    try:
                        payload = _padded(payload().serialize())
                    except Exception as exc:  # a maker's failure costs that message only
                        self.dropped += 1
                        self.error = self.error or f"{self._topics[channel]}: {exc}"
                        continue
                sequence = self._sequence[channel] = self._sequence[channel] + 1
                try:
                    self._writer.add_message(channel, log_time, payload, publish_time, sequence)
                except OSError as exc:
                    self._fail(exc)
                    continue
                self.counts[self._topics[channel]] += 1
                if k % 32 == 31:
                    time.sleep(0)  # let the control cycle's thread have the GIL
            if not self._failed:
                try:
                    self._writer.flush()
                except OSError as exc:
                    self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self._failed = True
        self.error = f"cannot write the recording {self.path}: {exc.strerror or exc}"

    # -- the end -----------------------------------------------------------------------
    def close(self) -> None:
        """Write what is queued, the summary and the footer; close the file (idempotent).
        Raises InvalidInputError when the file could not be written."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join()
        self._drain()
        with self._lock:
            try:
                if not self._failed:
                    self._writer.finish()
                self._file.close()
            except OSError as exc:
                self._fail(exc)
        if self._failed:
            raise InvalidInputError(self.error)

    @property
    def closed(self) -> bool:
        return self._closed

    def summary(self) -> str:
        """One line: how many messages on how many topics went where."""
        total = sum(self.counts.values())
        text = f"recorded {total} messages on {len(self.counts)} topics to {self.path}"
        if self.dropped:
            text += f" ({self.dropped} not made: {self.error})"
        return text

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Recorder({str(self.path)!r}, {'closed' if self._closed else 'open'})"


# -- /tf ---------------------------------------------------------------------------------------
def _transform(pose: pin.SE3, parent: str, child: str, stamp: m.Time) -> m.TransformStamped:
    t = pose.translation
    q = pin.Quaternion(pose.rotation)
    return m.TransformStamped(
        header=m.Header(stamp=stamp, frame_id=parent),
        child_frame_id=child,
        transform=m.Transform(
            translation=m.Vector3(float(t[0]), float(t[1]), float(t[2])),
            rotation=m.Quaternion(float(q.x), float(q.y), float(q.z), float(q.w)),
        ),
    )


class TransformSource:
    """``/tf`` of a robot under the insertion constraint (module docstring): the end
    effector, F_r and the opening in ``world``, at a joint vector q.

    It has its own Pinocchio data, so :meth:`message` may run in the writer thread while
    the controller uses the robot's.
    """

    def __init__(
        self, robot: Robot, constraint: InsertionConstraint, world: str = WORLD_FRAME
    ) -> None:
        self.robot, self.constraint, self.world = robot, constraint, world
        self._data = robot.model.createData()

    def message(
        self,
        q: np.ndarray,
        stamp: float,
        opening: np.ndarray | None = None,
        opening_rotation: np.ndarray | None = None,
    ) -> m.TFMessage:
        """The TFMessage at q (robot order), stamped ``stamp`` [s]; the opening when given
        (its centre, world; rotation default: F_r's at q)."""
        ee, fr = self.poses(q)
        t = m.to_time(stamp)
        out = [
            _transform(ee, self.world, self.robot.ee_site, t),
            _transform(fr, self.world, "insertion", t),
        ]
        if opening is not None:
            rotation = fr.rotation if opening_rotation is None else opening_rotation
            hole = pin.SE3(np.asarray(rotation, dtype=float), np.asarray(opening, dtype=float))
            out.append(_transform(hole, self.world, "opening", t))
        return m.TFMessage(transforms=out)

    def poses(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        """The world poses of the end effector and of F_r at q."""
        robot, c = self.robot, self.constraint
        data = robot.placements(np.asarray(q, dtype=float), self._data)
        return pin.SE3(data.oMf[robot.ee_frame_id]), data.oMf[c.frame_id] * c.placement

    def later(self, q: np.ndarray, stamp: float) -> Callable[[], m.TFMessage]:
        """:meth:`message` at q, to be made later: the constraint's opening and reference
        rotation are taken now (q must not change afterwards)."""
        c = self.constraint
        return functools.partial(self.message, q, stamp, c.opening, c.reference_rotation)


# -- a finished simulation ---------------------------------------------------------------------
def _ns(seconds: float) -> int:
    return round(float(seconds) * 1e9)


def wire_joint_names(robot: Robot, flipper_joints: Sequence[str]) -> list[str]:
    """The joint names on the wire: the robot's, with its flipper's slide joint replaced by
    the four flipper angles (none: the slide joint as it is), as ``cjik sim-robot``."""
    names: list[str] = []
    for i, name in enumerate(robot.joint_names):
        if flipper_joints and i == robot.flipper_index:
            names.extend(flipper_joints)
        else:
            names.append(name)
    return names


def _wire_values(
    robot: Robot, values: np.ndarray, rates: np.ndarray, flipper_joints: Sequence[str],
    at: np.ndarray | None = None,
) -> tuple[list[float], list[float]]:  # fmt: skip
    """Positions and speeds in wire order: the flipper's height h and ḣ as four angles
    α = arccos(h/l_f), α̇ = −ḣ/(l_f sin α) (at the height ``at``, default h)."""
    from cjik.ros.bridge import flipper_command

    positions = [float(x) for x in values]
    speeds = [float(x) for x in rates]
    fi = robot.flipper_index
    if flipper_joints and fi is not None and robot.flipper is not None:
        h_at = None if at is None else float(at[fi])
        if math.isfinite(positions[fi]):
            alpha, rate = flipper_command(robot.flipper, positions[fi], speeds[fi], at=h_at)
        else:
            alpha, rate = math.nan, 0.0
        positions[fi : fi + 1] = [alpha] * 4
        speeds[fi : fi + 1] = [rate] * 4
    return positions, speeds


_ERROR_STATUSES = ("constraint_violated", "infeasible", "failed")
_WARN_STATUSES = ("singular", "limits_exceeded")


def _level(state: str, status: str) -> int:
    """The DiagnosticStatus level of a logged sample (the bridge's rule, from the log)."""
    if state == "stopped" or status in _ERROR_STATUSES:
        return m.DiagnosticStatus.ERROR
    if state == "halting" or status in _WARN_STATUSES:
        return m.DiagnosticStatus.WARN
    return m.DiagnosticStatus.OK


def record_run(
    recorder: Recorder,
    log: Any,
    robot: Robot,
    constraint: InsertionConstraint,
    *,
    readings: Sequence[Sequence[float]] = (),
    frame: str = "world",
    flipper_joints: Sequence[str] | None = None,
    topics: Mapping[str, str] | None = None,
) -> None:
    """Queue a finished simulation's samples on the wire's topics, at simulated time (ns
    since the run's start). ``log`` is the run's :class:`cjik.sim.log.RunLog` (its ``t``,
    ``q``, ``qdot``, ``q_measured``, ``qdot_cmd``, ``status``, ``controller_state``,
    ``believed_axis_distance``, ``opening_centre``, ``rate`` are read). At each control sample, ``/joint_states`` (the true q, q̇;
    the flipper as four angles; no effort: the loop has no torque sensors), the command
    (trajectory_msgs/JointTrajectory, one point q_measured + θ̇T and θ̇, as the bridge
    sends it), ``/cjik/status`` (the state, the solver status and the believed axis
    distance) and ``/tf``; and, for a teleoperation run, its device ``readings``
    (:attr:`cjik.sim.teleop.TeleopLoop.readings`) as ``/cjik/twist`` (TwistStamped in
    ``frame``; a pose goal has no twist) and ``/cjik/enable`` (the deadman); for a run with
    contact sensing (``log.sensing``), ``/cjik/contact_wrench`` as the bridge publishes it:
    the estimated force (``estimated_force``) at each sample where the detector saw a
    contact (``sensing_contact``), zeros once at the sample it released, in ``world``.

    ``flipper_joints`` default :data:`cjik.ros.bridge.FLIPPER_JOINTS`; ``topics`` the
    bridge's roles (default :data:`cjik.ros.bridge.DEFAULT_TOPICS` and the trajectory
    command topic).
    """
    from cjik.ros.bridge import COMMAND_TOPICS, DEFAULT_TOPICS, FLIPPER_JOINTS

    flippers = tuple(FLIPPER_JOINTS if flipper_joints is None else flipper_joints)
    roles = {**DEFAULT_TOPICS, "command": COMMAND_TOPICS["trajectory"], **(topics or {})}
    names = wire_joint_names(robot, flippers)
    period = 1.0 / float(log.rate)
    source = TransformSource(robot, constraint)
    opening = np.asarray(log.opening_centre, dtype=float)
    # the opening: the scene's centre, with F_r's rotation where the run began (engaged)
    rotation = source.poses(log.q_measured[0])[1].rotation if len(log.q) else None
    rows = sorted((list(r) for r in readings), key=lambda r: r[0])
    next_row = 0
    state = np.asarray(log.controller_state, dtype=str)
    status = np.asarray(log.status, dtype=str)
    believed = np.asarray(log.believed_axis_distance, dtype=float)
    sensed = bool(getattr(log, "sensing", False))
    felt = np.asarray(getattr(log, "sensing_contact", ()), dtype=bool)
    forces = np.asarray(getattr(log, "estimated_force", ()), dtype=float).reshape(-1, 3)
    pressed = False  # the last wrench written was a contact's
    for k, t in enumerate(np.asarray(log.t, dtype=float)):
        ns, stamp = _ns(t), m.to_time(float(t))
        positions, speeds = _wire_values(robot, log.q[k], log.qdot[k], flippers)
        recorder.write(
            roles["joint_states"],
            m.JointState(header=m.Header(stamp=stamp), name=list(names), position=positions,
                         velocity=speeds),
            ns,
        )  # fmt: skip
        while next_row < len(rows) and rows[next_row][0] <= t + 1e-9:
            row = rows[next_row]
            next_row += 1
            recorder.write(roles["enable"], m.Bool(bool(row[8] > 0.5)), ns)
            if len(row) == 9:  # a twist (16 numbers: a pose goal)
                v = [float(x) for x in row[2:8]]
                twist = m.Twist(linear=m.Vector3(*v[:3]), angular=m.Vector3(*v[3:]))
                header = m.Header(stamp=m.to_time(float(row[1])), frame_id=frame)
                recorder.write(roles["twist"], m.TwistStamped(header=header, twist=twist), ns)
        q_meas, qdot = log.q_measured[k], log.qdot_cmd[k]
        targets, rates = _wire_values(robot, q_meas + qdot * period, qdot, flippers, at=q_meas)
        point = m.JointTrajectoryPoint(
            positions=targets, velocities=rates, time_from_start=m.to_duration(period)
        )
        recorder.write(
            roles["command"], m.JointTrajectory(joint_names=list(names), points=[point]), ns
        )
        state_k = str(state[k]) if k < len(state) and state[k] else "scripted"
        status_k = str(status[k]) if k < len(status) else ""
        distance = float(believed[k]) if k < len(believed) else math.nan
        values = [
            m.KeyValue("state", state_k),
            m.KeyValue("solver status", status_k),
            m.KeyValue("axis_distance_mm", f"{1e3 * distance:.6f}"),
        ]
        diag = m.DiagnosticStatus(level=_level(state_k, status_k), name="cjik",
                                  message=state_k, hardware_id=robot.name, values=values)  # fmt: skip
        recorder.write(
            roles["status"], m.DiagnosticArray(header=m.Header(stamp=stamp), status=[diag]), ns
        )
        recorder.write(TF_TOPIC, source.message(log.q[k], float(t), opening, rotation), ns)
        if sensed and k < len(felt) and (felt[k] or pressed):
            force = forces[k] if felt[k] and np.all(np.isfinite(forces[k])) else np.zeros(3)
            wrench = m.Wrench(force=m.Vector3(*(float(x) for x in force)))
            header = m.Header(stamp=stamp, frame_id=WORLD_FRAME)
            recorder.write(
                roles["contact_wrench"], m.WrenchStamped(header=header, wrench=wrench), ns
            )
            pressed = bool(felt[k])


# -- reading the operator's stream back ---------------------------------------------------------
@dataclass
class OperatorStream:
    """A bag's operator stream (:func:`read_operator_stream`).

    Attributes:
        metadata: the bag's ``cjik`` Metadata record ({} for a bag cjik did not write).
        twists: (log time [ns], frame_id, twist (6,), header stamp [s]) of each
            TwistStamped, in log-time order.
        enables: (log time [ns], deadman) of each Bool.
        end: the log time of the bag's last message [ns].
    """

    metadata: dict[str, str] = field(default_factory=dict)
    twists: list[tuple[int, str, np.ndarray, float]] = field(default_factory=list)
    enables: list[tuple[int, bool]] = field(default_factory=list)
    end: int = 0


def read_operator_stream(
    path: str | Path, twist_topic: str = "/cjik/twist", enable_topic: str = "/cjik/enable"
) -> OperatorStream:
    """The operator's messages of a bag: geometry_msgs/TwistStamped on ``twist_topic`` and
    std_msgs/Bool on ``enable_topic``, read in one pass over the file's records, so a bag
    a crash cut short (no summary, no footer) gives what was flushed (InvalidInputError:
    not an MCAP file of the ROS 2 profile, not readable, a topic of another type, neither
    topic in it)."""
    path = check_bag_path(path, "replay")
    expected = {twist_topic: m.TwistStamped, enable_topic: m.Bool}
    stream = OperatorStream()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        with path.open("rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Header) and record.profile != PROFILE:
                        raise InvalidInputError(
                            f"{path}: not a ROS 2 bag (MCAP profile {record.profile!r})"
                        )
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                        stream.metadata = dict(record.metadata)
                    elif isinstance(record, Message):
                        _take_operator(path, record, channels, schemas, expected, stream)
            except EndOfFile:  # cut short by a crash: what was flushed
                pass
    except OSError as exc:
        raise InvalidInputError(f"cannot read the bag {path}: {exc.strerror or exc}") from None
    except (McapError, ValueError, struct.error) as exc:  # (mcap's own checks)
        raise InvalidInputError(f"{path}: not a readable MCAP file ({exc})") from None
    if not stream.twists and not stream.enables:
        raise InvalidInputError(
            f"{path}: no operator stream: no message on {twist_topic} or {enable_topic}"
        )
    stream.twists.sort(key=lambda x: x[0])
    stream.enables.sort(key=lambda x: x[0])
    return stream


def _take_operator(
    path: Path,
    message: Message,
    channels: Mapping[int, Channel],
    schemas: Mapping[int, Schema],
    expected: Mapping[str, type[IdlStruct]],
    stream: OperatorStream,
) -> None:
    """One Message record into ``stream`` when its channel is an operator topic."""
    stream.end = max(stream.end, message.log_time)
    channel = channels.get(message.channel_id)
    kind = None if channel is None else expected.get(channel.topic)
    if channel is None or kind is None:
        return
    schema = schemas.get(channel.schema_id)
    if schema is None or schema.name != ros_type(kind):
        have = "no schema" if schema is None else schema.name
        raise InvalidInputError(f"{path}: {channel.topic} carries {have}, not {ros_type(kind)}")
    try:
        msg: Any = kind.deserialize(message.data)
    except Exception as exc:  # cyclonedds raises what the bytes make it raise
        raise InvalidInputError(
            f"{path}: a {ros_type(kind)} on {channel.topic} is not valid CDR ({exc})"
        ) from None
    if kind is m.Bool:
        stream.enables.append((message.log_time, bool(msg.data)))
    else:
        a, b = msg.twist.linear, msg.twist.angular
        twist = np.array([a.x, a.y, a.z, b.x, b.y, b.z], dtype=float)
        stamp = m.from_time(msg.header.stamp)
        stream.twists.append((message.log_time, msg.header.frame_id, twist, stamp))
