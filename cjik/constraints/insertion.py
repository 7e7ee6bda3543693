r"""The insertion constraint H V_0r^B = 0 on a point of the kinematic chain (paper §3).

Notation (paper, Murray-Li-Sastry; twists are [v; ω], linear first, as in Pinocchio):

- F_a: frame of the body that carries the insertion point (the frame of the joint
  just before it); F_r: the insertion frame, fixed on that body at ``point`` with
  rotation ``rotation``; F_r's z axis is the link axis through the opening.
- V_0r^B = Ad_{g_ra} V_0a^B = Ad_{g_ra} J_0a^B(θ_1a) θ̇_1a                     (eq. 6-8)
- constraint H V_0r^B = 0, H ∈ R^{r×6}; for a hole H selects v_x, v_y        (eq. 10, 13)
- Λ = H Ad_{g_ra} (eq. 14 for p = [0 0 -l_a], no rotation) and a basis Λ^# of
  its null space (eq. 15), so V_0a^B = Λ^# v̄ satisfies the constraint for any v̄.
- A(q) = Λ J_0a^B(q) ∈ R^{r×nv}: the constraint Jacobian in joint space; its
  columns for the joints after the point (θ_bn) are zero.

Position level (DESIGN trap 3): the opening's centre o is fixed in the world when the
constraint is engaged. The error is c = H e with
e = [R_rᵀ (p_r − o); log(R_refᵀ R_r)] (translation in F_r's axes; rotation from the
orientation F_r had when engaged), so for H = eq. 13, c is the lateral offset of o
from the link axis. Its exact Jacobian is the lateral velocity of the material point
that sits at o right now (DESIGN trap 4): ċ = H [[I, [d]×], [0, J_log3]] V_0r^B with
d = R_rᵀ (p_r − o); it equals A only while p_r = o.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.exceptions import ConstraintDefinitionError, InvalidInputError
from cjik.model.robot import Robot
from cjik.validation import as_matrix, as_vector, read_only

AXIS_INDEX = {"x": 0, "y": 1, "z": 2, "rx": 3, "ry": 4, "rz": 5}
DEFAULT_BODY = "spherical_wrist_1_link"
DEFAULT_LA = 0.05  # [m] insertion point half-way along spherical_wrist_1_link (0.106 m long)


#: how an ``axes`` argument may be written (the end of an unknown-axis message)
AXES_FORMS = 'a list such as ["x", "y", "rx"], or a string: "x,y,rx", "x y rx" or "xyrx"'


def _axis_tokens(text: str, whole: str) -> list[str]:
    """``"xyrxry"`` as ``["x", "y", "rx", "ry"]``: greedily, an ``r`` before x, y or z
    starts a rotation axis. Raises for a character that starts no axis."""
    names: list[str] = []
    i = 0
    while i < len(text):
        token = text[i : i + 2] if text[i] == "r" else text[i]
        if token not in AXIS_INDEX:
            raise ConstraintDefinitionError(
                f"unknown constraint axis {token!r} in {whole!r}; valid axes: "
                f"{', '.join(AXIS_INDEX)} ({AXES_FORMS})"
            )
        names.append(token)
        i += len(token)
    return names


def parse_axes(axes: str | Sequence[str]) -> tuple[str, ...]:
    """Axis names (of ``x``, ``y``, ``z``, ``rx``, ``ry``, ``rz``) from a sequence of names
    such as ``("x", "y", "rx", "ry")``, a string of names separated by commas or spaces
    (``"x,y,rx,ry"``, ``"x y"``), or a string of names written together (``"xy"``,
    ``"xyrxry"``; an ``r`` before x, y or z is a rotation axis).

    Raises:
        ConstraintDefinitionError: no axis, an unknown or a repeated one, or ``axes``
            neither a string nor a sequence of strings.
    """
    if isinstance(axes, str):
        names = tuple(
            n for part in axes.replace(",", " ").split() for n in _axis_tokens(part, axes)
        )
    elif isinstance(axes, Sequence) or (isinstance(axes, np.ndarray) and axes.ndim == 1):
        names = tuple(axes)
        for n in names:
            if not isinstance(n, str) or n not in AXIS_INDEX:
                raise ConstraintDefinitionError(
                    f"unknown constraint axis {n!r}; valid axes: {', '.join(AXIS_INDEX)} "
                    f"({AXES_FORMS})"
                )
    else:
        raise ConstraintDefinitionError(
            f"axes must be a string or a sequence of axis names, got {type(axes).__name__}"
        )
    if not names:
        raise ConstraintDefinitionError("the constraint needs at least one axis (H is empty)")
    if len(set(names)) != len(names):
        raise ConstraintDefinitionError(f"repeated constraint axes in {', '.join(names)}")
    return names


def selection_matrix(axes: str | Sequence[str]) -> np.ndarray:
    """H ∈ R^{r×6} selecting twist components of F_r ([v; ω]); "xy" gives eq. 13."""
    names = parse_axes(axes)
    H = np.zeros((len(names), 6))
    for row, n in enumerate(names):
        H[row, AXIS_INDEX[n]] = 1.0
    return H


def null_space(matrix: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Orthonormal basis (columns) of the null space of ``matrix``, from its SVD."""
    _, s, vt = np.linalg.svd(matrix)
    rank = int(np.sum(s > rtol * max(1.0, s[0] if s.size else 0.0)))
    return vt[rank:].T.copy()


class InsertionConstraint:
    """No motion of the insertion frame F_r along the axes selected by H.

    Args:
        robot: the robot.
        body: name of the body that carries the insertion point (the inserted link).
        point: F_r's origin in that body's frame [m]; default (0, 0, -l_a), l_a = 0.05.
        axes: constrained twist components of F_r: "xy" (the paper's hole, eq. 13), or
            others of "x", "y", "z", "rx", "ry", "rz" (r ≤ 6) as a sequence of names or
            a string (``"x,y,rx,ry"``, ``"x y"``, ``"xyrxry"``: :func:`parse_axes`).
        H: an explicit r×6 selection instead of ``axes`` (must have full row rank).
        rotation: F_r's orientation in the body frame (3×3); identity by default.
        opening: the opening's centre o in world coordinates [m]; when None it is set
            to F_r's position the first time the constraint is engaged.
    """

    def __init__(
        self,
        robot: Robot,
        body: str = DEFAULT_BODY,
        point: npt.ArrayLike = (0.0, 0.0, -DEFAULT_LA),
        axes: str | Sequence[str] = "xy",
        *,
        H: npt.ArrayLike | None = None,
        rotation: npt.ArrayLike | None = None,
        opening: npt.ArrayLike | None = None,
    ) -> None:
        self.robot = robot
        self.body = body
        self.frame_id = robot.body_frame_id(body)
        self.point = as_vector(point, 3, "insertion point")
        R = np.eye(3) if rotation is None else as_matrix(rotation, (3, 3), "rotation")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ConstraintDefinitionError("rotation must be a proper rotation matrix")
        self.rotation = R

        if H is None:
            self.axes: tuple[str, ...] | None = parse_axes(axes)
            self.H = selection_matrix(self.axes)
        else:
            self.axes = None
            self.H = as_matrix(H, (None, 6), "H")
            if self.H.shape[0] == 0:
                raise ConstraintDefinitionError("H is empty: the constraint needs r >= 1 rows")
        self.r = self.H.shape[0]
        self._has_rotation_rows = bool(np.any(self.H[:, 3:] != 0.0))  # read every engaged check
        if self.r > 6 or np.linalg.matrix_rank(self.H, tol=1e-9) < self.r:
            raise ConstraintDefinitionError(
                f"H ({self.r}×6) must have full row rank r ≤ 6, "
                f"got rank {np.linalg.matrix_rank(self.H, tol=1e-9)}"
            )

        # g_ar: F_r in F_a; Ad_{g_ra} maps V_0a^B to V_0r^B (eq. 6).
        self.placement = pin.SE3(R, self.point)
        self.Ad_ra = self.placement.inverse().action.copy()
        self.Lambda = self.H @ self.Ad_ra  # eq. 14
        self.Lambda_null, self.closed_form = self._null_basis()
        self.Lambda_pinv = np.linalg.pinv(self.Lambda)

        joint_id = robot.model.frames[self.frame_id].parentJoint
        if joint_id == 0:
            raise ConstraintDefinitionError(
                f"body {body!r} is fixed to the world: no joint moves it"
            )
        support = [j for j in robot.model.supports[joint_id] if j != 0]
        before = sorted(
            int(robot.model.idx_vs[j]) + k for j in support for k in range(robot.model.nvs[j])
        )
        self.joints_before = np.array(before, dtype=int)  # θ_1a
        self.joints_after = np.array(
            [i for i in range(robot.nv) if i not in before], dtype=int
        )  # θ_bn
        self.m = len(before)

        self.opening: np.ndarray | None = None
        self.reference_rotation: np.ndarray | None = None
        #: counts changes of the opening and the reference rotation (engage, reset): a
        #: solver's compiled kernel re-reads them when it changes. Both arrays are read-only,
        #: so they change only by being replaced.
        self.version = 0
        self._given_opening = (
            None if opening is None else read_only(as_vector(opening, 3, "opening"))
        )
        if self._given_opening is not None:
            self.opening = self._given_opening

    # -- constant algebra --------------------------------------------------------
    def _null_basis(self) -> tuple[np.ndarray, bool]:
        """Λ^#: eq. 15 where it applies (H = eq. 13, no rotation, p = [0 0 -l_a]), else SVD."""
        px, py, pz = self.point
        if (
            self.axes == ("x", "y")
            and np.allclose(self.rotation, np.eye(3))
            and px == 0.0
            and py == 0.0
            and abs(pz) > 1e-9  # (1/l_a of eq. 15: a point on F_a itself takes the SVD)
        ):
            la = -pz
            basis = np.zeros((6, 4))
            basis[0, 0], basis[4, 0] = 1.0, 1.0 / la
            basis[1, 1], basis[3, 1] = 1.0, -1.0 / la
            basis[2, 2] = 1.0
            basis[5, 3] = 1.0
            return basis, True
        return null_space(self.Lambda), False

    def lambda_matrices(self, data: pin.Data) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Λ, Λ^#, Λ^†) at the current state: constant for a material point (eq. 14-15)."""
        return self.Lambda, self.Lambda_null, self.Lambda_pinv

    def problem(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> str | None:
        """Why the constraint cannot be held at q, or None (a material point always can)."""
        return None

    @property
    def l_a(self) -> float:
        """Distance of F_r from F_a along the link [m] (|p_ra| of eq. 14)."""
        return float(np.linalg.norm(self.point))

    @property
    def joint_names_before(self) -> tuple[str, ...]:
        return tuple(self.robot.joint_names[i] for i in self.joints_before)

    # -- kinematics at q ------------------------------------------------------------
    def pose(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> pin.SE3:
        """World pose of F_r (from ``data`` already updated, or computed at q)."""
        data = self.robot.forward(q) if data is None else data
        return data.oMf[self.frame_id] * self.placement

    def body_jacobian(
        self, q: npt.ArrayLike | None = None, data: pin.Data | None = None
    ) -> np.ndarray:
        """J_0a^B(q): body Jacobian of F_a, 6×nv (columns after the point are zero), eq. 7."""
        data = self.robot.forward(q) if data is None else data
        return pin.getFrameJacobian(self.robot.model, data, self.frame_id, pin.ReferenceFrame.LOCAL)

    def jacobian(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> np.ndarray:
        """A(q) = H Ad_{g_ra} J_0a^B(q) ∈ R^{r×nv}: H V_0r^B = A θ̇ (eq. 11)."""
        return self.Lambda @ self.body_jacobian(q, data)

    def velocity(self, q: npt.ArrayLike, qdot: npt.ArrayLike) -> np.ndarray:
        """Achieved constraint velocity H V_0r^B for joint speeds θ̇ (r,)."""
        qdot = as_vector(qdot, self.robot.nv, "qdot")
        return self.jacobian(q) @ qdot

    # -- position level (drift) -------------------------------------------------------
    @property
    def engaged(self) -> bool:
        return self.opening is not None and (
            self.reference_rotation is not None or not self._has_rotation_rows
        )

    def engage(self, q: npt.ArrayLike, opening: npt.ArrayLike | None = None) -> None:
        """Fix the opening's centre (given, or F_r's position at q) and F_r's reference rotation."""
        oMr = self.pose(q)
        if opening is not None:
            self.opening = read_only(as_vector(opening, 3, "opening"))
        elif self.opening is None:
            self.opening = read_only(oMr.translation)
        self.reference_rotation = read_only(oMr.rotation)
        self.version += 1

    def move_opening(self, opening: npt.ArrayLike) -> None:
        """Move the engaged opening's centre o to ``opening`` (world [m]), keeping the
        reference rotation: the discrete-time form then brings the link axis to it (a
        contact reaction backing off, a re-registration). Move it in small steps: the
        solver removes c in about 1/k."""
        self._check_engaged()
        self.opening = read_only(as_vector(opening, 3, "opening"))
        self.version += 1

    def reset(self) -> None:
        """Forget the engagement (the opening returns to the one given at construction)."""
        self.opening = self._given_opening
        self.reference_rotation = None
        self.version += 1

    def _check_engaged(self) -> None:
        if not self.engaged:
            raise InvalidInputError(
                "the insertion constraint is not engaged: call engage(q) or give opening="
            )

    def offset(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> np.ndarray:
        """e = [R_rᵀ (p_r − o); log(R_refᵀ R_r)] ∈ R^6: F_r's offset from the opening."""
        self._check_engaged()
        oMr = self.pose(q, data)
        d = oMr.rotation.T @ (oMr.translation - self.opening)
        if self.reference_rotation is None:
            rot = np.zeros(3)
        else:
            rot = pin.log3(self.reference_rotation.T @ oMr.rotation)
        return np.concatenate([d, rot])

    def error(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> np.ndarray:
        """c = H e (r,): for "xy", the lateral offset of o from the link axis in F_r [m]."""
        return self.H @ self.offset(q, data)

    def error_jacobian(
        self, q: npt.ArrayLike | None = None, data: pin.Data | None = None
    ) -> np.ndarray:
        """Exact ∂c/∂q (r×nv): H [[I, [d]×], [0, J_log3]] Ad_{g_ra} J_0a^B (see module doc)."""
        data = self.robot.forward(q) if data is None else data
        e = self.offset(data=data)
        E = np.eye(6)
        E[:3, 3:] = pin.skew(e[:3])
        E[3:, 3:] = pin.Jlog3(pin.exp3(e[3:]))
        return self.H @ E @ self.Ad_ra @ self.body_jacobian(data=data)

    def axis_distance(self, q: npt.ArrayLike | None = None, data: pin.Data | None = None) -> float:
        """Distance of the opening's centre from the link axis (F_r's z axis) [m]."""
        return float(np.linalg.norm(self.offset(q, data)[:2]))

    def __repr__(self) -> str:
        axes = (
            "".join(self.axes) if self.axes and all(len(a) == 1 for a in self.axes) else self.axes
        )
        return (
            f"InsertionConstraint(body={self.body!r}, point={self.point.tolist()}, "
            f"axes={axes if axes is not None else 'custom H'}, r={self.r}, m={self.m})"
        )
