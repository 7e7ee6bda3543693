r"""The robot's limits as one record (:class:`JointLimits`), and the named profiles they
come from.

A *limit profile* says which figures a robot is limited to: its joints' speeds, their
accelerations, their ranges and their efforts. A robot is loaded with one
(``cjik.load_robot("rosi_gen3", limits="ros2_kortex")``, a task file's ``[robot] limits``,
the bridge's ``limits``); its :attr:`cjik.Robot.limits` is the record, in joint order, and
``robot.velocity_limits`` / ``robot.acceleration_limits`` are its arrays. Every bound of a
control step (:mod:`cjik.limits`) is computed from it.

Profiles (:data:`PROFILES`; :func:`limit_profiles` lists the names):

- ``"urdf"`` (the default: cjik's figures so far) — the speeds of Kinova's Gen3 URDF, as the
  MJCF stores them (``<custom><numeric name="velocity_limit:joint_k">``: 1.3963 rad/s for
  joints 1–4, 1.2218 rad/s for 5–7); no acceleration limit (a URDF has none: ∞).
- ``"ros2_kortex"`` — Kinova's ROS driver, ``kortex_description/arms/gen3/7dof/config/
  joint_limits.yaml``: 0.8727 rad/s (50 °/s) for all seven joints, 1.0 rad/s² for joints
  1–4 and 10.0 rad/s² for joints 5–7. The file is the same in ros2_kortex
  (github.com/Kinovarobotics/ros2_kortex, branch main at 1fdbef345954b326627dc3792981e18e2221450b,
  blob f5c04e34a14bdbd08356456739032a86f634da08, unchanged since bb2f33f935674a442bd4e78cbaea6d3442c2e9f3,
  2021-07-22) and in ROS 1's ros_kortex (branch noetic-devel at
  6cd75d45f4d00413d73fe2af96f4d0c7d8f234be, the same numbers since
  d2bf9e89eb7c6c7b5dedc4f1b96c169f7f7b0013, 2020-08-05). (ros2_kortex's MoveIt
  configuration, ``kortex_moveit_config/kinova_gen3_7dof_robotiq_2f_85_moveit_config/config/
  joint_limits.yaml``, gives the planner other figures, the URDF's speeds and 8.6 rad/s²;
  the driver's file is the one a commanded arm is held to.)

In both profiles the ranges are the MJCF's (the joint_limits.yaml gives none) and the
efforts are the URDF's (``kortex_description/arms/gen3/7dof/urdf/gen3_macro.xacro``:
39 N·m for joints 1–4, 9 N·m for 5–7; a record of the drives' rating, no bound of a step).

The platform's joints are no Gen3 joints. Their speeds are the MJCF's in both profiles:
the flipper height's is derived from the flippers' 45 °/s (l_f α̇_max, its largest value;
the step's bound is :meth:`cjik.Flipper.height_step_bounds`), the 10-DOF platform's chassis
roll and pitch have 0.2 rad/s. ROSI gives no acceleration figure for them. ``"urdf"``
leaves them without one (∞, as before). ``"ros2_kortex"`` gives them cjik's own choice,
:data:`PLATFORM_ACCELERATION`: the flippers' angle 1.0 rad/s² (the Gen3's slow joints'
figure), i.e. l_f · 1.0 = 0.3 m/s² for the flipper height (derived like its speed), and
1.0 rad/s² for chassis roll and pitch. They need one as soon as the arm has one: a joint
without an acceleration limit stops dead at its range end, and holding the opening then
asks the arm for a change of speed its acceleration limits forbid (measured on the 10-DOF
platform: the opening 11 mm off the axis once the chassis joints hit their ends at speed;
with the platform's limits its range ends are approached braking, and the opening holds).
No platform joint has an effort figure (∞).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from cjik.exceptions import InvalidInputError, ModelError, UnknownNameError
from cjik.validation import read_only

_GEN3 = tuple(f"joint_{k}" for k in range(1, 8))
#: Kinova's Gen3 URDF (kortex_description/arms/gen3/7dof/urdf/gen3_macro.xacro): effort [N·m]
GEN3_URDF_EFFORT: Mapping[str, float] = {j: (39.0 if k < 4 else 9.0) for k, j in enumerate(_GEN3)}
#: kortex_description/arms/gen3/7dof/config/joint_limits.yaml (ros2_kortex, ros_kortex)
KORTEX_VELOCITY: Mapping[str, float] = {j: 0.8727 for j in _GEN3}
KORTEX_ACCELERATION: Mapping[str, float] = {
    j: (1.0 if k < 4 else 10.0) for k, j in enumerate(_GEN3)
}
#: cjik's choice for the platform's joints in the "ros2_kortex" profile (module docstring):
#: the flippers' angular acceleration [rad/s²] (the flipper height gets l_f times it) and the
#: chassis joints' [rad/s²]
PLATFORM_ACCELERATION: Mapping[str, float] = {
    "flipper_angle": 1.0,
    "chassis_roll": 1.0,
    "chassis_pitch": 1.0,
}
_KORTEX_SOURCE = (
    "Kinovarobotics/ros2_kortex kortex_description/arms/gen3/7dof/config/joint_limits.yaml "
    "(main 1fdbef345954b326627dc3792981e18e2221450b; the same in ros_kortex noetic-devel "
    "6cd75d45f4d00413d73fe2af96f4d0c7d8f234be)"
)


@dataclass(frozen=True)
class Profile:
    """What a named profile says, joint by joint (name → figure): the joints it names get its
    figures, the others keep the model's (the MJCF's speed, no acceleration limit, no effort
    figure).

    Attributes:
        name: the profile's name.
        description: one line on where its figures come from.
        velocity: speed limits [rad/s] by joint name (absent: the MJCF's).
        acceleration: acceleration limits [rad/s²] by joint name (absent: none, ∞).
        effort: effort limits [N·m] by joint name (absent: not known, ∞).
        required: joints a robot must have for the profile to apply.
        flipper_acceleration: the flippers' angular acceleration limit [rad/s²] (the
            flipper height's is l_f times it), or None: none.
    """

    name: str
    description: str
    velocity: Mapping[str, float] = field(default_factory=dict)
    acceleration: Mapping[str, float] = field(default_factory=dict)
    effort: Mapping[str, float] = field(default_factory=dict)
    required: tuple[str, ...] = ()
    flipper_acceleration: float | None = None


#: The named limit profiles (module docstring); the first is the default.
PROFILES: Mapping[str, Profile] = {
    "urdf": Profile(
        "urdf",
        "Kinova's Gen3 URDF speeds as the MJCF stores them; no acceleration limit",
        effort=GEN3_URDF_EFFORT,
    ),
    "ros2_kortex": Profile(
        "ros2_kortex",
        f"Kinova's ROS driver: {_KORTEX_SOURCE}",
        velocity=KORTEX_VELOCITY,
        acceleration={
            **KORTEX_ACCELERATION,
            **{j: a for j, a in PLATFORM_ACCELERATION.items() if j != "flipper_angle"},
        },
        effort=GEN3_URDF_EFFORT,
        required=_GEN3,
        flipper_acceleration=PLATFORM_ACCELERATION["flipper_angle"],
    ),
}
DEFAULT_PROFILE = "urdf"


def limit_profiles() -> tuple[str, ...]:
    """The names of the limit profiles (:data:`PROFILES`), the default first."""
    return tuple(PROFILES)


def check_profile(name: object) -> str:
    """``name`` if it names a profile, else :class:`cjik.UnknownNameError` listing them."""
    if not isinstance(name, str) or name not in PROFILES:
        raise UnknownNameError("limit profile", name, PROFILES)
    return name


def _vector(value: npt.ArrayLike, n: int, name: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"limits: {name} must be numeric: {exc}") from exc
    if array.shape != (n,):
        raise InvalidInputError(f"limits: {name} must have shape ({n},), got {array.shape}")
    if np.any(np.isnan(array)):
        raise InvalidInputError(f"limits: {name} has NaN entries")
    return array


@dataclass(frozen=True, eq=False)
class JointLimits:
    r"""A robot's limits, joint by joint, in its joint (velocity) order; immutable.

    Attributes:
        profile: the profile's name (``"custom"`` for a record built by hand).
        joint_names: the joints, in order (nv,).
        velocity: speed limits v_max > 0 [rad/s, m/s for the flipper height] (nv,).
        acceleration: acceleration limits a_max > 0 [rad/s², m/s²] (nv,); ∞: none.
        lower, upper: joint ranges [rad, m] (nv,); ±∞ for continuous joints.
        effort: effort limits [N·m, N] (nv,); ∞: not known (a record, no step bound).
        source: where the figures come from.

    The step bounds (:class:`cjik.limits.StepBounds`) hold |θ̇| ≤ v_max, q + θ̇T inside
    [lower, upper] and, given the previous step's speed θ̇⁻, |θ̇ − θ̇⁻| ≤ a_max T.

    Raises:
        InvalidInputError: shapes other than (nv,), a speed not finite and > 0, an
            acceleration or effort not > 0 (∞ allowed), a range with lower > upper.
    """

    profile: str
    joint_names: tuple[str, ...]
    velocity: np.ndarray
    acceleration: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        names = tuple(self.joint_names)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise InvalidInputError(f"limits: joint_names must be joint names, got {names!r}")
        if len(set(names)) != len(names):
            raise InvalidInputError(f"limits: joint_names are not distinct: {names!r}")
        object.__setattr__(self, "joint_names", names)
        n = len(names)
        for name in ("velocity", "acceleration", "lower", "upper", "effort"):
            object.__setattr__(self, name, read_only(_vector(getattr(self, name), n, name)))
        if not (np.all(np.isfinite(self.velocity)) and np.all(self.velocity > 0)):
            raise InvalidInputError(
                f"limits: speeds must be finite and > 0, got {self.velocity.tolist()}"
            )
        for name in ("acceleration", "effort"):
            if not np.all(getattr(self, name) > 0):
                raise InvalidInputError(
                    f"limits: {name} limits must be > 0 (inf: none), got "
                    f"{getattr(self, name).tolist()}"
                )
        if np.any(self.lower > self.upper):
            raise InvalidInputError("limits: a joint range has lower > upper")
        if not isinstance(self.profile, str) or not self.profile:
            raise InvalidInputError(f"limits: profile must be a name, got {self.profile!r}")

    @property
    def nv(self) -> int:
        return len(self.joint_names)

    @property
    def bounds_acceleration(self) -> bool:
        """Whether any joint has an acceleration limit (a finite a_max)."""
        return bool(np.any(np.isfinite(self.acceleration)))

    def of(self, joint: str) -> dict[str, float]:
        """One joint's figures: velocity, acceleration, lower, upper, effort."""
        if joint not in self.joint_names:
            raise UnknownNameError("joint", joint, self.joint_names)
        i = self.joint_names.index(joint)
        return {
            "velocity": float(self.velocity[i]),
            "acceleration": float(self.acceleration[i]),
            "lower": float(self.lower[i]),
            "upper": float(self.upper[i]),
            "effort": float(self.effort[i]),
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, JointLimits):
            return NotImplemented
        return (
            self.profile == other.profile
            and self.joint_names == other.joint_names
            and all(
                np.array_equal(getattr(self, f), getattr(other, f))
                for f in ("velocity", "acceleration", "lower", "upper", "effort")
            )
        )

    __hash__ = None  # type: ignore[assignment]  # (arrays: no hash)

    def __repr__(self) -> str:
        def fmt(x: np.ndarray) -> str:
            return "[" + ", ".join("inf" if math.isinf(v) else f"{v:.6g}" for v in x) + "]"

        return (
            f"JointLimits({self.profile!r}, velocity={fmt(self.velocity)}, "
            f"acceleration={fmt(self.acceleration)})"
        )


def profile_limits(
    profile: str,
    joint_names: Sequence[str],
    model_velocity: npt.ArrayLike,
    lower: npt.ArrayLike,
    upper: npt.ArrayLike,
    flipper: tuple[int, float] | None = None,
    robot: str = "the robot",
) -> JointLimits:
    """The record of ``profile`` for a robot whose model gives ``model_velocity`` and the
    ranges; ``flipper`` = (index, l_f) of the flipper height, whose speed stays the model's
    (derived) and whose acceleration is l_f times the profile's ``flipper_acceleration``.

    Raises:
        UnknownNameError: ``profile`` is not one of :func:`limit_profiles`.
        ModelError: the robot lacks a joint the profile needs (``Profile.required``).
    """
    spec = PROFILES[check_profile(profile)]
    names = tuple(joint_names)
    missing = [j for j in spec.required if j not in names]
    if missing:
        raise ModelError(
            f"limit profile {profile!r} needs the joints {', '.join(spec.required)}; "
            f"{robot} has no {', '.join(missing)}"
        )
    velocity = np.array(model_velocity, dtype=float)
    acceleration = np.full(len(names), np.inf)
    effort = np.full(len(names), np.inf)
    fi = None if flipper is None else flipper[0]
    for i, joint in enumerate(names):
        if i == fi:
            if spec.flipper_acceleration is not None:
                acceleration[i] = flipper[1] * spec.flipper_acceleration  # type: ignore[index]
            continue
        if joint in spec.velocity:
            velocity[i] = spec.velocity[joint]
        if joint in spec.acceleration:
            acceleration[i] = spec.acceleration[joint]
        if joint in spec.effort:
            effort[i] = spec.effort[joint]
    return JointLimits(
        profile, names, velocity, acceleration, lower, upper, effort, spec.description
    )


__all__ = [
    "DEFAULT_PROFILE",
    "PLATFORM_ACCELERATION",
    "PROFILES",
    "JointLimits",
    "Profile",
    "check_profile",
    "limit_profiles",
    "profile_limits",
]
