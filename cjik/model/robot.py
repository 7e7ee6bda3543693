"""The robot model: one MJCF file, loaded by Pinocchio (no simulator needed).

The MJCF file is the single source of the kinematics: Pinocchio builds its model
with ``pinocchio.buildModelFromMJCF``; the simulator (:mod:`cjik.sim`) compiles the same
file with MuJoCo, and the tests check that both agree on joint order, every pose and
every Jacobian. Speed limits, flipper parameters and the home posture live in the
MJCF too (``<custom><numeric>`` and ``<keyframe>``), because MJCF joints carry no
speed limits and Pinocchio would otherwise read them as infinite; they are read here
with :mod:`xml.etree.ElementTree` (:mod:`cjik.model.mjcf`), so the robot computer needs
no MuJoCo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.exceptions import ModelError, UnknownNameError
from cjik.model.flippers import Flipper
from cjik.model.limits import DEFAULT_PROFILE, JointLimits, check_profile, profile_limits
from cjik.model.mjcf import MjcfExtras, MjcfGeom, read_extras
from cjik.validation import as_vector, read_only

FLIPPER_JOINT = "flipper_height"
_VELOCITY_LIMIT_PREFIX = "velocity_limit:"


def data_dir(kind: str) -> Path:
    """Folder of the shipped ``robots`` or ``tasks`` files (installed wheel or source tree)."""
    here = Path(__file__).resolve().parents[1]  # the cjik package
    for candidate in (here / "_data" / kind, here.parent / kind):
        if candidate.is_dir():
            return candidate
    raise ModelError(f"cannot find the '{kind}' folder next to the cjik package ({here})")


@dataclass(frozen=True)
class RobotSpec:
    """What cjik needs to know about a shipped robot beyond its MJCF file."""

    file: str
    ee_site: str


ROBOTS: dict[str, RobotSpec] = {
    "rosi_gen3": RobotSpec(file="rosi_gen3.xml", ee_site="end_effector"),
    "rosi_gen3_10dof": RobotSpec(file="rosi_gen3_10dof.xml", ee_site="end_effector"),
}


class Robot:
    """A serial robot described by one MJCF file.

    Attributes:
        name: robot name.
        mjcf_path: the MJCF file both Pinocchio and MuJoCo load.
        model: Pinocchio model (joint order = MuJoCo's).
        keyframes: the MJCF's keyframes, name -> q (nq,).
        joint_names: joint names in velocity order.
        nq, nv: sizes of q and of the joint speeds (equal: 1-DOF joints only).
        q_home: the documented start posture (MJCF keyframe ``home``), (nv,).
        ee_site: MuJoCo site name of the end effector (a Pinocchio frame of the same name).
        limits: the robot's limits (:class:`cjik.model.limits.JointLimits`: speeds,
            accelerations, ranges, efforts) of the limit profile it was loaded with.
        velocity_limits: nominal joint speed limits [rad/s or m/s], (nv,) (``limits.velocity``);
            the flipper height entry is its largest value l_f * alpha_dot_max (at alpha =
            90 deg); :func:`cjik.limits.step_bounds` gives the bounds of a step from a
            configuration.
        acceleration_limits: joint acceleration limits [rad/s², m/s²], (nv,), ∞ where none
            (``limits.acceleration``; the ``"urdf"`` profile has none).
        position_limits: (lower, upper) joint ranges, ±inf for continuous joints.
        flipper: flipper parameters, or None for a robot without the flipper joint.
        flipper_index: velocity index of ``flipper_height`` (None without flippers).

    Args:
        mjcf_path: the MJCF file.
        ee_site: the end effector's site.
        name: the robot's name (default: the file's stem).
        limits: a limit profile's name (:func:`cjik.model.limits.limit_profiles`: ``"urdf"``,
            the default, or ``"ros2_kortex"``) or a :class:`cjik.model.limits.JointLimits` of
            this robot's joints.

    Raises:
        UnknownNameError: an unknown limit profile (the message lists the valid ones).
        ModelError: a file cjik cannot use, a profile the robot's joints do not fit.
    """

    def __init__(
        self,
        mjcf_path: str | Path,
        ee_site: str,
        name: str | None = None,
        limits: str | JointLimits = DEFAULT_PROFILE,
    ) -> None:
        if not isinstance(limits, JointLimits):
            check_profile(limits)
        path = Path(mjcf_path).resolve()
        if not path.is_file():
            raise ModelError(f"MJCF file not found: {path}")
        self.mjcf_path = path
        self.name = name or path.stem
        self._extras: MjcfExtras = read_extras(path)
        try:
            self.model = pin.buildModelFromMJCF(str(path))
        except Exception as exc:  # Pinocchio raises generic errors
            raise ModelError(f"cannot load {path.name}: {exc}") from exc
        self.data = self.model.createData()
        self._check_joints()
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self.nq = self.model.nq
        self.nv = self.model.nv

        if ee_site not in {f.name for f in self.model.frames}:
            raise UnknownNameError("end-effector site", ee_site, self._extras.sites)
        self.ee_site = ee_site
        self.ee_frame_id = self.model.getFrameId(ee_site)

        self.flipper, self.flipper_index = self._read_flipper()
        self.position_limits = (
            read_only(self.model.lowerPositionLimit),
            read_only(self.model.upperPositionLimit),
        )
        self.limits = self._limits(limits)
        self.velocity_limits = self.limits.velocity
        self.acceleration_limits = self.limits.acceleration
        self.model.velocityLimit = np.array(self.velocity_limits)
        self.keyframes: dict[str, np.ndarray] = {
            name: read_only(self._keyframe_q(name, qpos)) for name, qpos in self._extras.keyframes
        }
        self.q_home = self.keyframes.get("home", read_only(self._extras.qpos0(self.joint_names)))

    # -- loading ---------------------------------------------------------------
    def _check_joints(self) -> None:
        if self.model.nq != self.model.nv:
            raise ModelError(
                "cjik supports 1-DOF joints only (hinge, slide); no free or ball joints"
            )
        xml_names = list(self._extras.joints)
        pin_names = list(self.model.names[1:])
        if xml_names != pin_names:
            raise ModelError(f"joint order differs: MJCF {xml_names} vs Pinocchio {pin_names}")

    def _numeric(self, name: str) -> np.ndarray | None:
        value = self._extras.numerics.get(name)
        return None if value is None else np.array(value, dtype=float)

    def _keyframe_q(self, name: str, qpos: tuple[float, ...]) -> np.ndarray:
        """A keyframe's qpos; a short one is completed with the joints' ``ref`` (MuJoCo's rule)."""
        q0 = self._extras.qpos0(self.joint_names)
        if len(qpos) > self.nq:
            raise ModelError(
                f"{self.mjcf_path.name}: keyframe {name!r} has {len(qpos)} qpos values, "
                f"the robot has {self.nq} joints"
            )
        q = np.array(q0, dtype=float)
        q[: len(qpos)] = qpos
        if not np.all(np.isfinite(q)):
            raise ModelError(f"{self.mjcf_path.name}: keyframe {name!r} is not finite")
        return q

    def _read_flipper(self) -> tuple[Flipper | None, int | None]:
        if FLIPPER_JOINT not in self.model.names:
            return None, None
        length = self._numeric("flipper_length")
        alpha_range = self._numeric("flipper_alpha_range")
        speed = self._numeric("flipper_speed_limit")
        if length is None or alpha_range is None or speed is None:
            raise ModelError(
                f"{self.mjcf_path.name}: joint '{FLIPPER_JOINT}' needs <numeric> entries "
                "flipper_length, flipper_alpha_range and flipper_speed_limit"
            )
        flipper = Flipper(
            length=float(length[0]),
            alpha_min=float(alpha_range[0]),
            alpha_max=float(alpha_range[1]),
            speed_limit=float(speed[0]),
        )
        index = self.joint_index(FLIPPER_JOINT)
        lo, hi = flipper.height_range
        jrange = (self.model.lowerPositionLimit[index], self.model.upperPositionLimit[index])
        if not np.allclose(jrange, (lo, hi), atol=1e-9):
            raise ModelError(
                f"{FLIPPER_JOINT} range {jrange} differs from l_f cos(alpha) over the angle range "
                f"({lo:.6g}, {hi:.6g})"
            )
        return flipper, index

    def _read_velocity_limits(self) -> np.ndarray:
        limits = np.full(self.nv, np.inf)
        for i, joint in enumerate(self.joint_names):
            if i == self.flipper_index and self.flipper is not None:
                limits[i] = self.flipper.length * self.flipper.speed_limit
                continue
            value = self._numeric(_VELOCITY_LIMIT_PREFIX + joint)
            if value is None:
                raise ModelError(
                    f"{self.mjcf_path.name}: no speed limit for joint '{joint}' "
                    f'(add <numeric name="{_VELOCITY_LIMIT_PREFIX}{joint}" data="..."/>)'
                )
            limits[i] = float(value[0])
        if not np.all(limits > 0):
            raise ModelError("joint speed limits must be > 0")
        return limits

    def _limits(self, limits: str | JointLimits) -> JointLimits:
        """The record of a profile (by name), or a given record checked against the model."""
        lower, upper = self.position_limits
        if isinstance(limits, JointLimits):
            if limits.joint_names != self.joint_names:
                raise ModelError(
                    f"{self.mjcf_path.name}: the limits are for the joints {limits.joint_names}, "
                    f"the robot has {self.joint_names}"
                )
            if not (np.array_equal(limits.lower, lower) and np.array_equal(limits.upper, upper)):
                raise ModelError(
                    f"{self.mjcf_path.name}: the limits' joint ranges differ from the model's"
                )
            return limits
        flipper = (
            None
            if self.flipper is None or self.flipper_index is None
            else (self.flipper_index, self.flipper.length)
        )
        return profile_limits(
            limits, self.joint_names, self._read_velocity_limits(), lower, upper, flipper,
            robot=self.mjcf_path.name,
        )  # fmt: skip

    # -- names -----------------------------------------------------------------
    def joint_index(self, name: str) -> int:
        """Velocity index of joint ``name``."""
        if name not in self.model.names[1:]:
            raise UnknownNameError("joint", name, self.model.names[1:])
        return self.model.idx_vs[self.model.getJointId(name)]

    @cached_property
    def body_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.model.frames if f.type == pin.FrameType.BODY)

    @property
    def geoms(self) -> tuple[MjcfGeom, ...]:
        """The MJCF's geoms of every body, in body frames (:class:`cjik.model.mjcf.MjcfGeom`;
        read at load time, so a robot built from a temporary file keeps them)."""
        return self._extras.geoms

    @property
    def body_parents(self) -> dict[str, str]:
        """MJCF body name -> its parent body's name ("world" at the top)."""
        return dict(self._extras.body_parents)

    def body_frame_id(self, name: str) -> int:
        """Pinocchio frame id of the body ``name`` (its MJCF body frame)."""
        for i, frame in enumerate(self.model.frames):
            if frame.name == name and frame.type == pin.FrameType.BODY:
                return i
        raise UnknownNameError("body", name, self.body_names)

    # -- kinematics ------------------------------------------------------------
    def check_q(self, q: npt.ArrayLike, name: str = "q") -> np.ndarray:
        """``q`` as a finite (nq,) float array, or InvalidInputError."""
        return as_vector(q, self.nq, name)

    def forward(self, q: npt.ArrayLike, data: pin.Data | None = None) -> pin.Data:
        """Joint placements, joint Jacobians and frame placements at q, in ``data``."""
        return self.update(self.check_q(q), self.data if data is None else data)

    def update(self, q: np.ndarray, data: pin.Data) -> pin.Data:
        """:meth:`forward` for a q already checked (the solvers' per-step path)."""
        pin.computeJointJacobians(self.model, data, q)
        pin.updateFramePlacements(self.model, data)
        return data

    def placements(self, q: np.ndarray, data: pin.Data) -> pin.Data:
        """Joint and frame placements only (no Jacobians) at an already-checked q."""
        pin.framesForwardKinematics(self.model, data, q)
        return data

    def ee_pose(self, q: npt.ArrayLike) -> pin.SE3:
        """End-effector pose in the world (base) frame F_0 (placements only, no Jacobians)."""
        return pin.SE3(self.placements(self.check_q(q), self.data).oMf[self.ee_frame_id])

    def ee_jacobian(self, q: npt.ArrayLike) -> np.ndarray:
        """World-aligned 6 x nv Jacobian of the end effector: [v; omega] (eq. 9).

        v is the velocity of the end-effector point, omega its angular velocity,
        both in world axes (Pinocchio LOCAL_WORLD_ALIGNED; MuJoCo ``mj_jacSite``).
        """
        data = self.forward(q)
        return pin.getFrameJacobian(
            self.model, data, self.ee_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """Uniform sample inside the joint ranges shrunk by ``margin`` (fraction of range).

        Continuous joints are sampled in [-pi, pi].
        """
        lower, upper = (np.array(x) for x in self.position_limits)
        lower = np.where(np.isfinite(lower), lower, -math.pi)
        upper = np.where(np.isfinite(upper), upper, math.pi)
        span = upper - lower
        return rng.uniform(lower + margin * span, upper - margin * span)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nv={self.nv}, ee_site={self.ee_site!r})"


def load_robot(name: str = "rosi_gen3", limits: str | JointLimits = DEFAULT_PROFILE) -> Robot:
    """Load a shipped robot by name (``rosi_gen3``, ``rosi_gen3_10dof``) or an MJCF path,
    with the limit profile ``limits`` (``"urdf"``, the default, or ``"ros2_kortex"``:
    :mod:`cjik.model.limits`; or a :class:`~cjik.model.limits.JointLimits`).

    A path must name an MJCF file whose end-effector site is called ``end_effector``;
    build :class:`Robot` directly for another site name.

    Raises:
        UnknownNameError: an unknown robot or limit profile (the valid names listed).
        ModelError: a file cjik cannot use.
    """
    if not isinstance(limits, JointLimits):
        check_profile(limits)
    if name in ROBOTS:
        spec = ROBOTS[name]
        path = data_dir("robots") / spec.file
        if not path.is_file():
            raise ModelError(f"robot '{name}' is registered but {path} is missing")
        return Robot(path, spec.ee_site, name=name, limits=limits)
    if str(name).endswith(".xml"):
        if not Path(name).is_file():
            raise ModelError(f"MJCF file not found: {name}")
        return Robot(name, "end_effector", limits=limits)
    available = [n for n, s in ROBOTS.items() if (data_dir("robots") / s.file).is_file()]
    raise UnknownNameError("robot", name, available, hint="or give the path of an MJCF file")
