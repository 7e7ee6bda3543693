"""ROS 2 messages as Cyclone DDS IDL dataclasses, in the conventions of ``rmw_cyclonedds``.

Each class is the DDS form of one ROS message: its DDS type name is
``pkg::msg::dds_::Type_`` (``typename="pkg.msg.dds_.Type_"`` here), its fields are the
message's fields in the message's order with the ROS types' IDL equivalents (``int32``,
``uint32``, ``float64``, ``string``, ``byte`` = octet, ``sequence<T>`` for ``T[]``), and it
is ``@final``: plain (XCDR1) CDR, the encoding ROS uses (``@appendable`` would switch to
XCDR2, which ROS nodes cannot read). Every field has the ROS default (zero, empty string,
empty sequence, default-constructed message), so ``JointState(name=[...], position=[...])``
works as in rclpy.

Also: :func:`to_time` / :func:`from_time` (and the Duration pair) convert seconds as
rclpy does, :func:`topic_name` maps a ROS topic name to its DDS topic, and
:data:`DEFAULT_QOS` / :data:`SENSOR_QOS` are ROS's two QoS presets.

No ``from __future__ import annotations`` here: cyclonedds resolves the field types when
each class is created.
"""

import numbers
import re
from dataclasses import dataclass, field

from cjik.exceptions import InvalidInputError
from cjik.optional import require

require("cyclonedds", "ros", "cjik.ros")

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl import types as _types  # noqa: E402
from cyclonedds.idl.annotations import final  # noqa: E402
from cyclonedds.idl.types import float64, int32, sequence, uint32  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

# IDL octet (ROS ``byte``): cyclonedds 11 calls it ``byte``; 0.10 has no ``byte`` and its
# ``uint8`` is the octet (TypeObject TK_BYTE), so it stands in there
byte = getattr(_types, "byte", _types.uint8)

__all__ = [
    "DEFAULT_QOS",
    "MESSAGE_TYPES",
    "SENSOR_QOS",
    "Bool",
    "DiagnosticArray",
    "DiagnosticStatus",
    "Duration",
    "Float64MultiArray",
    "Header",
    "JointState",
    "JointTrajectory",
    "JointTrajectoryPoint",
    "KeyValue",
    "MultiArrayDimension",
    "MultiArrayLayout",
    "Quaternion",
    "TFMessage",
    "Time",
    "Transform",
    "TransformStamped",
    "Twist",
    "TwistStamped",
    "Vector3",
    "Wrench",
    "WrenchStamped",
    "from_duration",
    "from_time",
    "ros_type_name",
    "split_seconds",
    "to_duration",
    "to_time",
    "topic_name",
    "with_depth",
]

# --- builtin_interfaces ---------------------------------------------------------------


@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    """builtin_interfaces/Time: ``sec + nanosec·1e-9`` seconds, nanosec in [0, 1e9)."""

    sec: int32 = 0
    nanosec: uint32 = 0


@final
@dataclass
class Duration(IdlStruct, typename="builtin_interfaces.msg.dds_.Duration_"):
    """builtin_interfaces/Duration: ``sec + nanosec·1e-9`` seconds, nanosec in [0, 1e9)."""

    sec: int32 = 0
    nanosec: uint32 = 0


# --- std_msgs -------------------------------------------------------------------------


@final
@dataclass
class Header(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    """std_msgs/Header: the time stamp and the frame the data is in."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@final
@dataclass
class Bool(IdlStruct, typename="std_msgs.msg.dds_.Bool_"):
    """std_msgs/Bool."""

    data: bool = False


@final
@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayDimension_"):
    """std_msgs/MultiArrayDimension: one dimension's label, size and stride."""

    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@final
@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayLayout_"):
    """std_msgs/MultiArrayLayout: the dimensions and the offset of the first element."""

    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: uint32 = 0


@final
@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs.msg.dds_.Float64MultiArray_"):
    """std_msgs/Float64MultiArray (what ros2_control's forward command controllers take)."""

    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[float64] = field(default_factory=list)


# --- sensor_msgs ----------------------------------------------------------------------


@final
@dataclass
class JointState(IdlStruct, typename="sensor_msgs.msg.dds_.JointState_"):
    """sensor_msgs/JointState: names and, per name, position [rad|m], velocity, effort."""

    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


# --- geometry_msgs --------------------------------------------------------------------


@final
@dataclass
class Vector3(IdlStruct, typename="geometry_msgs.msg.dds_.Vector3_"):
    """geometry_msgs/Vector3."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@final
@dataclass
class Twist(IdlStruct, typename="geometry_msgs.msg.dds_.Twist_"):
    """geometry_msgs/Twist: linear [m/s] and angular [rad/s] velocity."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@final
@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs.msg.dds_.TwistStamped_"):
    """geometry_msgs/TwistStamped: a twist with its time and frame."""

    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@final
@dataclass
class Wrench(IdlStruct, typename="geometry_msgs.msg.dds_.Wrench_"):
    """geometry_msgs/Wrench: force [N] and torque [N·m]."""

    force: Vector3 = field(default_factory=Vector3)
    torque: Vector3 = field(default_factory=Vector3)


@final
@dataclass
class WrenchStamped(IdlStruct, typename="geometry_msgs.msg.dds_.WrenchStamped_"):
    """geometry_msgs/WrenchStamped: a wrench with its time and frame."""

    header: Header = field(default_factory=Header)
    wrench: Wrench = field(default_factory=Wrench)


@final
@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs.msg.dds_.Quaternion_"):
    """geometry_msgs/Quaternion: x, y, z, w (ROS's default is the identity, w = 1)."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@final
@dataclass
class Transform(IdlStruct, typename="geometry_msgs.msg.dds_.Transform_"):
    """geometry_msgs/Transform: a translation [m] and a rotation."""

    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@final
@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs.msg.dds_.TransformStamped_"):
    """geometry_msgs/TransformStamped: the pose of ``child_frame_id`` in ``header.frame_id``."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


# --- tf2_msgs -------------------------------------------------------------------------


@final
@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs.msg.dds_.TFMessage_"):
    """tf2_msgs/TFMessage: the transforms of ``/tf``."""

    transforms: sequence[TransformStamped] = field(default_factory=list)


# --- trajectory_msgs ------------------------------------------------------------------


@final
@dataclass
class JointTrajectoryPoint(IdlStruct, typename="trajectory_msgs.msg.dds_.JointTrajectoryPoint_"):
    """trajectory_msgs/JointTrajectoryPoint: one waypoint and its time from the start."""

    positions: sequence[float64] = field(default_factory=list)
    velocities: sequence[float64] = field(default_factory=list)
    accelerations: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)
    time_from_start: Duration = field(default_factory=Duration)


@final
@dataclass
class JointTrajectory(IdlStruct, typename="trajectory_msgs.msg.dds_.JointTrajectory_"):
    """trajectory_msgs/JointTrajectory: joint names and the waypoints over them."""

    header: Header = field(default_factory=Header)
    joint_names: sequence[str] = field(default_factory=list)
    points: sequence[JointTrajectoryPoint] = field(default_factory=list)


# --- diagnostic_msgs ------------------------------------------------------------------


@final
@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs.msg.dds_.KeyValue_"):
    """diagnostic_msgs/KeyValue."""

    key: str = ""
    value: str = ""


@final
@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticStatus_"):
    """diagnostic_msgs/DiagnosticStatus: one component's level, message and values.

    The level constants (``DiagnosticStatus.OK`` ...) are class attributes, not fields:
    ROS keeps message constants out of the DDS struct.
    """

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3

    level: byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@final
@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticArray_"):
    """diagnostic_msgs/DiagnosticArray."""

    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


MESSAGE_TYPES: tuple[type[IdlStruct], ...] = (
    Time,
    Duration,
    Header,
    Bool,
    MultiArrayDimension,
    MultiArrayLayout,
    Float64MultiArray,
    JointState,
    Vector3,
    Twist,
    TwistStamped,
    Wrench,
    WrenchStamped,
    Quaternion,
    Transform,
    TransformStamped,
    TFMessage,
    JointTrajectoryPoint,
    JointTrajectory,
    KeyValue,
    DiagnosticStatus,
    DiagnosticArray,
)
"""Every message type defined here."""


def ros_type_name(message_type: type[IdlStruct]) -> str:
    """The DDS type name on the wire: ``sensor_msgs::msg::dds_::JointState_`` for JointState."""
    return message_type.__idl_typename__.replace(".", "::")


# --- time -----------------------------------------------------------------------------

_NS = 1_000_000_000
_INT32 = 2**31


def split_seconds(seconds: float, what: str) -> tuple[int, int]:
    """(sec, nanosec) of ``seconds``, rounded to the nanosecond, nanosec in [0, 1e9) (rclpy's
    convention); InvalidInputError naming ``what`` for a non-number, non-finite or beyond
    int32 seconds."""
    if isinstance(seconds, bool) or not isinstance(seconds, numbers.Real):
        raise InvalidInputError(f"{what} must be a number of seconds, got {seconds!r}")
    try:
        ns = seconds * _NS if isinstance(seconds, int) else round(float(seconds) * _NS)
    except (ValueError, OverflowError) as exc:
        raise InvalidInputError(
            f"{what} must be a finite number of seconds, got {seconds!r}"
        ) from exc
    sec, nanosec = divmod(ns, _NS)  # floor: nanosec in [0, 1e9) also for negative times
    if not -_INT32 <= sec < _INT32:
        raise InvalidInputError(f"{what} {seconds!r} s is outside int32 seconds")
    return sec, nanosec


def to_time(seconds: float) -> Time:
    """builtin_interfaces/Time of ``seconds``, as rclpy's ``Time.to_msg()``.

    Rounded to the nanosecond; ``sec = floor(t)`` and ``nanosec`` in [0, 1e9), so -1.5 s is
    ``Time(sec=-2, nanosec=500_000_000)``. Raises InvalidInputError for a non-finite time
    or one outside int32 seconds.
    """
    sec, nanosec = split_seconds(seconds, "time")
    return Time(sec=sec, nanosec=nanosec)


def from_time(stamp: Time) -> float:
    """Seconds of a builtin_interfaces/Time (``sec + nanosec·1e-9``)."""
    return stamp.sec + stamp.nanosec / _NS


def to_duration(seconds: float) -> Duration:
    """builtin_interfaces/Duration of ``seconds`` (rounded to the nanosecond, as :func:`to_time`)."""
    sec, nanosec = split_seconds(seconds, "duration")
    return Duration(sec=sec, nanosec=nanosec)


def from_duration(span: Duration) -> float:
    """Seconds of a builtin_interfaces/Duration."""
    return span.sec + span.nanosec / _NS


# --- topics and QoS -------------------------------------------------------------------

_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def topic_name(name: str) -> str:
    """The DDS topic of a ROS topic: ``"/joint_states"`` -> ``"rt/joint_states"``.

    A relative name (``"joint_states"``) is taken in the root namespace, as for a node with
    no namespace. Raises InvalidInputError for names ROS rejects (empty, ``//``, a trailing
    ``/``, a token starting with a digit or holding other characters than letters, digits
    and ``_``) and for private (``~``) names, which need a node.
    """
    if not isinstance(name, str):
        raise InvalidInputError(f"a ROS topic name is a string, got {name!r}")
    path = name[1:] if name.startswith("/") else name
    tokens = path.split("/")
    if not path or not all(_TOKEN.match(token) for token in tokens):
        raise InvalidInputError(f"{name!r} is not a valid ROS topic name")
    return "rt/" + path


DEFAULT_QOS = Qos(
    Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
    Policy.Durability.Volatile,
    Policy.History.KeepLast(10),
)
"""ROS's default QoS (``rmw_qos_profile_default``, rclpy's ``QoSProfile(depth=10)``):
reliable, volatile, keep-last 10. A write blocks at most 100 ms on a full history."""

SENSOR_QOS = Qos(
    Policy.Reliability.BestEffort,
    Policy.Durability.Volatile,
    Policy.History.KeepLast(5),
)
"""ROS's sensor-data QoS (``qos_profile_sensor_data``): best effort, volatile, keep-last 5."""


def with_depth(qos: Qos, depth: int) -> Qos:
    """``qos`` with a keep-last history of ``depth`` samples (its other policies kept)."""
    return qos + Qos(Policy.History.KeepLast(int(depth)))
