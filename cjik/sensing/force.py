r"""The lateral force on the inserted link at the opening, from the observer's residual.

A force f [N] at a material point of the link, with J_p the (3 × nv) translational
Jacobian of that point in world axes, is the joint torque τ_ext = J_pᵀ f; the measured
joints see its rows S, r ≈ J_{p,S}ᵀ f (J_{p,S}: the columns of J_p of the measured
joints). In the plate's frame (columns u, v in its plane, n its normal), f = P a with
P = [u v n] and a = (f_u, f_v, f_n), so

.. math::  r \approx A\,a,\qquad A = J_{p,S}^\top P\quad(m \times 3),\qquad
           a = A^{\dagger_\lambda} r

a least-squares fit (m = 7 equations) through a damped pseudo-inverse
(:func:`cjik.linalg.damped_least_squares`: exact where σ_min(A) ≥ ``threshold``, damped
below it, so the estimate stays bounded where the measured joints barely move the point).
The *lateral* force — what the rim does to the link — is (f_u, f_v): its magnitude and
its direction in the plate's frame. f_n is the *axial* part: friction as the link slides
through the opening (MuJoCo's default friction is μ = 1, and the measured axial part is
as large as the lateral one), or a contact normal out of the plane when the link touches
the rim's edge tilted. ``axial=False`` drops it (P = [u v], two unknowns): that fit is
only right when f_n = 0 — with friction the axial force leaks into the lateral
estimate, because the columns of A are not orthogonal (measured on the shipped scene:
a 25° error of direction at the first contact against 2° with f_n estimated).

A [m] is a lever arm: σ_min(A) is the smallest motion of the point along one of the
fitted axes per radian of the measured joints. The fit's residual ‖r − A a‖ [N·m] is
what no force at that point explains (a contact elsewhere on the arm, model error, noise).

The point. A link of circular section touched on its surface is pushed along the
surface normal, which passes through the axis: a lateral force may be taken at the
point where the axis crosses the plate (:func:`plane_point`). An axial (friction)
force acts at the surface, ρ from the axis towards the rim, and has a moment ρ f_n
about the axis point; with the link's radius ``radius`` = ρ the fit puts the point
there, ρ from the axis opposite to the lateral force (the rim is on the side it pushes
from), found by a fixed-point iteration from the axis point (3 passes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.exceptions import InvalidInputError
from cjik.linalg import damped_least_squares
from cjik.model.robot import Robot
from cjik.sensing.joints import measured_joints
from cjik.validation import as_direction, as_positive, as_vector


def _unit(value: npt.ArrayLike, name: str) -> np.ndarray:
    return as_direction(value, name, tol=1e-9)  # (a sensed direction: a coarser zero)


def plate_frame(normal: npt.ArrayLike, u: npt.ArrayLike | None = None) -> np.ndarray:
    """The plate's axes (3 × 3, columns u, v, n; world axes).

    n: the plate's normal; u: ``u`` projected on the plate, by default world x (world y
    when n is nearly along x) — the rule of :func:`cjik.sim.scene.plate_axes`, so the
    directions match the simulated plate's frame; v = n × u.

    Raises:
        InvalidInputError: a zero or non-finite vector; ``u`` along n.
    """
    n = _unit(normal, "plate normal")
    guesses = (
        [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])]
        if u is None
        else [_unit(u, "plate axis u")]
    )
    for guess in guesses:
        axis = guess - (guess @ n) * n
        if np.linalg.norm(axis) > 0.3:
            axis /= np.linalg.norm(axis)
            return np.column_stack([axis, np.cross(n, axis), n])
    raise InvalidInputError("plate axis u is (nearly) along the plate's normal")


def plane_point(
    robot: Robot,
    q: npt.ArrayLike,
    body: str,
    centre: npt.ArrayLike,
    normal: npt.ArrayLike,
    axis: npt.ArrayLike = (0.0, 0.0, 1.0),
) -> np.ndarray:
    """The point (body frame [m]) where the body's ``axis`` line (through its origin, body
    axes) crosses the plane through ``centre`` with normal ``normal`` (world): the link's
    material point that sits in the opening at q.

    Raises:
        InvalidInputError: the axis is (nearly) parallel to the plane, or bad inputs.
        UnknownNameError: ``body`` is not a body of the robot.
    """
    q = robot.check_q(q)
    c = as_vector(centre, 3, "plate centre")
    n = _unit(normal, "plate normal")
    a = _unit(axis, "link axis")
    data = robot.placements(q, robot.model.createData())
    pose = data.oMf[robot.body_frame_id(body)]
    direction = np.asarray(pose.rotation) @ a
    along = float(n @ direction)
    if abs(along) < 1e-6:
        raise InvalidInputError(f"the axis of {body!r} is parallel to the plate: no crossing")
    s = float(n @ (c - np.asarray(pose.translation))) / along
    return s * a


@dataclass(frozen=True)
class LateralForce:
    """The estimated force on the link at the opening.

    Attributes:
        force: the lateral force in world axes, in the plate's plane (3,) [N].
        components: (f_u, f_v) in the plate's axes (2,) [N].
        magnitude: |(f_u, f_v)| [N].
        direction: its angle in the plate's plane from u towards v [rad].
        axial: f_n, the force along the plate's normal [N] (0 with ``axial=False``).
        fit_error: ‖r − A a‖, the residual no force at the point explains [N·m].
        sigma_min: σ_min(A) [m]; damping: λ of the damped least squares [m] (0: exact).
        point: where the force was taken, world coordinates [m].
    """

    force: np.ndarray
    components: np.ndarray
    magnitude: float
    direction: float
    axial: float
    fit_error: float
    sigma_min: float
    damping: float
    point: np.ndarray


class LateralForceEstimator:
    """f = (J_{p,S}ᵀ P)^† r: the force on a link at the opening (module docstring).

    Args:
        robot: the robot model.
        body: the inserted body (its MJCF name).
        point: the material point on the link's axis in the body's frame [m]
            (:func:`plane_point` gives the one in the opening).
        normal: the plate's normal (world axes).
        joints: the measured joints (the residual's entries), by name or velocity index
            (default: the arm's ``joint_1`` … ``joint_7``).
        u: the plate's first in-plane axis (default: :func:`plate_frame`'s).
        axial: fit the force along the normal too (three unknowns, default) or not (two).
        radius: the link's radius at the opening [m]: the force is taken on its surface
            (0: on the axis).
        axis: the link's axis in the body's frame (for ``radius``).
        threshold: σ_min(A) [m] below which the fit is damped (default 1 cm of lever).
        max_damping: λ at σ_min = 0 [m].
    """

    def __init__(
        self,
        robot: Robot,
        body: str,
        point: npt.ArrayLike,
        normal: npt.ArrayLike,
        joints: Sequence[str | int] | None = None,
        *,
        u: npt.ArrayLike | None = None,
        axial: bool = True,
        radius: float = 0.0,
        axis: npt.ArrayLike = (0.0, 0.0, 1.0),
        threshold: float = 0.01,
        max_damping: float = 0.01,
    ) -> None:
        self.robot = robot
        self.body = body
        self.frame_id = robot.body_frame_id(body)
        self.point = as_vector(point, 3, "point")
        self.axes = plate_frame(normal, u)
        self.joints, self.index = measured_joints(robot, joints)
        self.axial = bool(axial)
        self.radius = as_positive(radius, "radius", allow_zero=True)
        self.axis = _unit(axis, "link axis")
        self.threshold = as_positive(threshold, "threshold")
        self.max_damping = as_positive(max_damping, "max_damping", allow_zero=True)
        self._data = robot.model.createData()

    def _pose(self, q: np.ndarray) -> pin.SE3:
        data = self.robot.update(q, self._data)
        return data.oMf[self.frame_id]

    def jacobian(self, q: npt.ArrayLike, point: npt.ArrayLike | None = None) -> np.ndarray:
        """J_p (3 × nv): the world velocity of the material point per joint speed."""
        q = self.robot.check_q(q)
        p = self.point if point is None else as_vector(point, 3, "point")
        return self._jacobian(self._pose(q), p)

    def _jacobian(self, pose: pin.SE3, p: np.ndarray) -> np.ndarray:
        """J_p from the joint Jacobians of the last :meth:`_pose` (``pose``: the body's)."""
        J = pin.getFrameJacobian(
            self.robot.model, self._data, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        arm = np.asarray(pose.rotation) @ p  # origin → point, world axes
        return J[:3] - pin.skew(arm) @ J[3:]  # v_p = v_o + ω × arm = v_o − [arm]× ω

    def world_point(self, q: npt.ArrayLike, point: npt.ArrayLike | None = None) -> np.ndarray:
        """The material point in world coordinates [m]."""
        q = self.robot.check_q(q)
        p = self.point if point is None else as_vector(point, 3, "point")
        pose = self.robot.placements(q, self._data).oMf[self.frame_id]
        return np.asarray(pose.translation) + np.asarray(pose.rotation) @ p

    def estimate(
        self, q: npt.ArrayLike, residual: npt.ArrayLike, point: npt.ArrayLike | None = None
    ) -> LateralForce:
        """The force from the residual r (one entry per measured joint [N·m]) at q;
        ``point`` replaces the axis point for this call (a sliding insertion point).

        Raises:
            InvalidInputError: non-finite or wrongly shaped q, r or point.
        """
        q = self.robot.check_q(q)
        r = as_vector(residual, len(self.joints), "residual")
        base = self.point if point is None else as_vector(point, 3, "point")
        P = self.axes if self.axial else self.axes[:, :2]
        p = base
        pose = self._pose(q)
        R = np.asarray(pose.rotation)
        passes = 3 if self.radius > 0 else 1
        for k in range(passes):
            A = self._jacobian(pose, p)[:, self.index].T @ P  # (m, 3) or (m, 2)
            fit = damped_least_squares(A, r, self.threshold, self.max_damping)
            if k == passes - 1:
                break
            across = R.T @ (self.axes[:, :2] @ fit.x[:2])  # the lateral force, body axes
            across -= (across @ self.axis) * self.axis  # perpendicular to the link's axis
            norm = float(np.linalg.norm(across))
            if norm == 0.0:
                break
            p = base - self.radius * across / norm  # on the surface, on the rim's side
        a = fit.x
        return LateralForce(
            force=self.axes[:, :2] @ a[:2],
            components=a[:2].copy(),
            magnitude=float(np.linalg.norm(a[:2])),
            direction=math.atan2(float(a[1]), float(a[0])),
            axial=float(a[2]) if self.axial else 0.0,
            fit_error=float(np.linalg.norm(r - A @ a)),
            sigma_min=fit.sigma_min,
            damping=fit.damping,
            point=np.asarray(pose.translation) + R @ p,
        )
