r"""The true clearance: the arm's smallest distance from the opening's rim, from the model.

The insertion constraint holds a *point* (the opening's centre o on the link axis); this
module measures what the point stands for, the gap between the arm's surface and the
metal around the hole, with the controller's own robot model (Pinocchio, no simulator),
cheaply enough to run every control step.

**The plate.** In the plate's frame (centre o, axes (u, v, n) as columns of A, n the
plate's normal: the link axis when the constraint was engaged, :func:`plate_axes`), a
point is x' = Aᵀ (x − o) = (p, z), p ∈ R² in the plate's plane. The plate has thickness
t = 2h and a regular N-gon hole of inradius r whose side i has the outward normal
n_i = (cos φ_i, sin φ_i), φ_i = 2πi / N (:mod:`cjik.sim.scene` builds the same hole from
boxes). The metal is

.. math::  P = \{ |z| \le h \} \times \{ p : \max_i n_i^\top p \ge r \}
             = \bigcup_i P_i,\qquad P_i = \{ |z| \le h,\ n_i^\top p \ge r \}:

the rim is the polygon's sides extruded over the thickness, with the plate's faces
beyond them. The plate is taken as unbounded in its plane (its 0.2 m half size is far
from the hole: outside it the model's clearance is smaller than the truth, never larger).
The conveyor's rails and rollers are not part of it.

**The arm.** Each colliding capsule of the chosen bodies (MJCF geoms, read from the same
file as the kinematics: :attr:`cjik.Robot.geoms`) is a segment x(λ) = a + λ (b − a),
λ ∈ [0, 1], and a radius ρ. A cylinder is taken as the capsule around it (conservative
at its flat ends), a sphere as a capsule of zero length.

**Distance of a capsule.** Each P_i is convex and a product of two sets, so the squared
distance of a point from it separates:

.. math::  d(x, P_i)^2 = g_i(λ) = \max(|z(λ)| - h, 0)^2 + \max(r - s_i(λ), 0)^2,
           \qquad s_i(λ) = n_i^\top p(λ) = c_i + λ e_i,

a convex piecewise quadratic in λ, C¹ (both terms are squares of ramps), with
(z_0, ż) = (z(0), z(1) − z(0)); and d(x, P) = min_i d(x, P_i). Its minimum over [0, 1]
is at an end, at a crossing of the slab's faces z(λ) = ±h, or where a piece with both
terms active is stationary,

.. math::  λ_± = \frac{(r - c_i)\, e_i - (z_0 \mp h)\, ż}{ż^2 + e_i^2}

(the projections of the rim's corners (r, ±h) on the segment in the (s_i, z) plane); a
break s_i = r alone is never needed (g_i is C¹ there, and inside the slab g_i vanishes
at a crossing or an end if anywhere). Evaluating g_i at those six candidates, clipped
to [0, 1], gives the exact minimum without iteration; the capsule's clearance is

.. math::  δ = \min_i \min_λ \sqrt{g_i(λ)} - ρ,

negative when the surface enters the metal by |δ| < ρ. When the axis itself enters the
metal (g_i = 0 somewhere) the clearance is −ρ − D with D the axis's depth,
max_λ max_i min(h − |z(λ)|, s_i(λ) − r) (concave in λ: exact at its breaks; near a
polygon corner it is a lower bound of the depth).

Analytic checks (tests/test_clearance.py): the link straight through the centre has
δ = r − ρ; tilted by β about the centre, towards a side, the cylinder crosses the plate
within ρ / cos β + h tan β of the centre, and δ = (r − ρ / cos β − h tan β) cos β
= r cos β − h sin β − ρ (the distance from the rim's corner (r, h) to the tilted axis).

**Gradient.** At the closest pair (x on a capsule's axis, y on the rim) the clearance
changes with x only (the envelope theorem): ∂δ/∂q = wᵀ J_p(x), w = (x − y)/|x − y|,
J_p(x) the point Jacobian of the link's point at x (:meth:`Clearance.gradient`).

Cost: one Pinocchio placement pass and about 50 small NumPy operations on (6, K, N)
arrays, with no allocation that grows with a run. On the shipped robot (K = 4 capsules ×
N = 12 sides) :meth:`Clearance.distance` took 60–85 µs (median) on a shared 2-core AMD
EPYC VM where one NumPy ufunc call costs 0.95 µs, about 70 such calls
(``python -m cjik.constraints.clearance`` prints it).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError, ModelError, UnknownNameError
from cjik.model.robot import Robot
from cjik.validation import as_vector

#: MJCF geom types the clearance models (a cylinder as the capsule around it)
CAPSULE_KINDS = ("capsule", "cylinder", "sphere")
_TINY = 1e-12  # [m] a segment component below this is taken as zero (a candidate then clips)


@dataclass(frozen=True)
class OpeningGeometry:
    """The opening as the clearance sees it: a regular ``sides``-gon hole of inradius
    ``inradius`` [m] through a plate of ``thickness`` [m] (side i's outward normal at
    angle 2πi / sides from the plate's u axis, as :mod:`cjik.sim.scene` builds it).

    The task file's ``[scene]`` table gives it (``hole_sides``, ``opening_radius``,
    ``plate_thickness``: :attr:`cjik.ConveyorSpec.opening`), so the scene and the
    controller share one description.
    """

    sides: int = 12
    inradius: float = 0.075
    thickness: float = 0.008

    def __post_init__(self) -> None:
        sides = self.sides
        if isinstance(sides, bool) or not isinstance(sides, (int, np.integer)) or sides < 3:
            raise InvalidInputError(f"opening sides must be an int >= 3, got {sides!r}")
        for name in ("inradius", "thickness"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise InvalidInputError(f"opening {name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise InvalidInputError(f"opening {name} must be > 0 and finite, got {value!r}")

    @property
    def normals(self) -> np.ndarray:
        """Outward unit normals n_i of the sides in the plate's (u, v) plane, (sides, 2)."""
        phi = 2.0 * math.pi * np.arange(self.sides) / self.sides
        return np.column_stack([np.cos(phi), np.sin(phi)])


def plate_axes(link_axis: npt.ArrayLike) -> np.ndarray:
    """Plate frame (columns u, v, n): n the link axis, u world x projected on the plate.

    Falls back to world y when the link axis is (nearly) world x. The scene places its
    plate with this frame (:func:`cjik.sim.scene.build_scene`), the controller its model
    of the plate (:meth:`Clearance.place`).
    """
    axis = as_vector(link_axis, 3, "link axis")
    norm = float(np.linalg.norm(axis))
    if norm < 1e-12:
        raise InvalidInputError("the link axis is zero: no plate frame")
    n = axis / norm
    for guess in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        u = guess - (guess @ n) * n
        if np.linalg.norm(u) > 0.3:
            u /= np.linalg.norm(u)
            return np.column_stack([u, np.cross(n, u), n])
    raise ModelError("cannot build the plate frame")  # unreachable for a unit n


@dataclass(frozen=True)
class Capsule:
    """A capsule of the arm: the segment start → end in ``body``'s frame [m], radius [m]."""

    name: str
    body: str
    radius: float
    start: np.ndarray
    end: np.ndarray


def default_bodies(robot: Robot, body: str) -> tuple[str, ...]:
    """The bodies that can touch the rim around the inserted ``body``: its parent (the
    link that comes down to the plate when the inserted one tilts), itself and every body
    below it (the links beyond the plate), in MJCF order."""
    parents = robot.body_parents
    if body not in parents:
        raise UnknownNameError("body", body, parents)
    below = {body}
    for name in parents:  # MJCF order: a parent comes before its children
        if parents[name] in below:
            below.add(name)
    chosen = {body, parents[body], *below}
    return tuple(name for name in parents if name in chosen)


def arm_capsules(robot: Robot, bodies: tuple[str, ...] | list[str]) -> tuple[Capsule, ...]:
    """The colliding geoms of ``bodies`` as capsules (module docstring).

    Raises:
        UnknownNameError: a body that is not in the MJCF.
        ModelError: a colliding geom of another type (box, mesh...), a geom whose pose
            cjik cannot read, or no colliding geom at all.
    """
    parents = robot.body_parents
    for name in bodies:
        if name not in parents:
            raise UnknownNameError("body", name, parents)
    capsules: list[Capsule] = []
    for geom in robot.geoms:
        if geom.body not in bodies or not geom.colliding:
            continue
        label = geom.name or f"{geom.body}[{len(capsules)}]"
        if geom.kind not in CAPSULE_KINDS:
            raise ModelError(
                f"geom {label!r} of body {geom.body!r} is a {geom.kind}: the clearance models "
                f"{', '.join(CAPSULE_KINDS)} geoms (leave the body out of the clearance's bodies)"
            )
        if geom.problem:
            raise ModelError(geom.problem)
        if not math.isfinite(geom.radius) or geom.radius < 0:
            raise ModelError(f"geom {label!r} has radius {geom.radius!r}")
        capsules.append(
            Capsule(label, geom.body, float(geom.radius), np.array(geom.start), np.array(geom.end))
        )
    if not capsules:
        raise ModelError(f"no colliding geom on the bodies {', '.join(bodies) or '(none)'}")
    return tuple(capsules)


def link_radius(robot: Robot, body: str) -> float:
    """The inserted link's radius at the opening [m]: its largest colliding capsule's (0
    when it has none)."""
    try:
        capsules = arm_capsules(robot, (body,))
    except (ModelError, UnknownNameError):
        return 0.0
    return max((c.radius for c in capsules), default=0.0)


@dataclass(frozen=True)
class ClearanceResult:
    """The closest pair of the arm and the rim at one q (world coordinates [m]).

    Attributes:
        distance: the clearance δ [m] (< 0: the arm is in the metal).
        geom, body: the capsule that is closest (its MJCF geom name and body).
        side: the polygon side i whose slab P_i is closest (0 … sides − 1).
        axis_point: the point x of the capsule's axis segment.
        surface_point: the capsule's surface point nearest the rim (x + ρ towards it).
        rim_point: the rim's point y nearest x (for a penetration: where the axis
            would leave the metal).
        direction: unit w = ∂δ/∂x: moving the link's point at x along w opens the gap
            fastest (away from y).
        depth: for a penetration of the axis, its depth D [m]; 0 otherwise.
    """

    distance: float
    geom: str
    body: str
    side: int
    axis_point: np.ndarray
    surface_point: np.ndarray
    rim_point: np.ndarray
    direction: np.ndarray
    depth: float = 0.0

    def describe(self) -> str:
        """One line: ``12.3 mm (forearm_link_geom to side 3)``."""
        return f"{1e3 * self.distance:.4g} mm ({self.geom} to side {self.side})"


class Clearance:
    """The true clearance of the arm from the opening's rim, on the controller's model.

    Args:
        robot: the controller's robot (its MJCF geoms give the capsules).
        geometry: the hole and the plate (:class:`OpeningGeometry`).
        constraint: the insertion constraint: the plate is placed at its opening, normal
            to F_r's z axis, when it is first engaged (after construction or
            :meth:`reset`): centre o = ``constraint.opening``, axes
            :func:`plate_axes` (R_ref e_z). None: place it yourself (:meth:`place`).
        bodies: the bodies whose colliding geoms count (default: the constraint's body,
            its parent and every body below it: :func:`default_bodies`).
        plate: (centre (3,), axes (3, 3), columns u, v, n) to place the plate at once.

    Raises:
        InvalidInputError: neither a constraint nor bodies; a bad plate.
        UnknownNameError, ModelError: as :func:`arm_capsules`.
    """

    def __init__(
        self,
        robot: Robot,
        geometry: OpeningGeometry | None = None,
        constraint: InsertionConstraint | None = None,
        *,
        bodies: tuple[str, ...] | list[str] | None = None,
        plate: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
    ) -> None:
        self.robot = robot
        self.geometry = OpeningGeometry() if geometry is None else geometry
        self.constraint = constraint
        if bodies is None:
            if constraint is None:
                raise InvalidInputError("Clearance needs a constraint or the bodies to model")
            bodies = default_bodies(robot, constraint.body)
        self.bodies = tuple(bodies)
        self.capsules = arm_capsules(robot, self.bodies)
        self._data = robot.model.createData()  # its own: the solver's data stays untouched

        # per capsule: the index of its body, its start (w = 1) and span (w = 0) in
        # homogeneous body coordinates, its radius
        used = sorted({c.body for c in self.capsules}, key=self.bodies.index)
        self._frames = [robot.body_frame_id(name) for name in used]
        of_body = [used.index(c.body) for c in self.capsules]
        self._one_each = of_body == list(range(len(used)))  # then no gather is needed
        self._of_body = np.array(of_body)
        local = np.zeros((len(self.capsules), 4, 2))
        local[:, :3, 0] = [c.start for c in self.capsules]
        local[:, 3, 0] = 1.0
        local[:, :3, 1] = [c.end - c.start for c in self.capsules]
        self._local = local
        self.radii = np.array([c.radius for c in self.capsules])  # (K,)
        self._H = np.tile(np.eye(4), (len(used), 1, 1))  # body poses ^0H_b, filled per call
        # the plate's directions as columns: A_uv n_i (i < N), then n; their values at o
        self._Mt = np.zeros((3, self.geometry.sides + 1))
        self._offset = np.zeros(self.geometry.sides + 1)
        g = self.geometry
        self._h = 0.5 * g.thickness
        self._r = float(g.inradius)
        self._normals_t = np.ascontiguousarray(g.normals.T)  # (2, N)
        self._pm_h = np.array([self._h, -self._h]).reshape(2, 1, 1)
        self._rho_min = float(self.radii.min())
        k, n = len(self.capsules), g.sides
        self._lam = np.zeros((6, k, n))  # the candidates λ (self._squared)
        self._lam[1] = 1.0
        self._z = np.empty((6, k, n))
        self._s = np.empty((6, k, n))
        self._shape = (robot.nq,)

        self._given = None if plate is None else self._check_plate(*plate)
        self._centre: np.ndarray | None = None
        self._axes: np.ndarray | None = None
        self.reset()

    # -- the plate -----------------------------------------------------------------------
    @staticmethod
    def _check_plate(centre: npt.ArrayLike, axes: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        o = as_vector(centre, 3, "plate centre")
        A = np.array(axes, dtype=float)
        if A.shape != (3, 3) or not np.all(np.isfinite(A)):
            raise InvalidInputError(f"plate axes must be a finite 3×3 matrix, got shape {A.shape}")
        if not np.allclose(A.T @ A, np.eye(3), atol=1e-9) or np.linalg.det(A) < 0:
            raise InvalidInputError("plate axes must be a rotation (columns u, v, n)")
        return o, A

    def place(self, centre: npt.ArrayLike, axes: npt.ArrayLike) -> None:
        """Put the plate at ``centre`` (world [m]) with ``axes`` (columns u, v, n)."""
        self._set(*self._check_plate(centre, axes))

    def _set(self, centre: np.ndarray | None, axes: np.ndarray | None) -> None:
        self._centre, self._axes = centre, axes
        if centre is not None and axes is not None:
            n = self.geometry.sides
            self._Mt[:, :n] = axes[:, :2] @ self.geometry.normals.T  # n_i in world axes
            self._Mt[:, n] = axes[:, 2]
            self._offset[:] = centre @ self._Mt

    def reset(self) -> None:
        """Forget the plate (back to the one given at construction, if any): the next
        engagement of the constraint places it again."""
        self._set(*(self._given or (None, None)))

    @property
    def placed(self) -> bool:
        """The plate is known (placed, or the constraint is engaged and places it)."""
        return self._plate() is not None

    @property
    def plate(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, axes) of the plate (InvalidInputError before it is placed)."""
        plate = self._plate()
        if plate is None:
            raise InvalidInputError(
                "the clearance has no plate yet: engage its constraint or call place()"
            )
        return plate[0].copy(), plate[1].copy()

    def _plate(self) -> tuple[np.ndarray, np.ndarray] | None:
        if self._centre is None:
            c = self.constraint
            if c is None or c.opening is None or c.reference_rotation is None:
                return None
            self._set(
                np.array(c.opening, dtype=float), plate_axes(np.asarray(c.reference_rotation)[:, 2])
            )
        assert self._axes is not None
        return self._centre, self._axes

    # -- the distance -------------------------------------------------------------------
    def _q(self, q: npt.ArrayLike) -> np.ndarray:
        """q as a float array, checked cheaply (the full check only when it looks wrong)."""
        q = np.asarray(q, dtype=float)
        if q.shape != self._shape or not math.isfinite(q.sum()):
            q = self.robot.check_q(q)
        return q

    def _ends(self, q: np.ndarray) -> np.ndarray:
        """Each capsule's start a and span b − a in the world, (K, 3, 2):
        [a; 1] = ^0H_b [a_b; 1], [b − a; 0] = ^0H_b [b_b − a_b; 0]."""
        if self._plate() is None:
            raise InvalidInputError(
                "the clearance has no plate yet: engage its constraint or call place()"
            )
        data = self._data
        pin.framesForwardKinematics(self.robot.model, data, q)
        H = self._H
        for j, frame in enumerate(self._frames):
            H[j] = data.oMf[frame].homogeneous
        both = (H if self._one_each else H[self._of_body]) @ self._local  # (K, 4, 2)
        return both[:, :3, :]

    def _project(self, ends: np.ndarray) -> tuple[np.ndarray, ...]:
        """z_0, ż (K, 1) and c_i, e_i (K, N) of every capsule (module docstring), in one
        product with the plate's directions: c_i = n_iᵀ A_uvᵀ (a − o), z_0 = nᵀ (a − o),
        e_i = n_iᵀ A_uvᵀ (b − a), ż = nᵀ (b − a)."""
        n = self.geometry.sides
        X = ends.transpose(0, 2, 1) @ self._Mt  # (K, 2, N + 1)
        X[:, 0] -= self._offset
        return X[:, 0, n:], X[:, 1, n:], X[:, 0, :n], X[:, 1, :n]

    def _plate_frame(self, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The capsules' starts and spans in the plate's frame, (K, 3) each."""
        o, A = self._plate()  # type: ignore[misc]
        return (ends[:, :, 0] - o) @ A, ends[:, :, 1] @ A

    def _squared(
        self, z0: np.ndarray, dz: np.ndarray, c: np.ndarray, e: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """g_i at the six candidates λ of every capsule and side, and the candidates λ,
        (6, K, N) each, from z_0, ż (K, 1) and c_i, e_i (K, N) (:meth:`_project`).

        Candidates (module docstring): the ends 0, 1; the crossings z(λ) = ±h; the
        stationary points λ_± of the pieces where both terms are active (the projections
        of the rim's corners (r, ±h) on the segment in the (s_i, z) plane). g_i is C¹
        (both terms are squares of ramps), so its minimum over [0, 1] is at an end or at
        a stationary point of a piece: λ_± where both terms are active; where one alone
        is, it is constant or the minimum is at the piece's end, a slab crossing (the
        crossing s_i = r is not needed: inside the slab s_i is linear, so g_i = 0 there
        iff it is 0 at a crossing or an end). Each candidate is clipped to [0, 1] and g_i
        evaluated exactly there, so the smallest value is g_i's minimum. Written for
        speed: one contiguous (K, N) plane per candidate, computed in place."""
        h, r, lam, z, s = self._h, self._r, self._lam, self._z, self._s
        pm_h = self._pm_h  # (+h, −h), (2, 1, 1)
        dz_safe = dz + np.copysign(_TINY, dz)  # a zero component: the candidate clips
        np.divide(pm_h - z0, dz_safe, out=lam[2:4])  # z(λ) = ±h
        denominator = e * e
        denominator += dz * dz + _TINY * _TINY
        # λ_± = ((r − c_i) e_i − (z_0 ∓ h) ż) / (ż² + e_i²)
        np.divide((r - c) * e - (z0 - pm_h) * dz, denominator, out=lam[4:6])
        np.maximum(lam, 0.0, out=lam)  # clipped to [0, 1] (np.clip costs more)
        np.minimum(lam, 1.0, out=lam)
        np.multiply(lam, dz, out=z)
        z += z0
        np.abs(z, out=z)
        z -= h
        np.maximum(z, 0.0, out=z)  # a = max(|z| − h, 0)
        np.multiply(lam, e, out=s)
        s += c
        np.subtract(r, s, out=s)
        np.maximum(s, 0.0, out=s)  # b = max(r − s_i, 0)
        z *= z
        s *= s
        z += s
        return z, lam

    def _depth(
        self, k: int, z0s: np.ndarray, dzs: np.ndarray, c: np.ndarray, e: np.ndarray
    ) -> tuple[float, int, float]:
        """The axis's depth in the metal for capsule k: (D, side, λ) (module docstring)."""
        h, r = self._h, self._r
        z0, dz = float(z0s[k, 0]), float(dzs[k, 0])
        ck, ek = c[k], e[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            cand = np.stack(
                [
                    np.zeros_like(ck),
                    np.ones_like(ck),
                    np.full_like(ck, -z0 / dz if abs(dz) > _TINY else 0.0),
                    (h - z0 + r - ck) / (dz + ek),
                    (h + z0 + r - ck) / (ek - dz),
                ],
                axis=1,
            )
        cand = np.clip(np.nan_to_num(cand, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
        z = z0 + cand * dz
        depth = np.minimum(h - np.abs(z), ck[:, None] + cand * ek[:, None] - r)
        flat = int(np.argmax(depth))
        side, j = divmod(flat, cand.shape[1])
        return max(float(depth[side, j]), 0.0), side, float(cand[side, j])

    def distance(self, q: npt.ArrayLike) -> float:
        """The clearance δ(q) [m]: the smallest distance from the arm's capsules to the
        rim, negative in the metal (module docstring). Cheap: tens of µs."""
        z0, dz, c, e = self._project(self._ends(self._q(q)))
        g, _ = self._squared(z0, dz, c, e)
        smallest = g.min(axis=(0, 2))  # (K,)
        best = np.sqrt(smallest)
        best -= self.radii
        value = float(best.min())
        if value > -self._rho_min:  # no capsule's axis is in the metal (it would give −ρ)
            return value
        for k in np.flatnonzero(smallest <= 0.0):  # the axis itself is in the metal: −ρ − D
            best[k] = -self.radii[k] - self._depth(int(k), z0, dz, c, e)[0]
        return float(best.min())

    def distance_after(self, q: npt.ArrayLike, qdot: npt.ArrayLike, dt: float) -> float:
        """The clearance predicted one step ahead, δ(q + θ̇ dt) [m] (1-DOF joints: q and θ̇
        add)."""
        return self.distance(self._q(q) + as_vector(qdot, self.robot.nv, "qdot") * float(dt))

    def closest(self, q: npt.ArrayLike) -> ClearanceResult:
        """The clearance and where it is: which capsule, which side, the points."""
        results = self._pairs(q, every=False)
        return results[0]

    def closest_each(self, q: npt.ArrayLike) -> tuple[ClearanceResult, ...]:
        """:meth:`closest` for each capsule (in :attr:`capsules` order): where each one
        comes nearest the rim — the places a touch can happen."""
        return self._pairs(q, every=True)

    def _pairs(self, q: npt.ArrayLike, every: bool) -> tuple[ClearanceResult, ...]:
        ends = self._ends(self._q(q))
        z0, dz, c, e = self._project(ends)
        g, lam = self._squared(z0, dz, c, e)
        start, span = self._plate_frame(ends)
        K = len(self.capsules)
        smallest = g.min(axis=(0, 2))
        values = np.sqrt(np.maximum(smallest, 0.0)) - self.radii
        depths = np.zeros(K)
        for k in np.flatnonzero(smallest <= 0.0):
            depths[k] = self._depth(int(k), z0, dz, c, e)[0]
            values[k] = -self.radii[k] - depths[k]
        chosen = range(K) if every else [int(np.argmin(values))]
        o, A = self._plate()  # type: ignore[misc]
        world = lambda p: o + A @ p  # noqa: E731
        out = []
        for k in chosen:
            rho = float(self.radii[k])
            if smallest[k] > 0.0:
                j, side = divmod(int(np.argmin(g[:, k, :])), self.geometry.sides)
                lam_k = float(lam[j, k, side])
                x = start[k] + lam_k * span[k]  # plate frame
                n_i = self._normals_t[:, side]
                s = float(n_i @ x[:2])
                y = np.array(
                    [*(x[:2] + max(self._r - s, 0.0) * n_i), np.clip(x[2], -self._h, self._h)]
                )
                w = (x - y) / np.linalg.norm(x - y)
                surface, depth = x - rho * w, 0.0
            else:
                depth, side, lam_k = self._depth(k, z0, dz, c, e)
                x = start[k] + lam_k * span[k]
                n_i = self._normals_t[:, side]
                through_face = self._h - abs(x[2]) <= float(n_i @ x[:2]) - self._r
                w = (
                    np.array([0.0, 0.0, 1.0 if x[2] >= 0 else -1.0])
                    if through_face
                    else np.array([-n_i[0], -n_i[1], 0.0])
                )
                y = x + depth * w
                surface = x - rho * w
            capsule = self.capsules[k]
            out.append(
                ClearanceResult(
                    distance=float(values[k]),
                    geom=capsule.name,
                    body=capsule.body,
                    side=side,
                    axis_point=world(x),
                    surface_point=world(surface),
                    rim_point=world(y),
                    direction=A @ w,
                    depth=float(depth),
                )
            )
        return tuple(out)

    def gradient(self, q: npt.ArrayLike) -> tuple[ClearanceResult, np.ndarray]:
        """The closest pair and ∂δ/∂q (nv,) = wᵀ J_p(x) (module docstring): δ̇ = ∂δ/∂q · θ̇,
        for a velocity damper δ̇ ≥ −ξ (δ − δ_s) / T, say."""
        q = self.robot.check_q(q)
        result = self.closest(q)
        model, data = self.robot.model, self._data
        frame = self.robot.body_frame_id(result.body)
        J = pin.computeFrameJacobian(model, data, q, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        lever = result.axis_point - data.oMf[frame].translation
        J_point = J[:3] - pin.skew(lever) @ J[3:]
        return result, result.direction @ J_point

    def __repr__(self) -> str:
        g = self.geometry
        return (
            f"Clearance({len(self.capsules)} capsules on {', '.join(self.bodies)}; "
            f"{g.sides}-gon r={g.inradius:g} m, t={g.thickness:g} m)"
        )


def measure_speed(clearance: Clearance, q: npt.ArrayLike, repeat: int = 2000) -> float:
    """Median time [s] of one :meth:`Clearance.distance` at q (over ``repeat`` calls)."""
    q = clearance.robot.check_q(q)
    times = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        clearance.distance(q)
        times[i] = time.perf_counter() - t0
    return float(np.median(times))


if __name__ == "__main__":  # pragma: no cover
    from cjik.model.robot import load_robot

    robot = load_robot()
    constraint = InsertionConstraint(robot)
    constraint.engage(robot.q_home)
    clearance = Clearance(robot, OpeningGeometry(), constraint)
    print(clearance)
    print(f"distance at home: {1e3 * clearance.distance(robot.q_home):.3f} mm")
    print(f"distance(q): {1e6 * measure_speed(clearance, robot.q_home):.1f} µs (median)")
