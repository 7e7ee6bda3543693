r"""Hole constraint with a sliding insertion point (DESIGN trap 4; issue: beyond the paper).

The paper's F_r is a material point at a fixed l_a. When the arm also moves along the
link's axis (deeper into the opening or back), the point of the link that sits in
the opening changes: a remote centre of motion that slides. :class:`OpeningConstraint`
takes the inserted link as a segment s(λ) = s_0 + λ u, λ ∈ [0, L], in the body frame,
and the opening's centre o in the world, and at every evaluation uses the point of the
segment closest to o,

.. math::  λ^* = \mathrm{clamp}\big(u^\top(R_a^\top(o - p_a) - s_0),\ 0,\ L\big),\qquad p^* = s_0 + λ^* u,

as F_r's origin (F_r's z axis along the link, pointing back towards s_0). The
constraint rows are the exact Jacobian of the lateral offset c (the lateral velocity
of the material point at o, :meth:`InsertionConstraint.error_jacobian`), so
H V = −k c drives the link's axis onto the opening's centre at any depth. When λ*
reaches an end of the segment the opening has left the link (the next link would have
to take over): the constraint reports it (:meth:`problem`) and the solvers stop the arm
(status INFEASIBLE) rather than hold a point that is no longer in the opening. Only
translational axes ("xy") are meaningful for a sliding point; one body's segment is
supported (the Gen3's forearm and spherical_wrist_1 are collinear, but they are
different bodies with different joint splits).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.constraints.insertion import DEFAULT_BODY, InsertionConstraint, null_space, parse_axes
from cjik.exceptions import ConstraintDefinitionError
from cjik.model.robot import Robot
from cjik.validation import as_vector


def _axis_rotation(u: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is −u (F_r's z points back along the link, as the default F_r)."""
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), -u).matrix()


def default_segment(robot: Robot, body: str) -> tuple[np.ndarray, np.ndarray]:
    """The inserted link's axis in the body frame: from its joint to its child's joint.

    When the body's own joint is a roll joint about that axis (within 1°), the parent
    link lies on the same line (the Gen3's forearm and spherical_wrist_1 are collinear
    about joint_5): points on a roll joint's axis move the same whether they belong to
    the parent or the child, so the segment extends back to the parent's joint.
    """
    model = robot.model
    frame = model.frames[robot.body_frame_id(body)]
    joint = frame.parentJoint
    children = [j for j in range(1, model.njoints) if model.parents[j] == joint]
    if not children:
        raise ConstraintDefinitionError(
            f"body {body!r} has no child link: give segment=(start, end)"
        )
    body_in_joint = frame.placement
    end = np.array((body_in_joint.inverse() * model.jointPlacements[children[0]]).translation)
    start = np.zeros(3)
    axis = _joint_axis(model, joint)
    if axis is not None:
        a = body_in_joint.rotation.T @ axis  # the joint axis in the body frame
        cos = float(a @ end) / float(np.linalg.norm(end))
        if abs(cos) > np.cos(np.radians(1.0)):  # a roll joint: the link lies on its axis
            u = np.sign(cos) * a
            end = float(u @ end) * u
            parent_in_body = (
                body_in_joint.inverse() * model.jointPlacements[joint].inverse()
            ).translation
            start = min(0.0, float(u @ parent_in_body)) * u
    return start, end


def _joint_axis(model: pin.Model, joint: int) -> np.ndarray | None:
    """Unit axis of a revolute joint in its own frame (None for other joint types)."""
    shortname = model.joints[joint].shortname()
    for suffix, axis in (("RX", (1, 0, 0)), ("RY", (0, 1, 0)), ("RZ", (0, 0, 1))):
        if shortname.endswith(suffix):
            return np.array(axis, dtype=float)
    if "RevoluteUnaligned" in shortname:
        return np.array(model.joints[joint].extract().axis)
    return None


class OpeningConstraint(InsertionConstraint):
    """The link must pass through the opening's centre, at whatever depth (sliding F_r).

    Args:
        robot: the robot.
        body: the inserted link.
        centre: the opening's centre in world coordinates [m]; None: F_r's closest point
            at the first engagement (i.e. the opening is where the link is).
        segment: (start, end) of the link's axis in the body frame [m]; default: from the
            body's joint to its child's joint.
        axes: constrained components of F_r ("xy": no lateral motion).
    """

    def __init__(
        self,
        robot: Robot,
        body: str = DEFAULT_BODY,
        centre: npt.ArrayLike | None = None,
        *,
        segment: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
        axes: str | Sequence[str] = "xy",
    ) -> None:
        start, end = default_segment(robot, body) if segment is None else segment
        self.segment_start = as_vector(start, 3, "segment start")
        segment_end = as_vector(end, 3, "segment end")
        span = segment_end - self.segment_start
        self.length = float(np.linalg.norm(span))
        if self.length < 1e-6:
            raise ConstraintDefinitionError("the link segment has zero length")
        self.direction = span / self.length
        if set(parse_axes(axes)) - {"x", "y"}:
            raise ConstraintDefinitionError(
                "a sliding opening constrains lateral axes only: use 'x', 'y' or 'xy'"
            )
        super().__init__(
            robot,
            body,
            self.segment_start + 0.5 * span,
            axes,
            rotation=_axis_rotation(self.direction),
            opening=centre,
        )

    # -- the sliding point -----------------------------------------------------------
    def depth(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> float:
        """λ*: unclamped position of o's projection along the segment [m] (0 at start)."""
        self._check_engaged()
        data = self.robot.forward(q) if data is None else data
        o_body = data.oMf[self.frame_id].actInv(self.opening)
        return float(self.direction @ (o_body - self.segment_start))

    def _slide(self, data: pin.Data) -> None:
        lam = min(max(self.depth(data=data), 0.0), self.length)
        self.point = self.segment_start + lam * self.direction
        self.placement = pin.SE3(self.rotation, self.point)
        self.Ad_ra = self.placement.inverse().action.copy()
        self.Lambda = self.H @ self.Ad_ra

    def engage(self, q: npt.ArrayLike, opening: npt.ArrayLike | None = None) -> None:
        if opening is None and self.opening is None:
            self.point = self.segment_start + 0.5 * self.length * self.direction
            self.placement = pin.SE3(self.rotation, self.point)
        super().engage(q, opening)

    def problem(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> str | None:
        """Why the constraint cannot be held at q (the opening left the segment), or None."""
        lam = self.depth(q, data)
        if lam < 0.0 or lam > self.length:
            beyond = -lam if lam < 0 else lam - self.length
            return (
                f"the opening's centre is {beyond * 1e3:.2f} mm beyond the "
                f"{'start' if lam < 0 else 'end'} of {self.body}'s segment: the next link would "
                "have to take over (not supported)"
            )
        return None

    # -- rows and error at the closest point -------------------------------------------
    def offset(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> np.ndarray:
        data = self.robot.forward(q) if data is None else data
        self._slide(data)
        return super().offset(data=data)

    def jacobian(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> np.ndarray:
        """Exact Jacobian of the lateral offset at the closest point (lateral velocity at o)."""
        data = self.robot.forward(q) if data is None else data
        return self.error_jacobian(data=data)

    def lambda_matrices(self, data: pin.Data) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Λ, Λ^#, Λ^†) at the current closest point (eq. 14-15 generalised)."""
        self._slide(data)
        Lambda = self.H @ self.Ad_ra
        return Lambda, null_space(Lambda), np.linalg.pinv(Lambda)

    def __repr__(self) -> str:
        return (
            f"OpeningConstraint(body={self.body!r}, centre={None if self.opening is None else self.opening.tolist()}, "
            f"length={self.length:.4g})"
        )
