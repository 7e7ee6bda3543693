r"""The simulated scene: the robot's MJCF plus a conveyor structure with a narrow opening.

The structure is composed with :class:`mujoco.MjSpec` around the robot's start
configuration, so the opening's centre *is* the insertion point F_r at t = 0:

- a port plate of thickness ``plate_thickness`` perpendicular to the inserted link's
  axis (F_r's z axis at the start), with a regular ``hole_sides``-gon hole of inradius
  ``opening_radius`` centred on F_r, built from boxes (a MuJoCo geom is convex, so a
  plate with a hole is a union of boxes): a square frame around a square cut-out, and
  one box per side of the polygon, from the side's line out past the cut-out's
  corners (radius R) and 2 R tan(π / N) wide. A point of the cut-out outside the
  polygon lies in the sector of one side, beyond that side's line and within R
  tan(π / N) of the sector's axis, so it is inside that side's box: the boxes overlap
  and leave exactly the polygon open;
- the conveyor frame: two rails along the plate's in-plane axis u (the belt direction,
  world x projected on the plate), posts from the rails' ends to the ground;
- ``rollers`` idler rollers (axes along world y, across a belt running along x), their
  bearing ends ``roller_distance`` ahead of the end effector along its z axis, where
  the end effector can inspect them without touching.

Collision filtering: robot geoms have contype 2 / conaffinity 1 (robots/rosi_gen3.xml);
structure geoms get contype 1 / conaffinity 2, so robot–structure pairs collide and
neither robot–robot nor structure–structure pairs do. The world frame is the robot's
base frame F_0; the structure lives in static bodies under ``structure``, so the joint
indices of the scene are the robot's (checked in :func:`build_scene`).

Why the opening is that wide: with 8 DOF and r = 2 there is no redundancy, and the
paper's ±5 cm sine tilts the inserted link by up to ~45° about the opening while the
link slides ~2 cm along its axis, bringing the end of the forearm (radius 40 mm) down
towards the plate. A cylinder of radius ρ tilted by β about a point in a plate of
thickness t crosses the plate within ρ / cos β + (t/2) tan β of the centre (≈ 54 mm for
ρ = 35 mm, β = 45°, t = 8 mm); the forearm's end sets the real bound. The default
inradius of 75 mm (a 150 mm opening for the 70 mm wrist) leaves a measured clearance of
6.5 mm at the worst instant of the paper's sine (9 mm for 80 mm, 2.4 mm for 65 mm;
:meth:`ContactMonitor.clearance`, tests/test_sim.py).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt

from cjik.constraints.clearance import OpeningGeometry, plate_axes
from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError, ModelError
from cjik.model.robot import Robot
from cjik.validation import as_positive

STRUCTURE_BODY = "structure"
PLATE_BODY = "opening_plate"
OPENING_SITE = "opening_centre"
STRUCTURE_CONTYPE, STRUCTURE_CONAFFINITY = 1, 2
_STEEL = (0.35, 0.45, 0.55, 1.0)
_ROLLER = (0.55, 0.55, 0.5, 1.0)
_OVERLAP = 0.005  # [m] the hole's side boxes overlap the plate's frame by this much
DISTMAX = 0.1  #: [m] clearances beyond this are reported as this (ContactMonitor)


@dataclass(frozen=True)
class ConveyorSpec:
    """Dimensions of the conveyor structure [m] (defaults documented in the module)."""

    opening_radius: float = 0.075
    hole_sides: int = 12
    plate_thickness: float = 0.008
    plate_half_size: float = 0.2
    rail_half_length: float = 0.75
    beam_half_width: float = 0.02
    rollers: int = 3
    roller_radius: float = 0.06
    roller_length: float = 0.5
    roller_spacing: float = 0.35
    roller_distance: float = 0.22

    def __post_init__(self) -> None:
        for name in (
            "opening_radius",
            "plate_thickness",
            "plate_half_size",
            "rail_half_length",
            "beam_half_width",
            "roller_radius",
            "roller_length",
            "roller_spacing",
            "roller_distance",
        ):
            as_positive(getattr(self, name), f"conveyor {name}")
        if not isinstance(self.hole_sides, int) or self.hole_sides < 6:
            raise InvalidInputError(
                f"conveyor hole_sides must be an int >= 6, got {self.hole_sides!r}"
            )
        if not isinstance(self.rollers, int) or self.rollers < 0:
            raise InvalidInputError(f"conveyor rollers must be an int >= 0, got {self.rollers!r}")
        if self.hole_box_reach > self.plate_half_size:
            largest = (self.plate_half_size - _OVERLAP) * math.cos(math.pi / self.hole_sides)
            raise InvalidInputError(
                f"conveyor opening_radius {self.opening_radius} is too large for a plate of "
                f"half size {self.plate_half_size} (at most {largest / (1.5 * math.sqrt(2)):.4g})"
            )

    @property
    def opening(self) -> OpeningGeometry:
        """The hole and the plate as the controller's clearance model sees them
        (:class:`cjik.constraints.clearance.OpeningGeometry`): the same ``[scene]`` figures."""
        return OpeningGeometry(
            sides=self.hole_sides, inradius=self.opening_radius, thickness=self.plate_thickness
        )

    @property
    def inner_half_width(self) -> float:
        """Half width of the square cut out of the plate's frame (1.5 × the hole's circumradius)."""
        return 1.5 * self.opening_radius / math.cos(math.pi / self.hole_sides)

    @property
    def hole_box_reach(self) -> float:
        """How far from the centre the hole's side boxes reach (past the square's corners)."""
        return self.inner_half_width * math.sqrt(2.0) + _OVERLAP


def _quat(R: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R).ravel())
    return quat


def _box(
    body: mujoco.MjsBody,
    name: str,
    half: npt.ArrayLike,
    pos: npt.ArrayLike,
    R: np.ndarray | None = None,
    rgba: tuple[float, ...] = _STEEL,
) -> None:
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(map(float, half)),
        pos=list(map(float, pos)),
        quat=list(_quat(np.eye(3) if R is None else R)),
        contype=STRUCTURE_CONTYPE,
        conaffinity=STRUCTURE_CONAFFINITY,
        rgba=list(rgba),
    )


def _add_plate(
    parent: mujoco.MjsBody, centre: np.ndarray, axes: np.ndarray, spec: ConveyorSpec
) -> None:
    """Square plate with a regular-polygon hole, in the plate body's frame (z = normal)."""
    plate = parent.add_body(name=PLATE_BODY, pos=list(centre), quat=list(_quat(axes)))
    plate.add_site(name=OPENING_SITE, size=[0.005, 0, 0], rgba=[0, 1, 0, 1])
    t2 = spec.plate_thickness / 2
    side = math.pi / spec.hole_sides
    inner = spec.inner_half_width
    outer = spec.plate_half_size
    frame_half = (outer - inner) / 2
    # outer square frame: top/bottom full width, left/right between them
    for k, sign in enumerate((1.0, -1.0)):
        _box(
            plate, f"plate_frame_v{k}", (outer, frame_half, t2), (0, sign * (inner + frame_half), 0)
        )
        _box(
            plate, f"plate_frame_u{k}", (frame_half, inner, t2), (sign * (inner + frame_half), 0, 0)
        )
    # one box per polygon side, from the hole's edge out past the inner square's corners
    reach = spec.hole_box_reach
    half_len = (reach - spec.opening_radius) / 2
    half_width = reach * math.tan(side)
    for i in range(spec.hole_sides):
        phi = 2 * side * i
        c, s = math.cos(phi), math.sin(phi)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        r_mid = spec.opening_radius + half_len
        _box(plate, f"plate_hole_{i}", (half_len, half_width, t2), (r_mid * c, r_mid * s, 0), R)


def _add_frame(
    parent: mujoco.MjsBody, centre: np.ndarray, axes: np.ndarray, spec: ConveyorSpec
) -> None:
    """Two rails along u at the plate's v edges, and a post from each rail end to the ground."""
    u, v = axes[:, 0], axes[:, 1]
    w = spec.beam_half_width
    offset = spec.plate_half_size + w
    for k, sign in enumerate((1.0, -1.0)):
        rail_centre = centre + sign * offset * v
        _box(parent, f"rail_{k}", (spec.rail_half_length, w, w), rail_centre, axes)
        for j, end in enumerate((1.0, -1.0)):
            top = rail_centre + end * spec.rail_half_length * u
            if top[2] <= w:
                continue
            half_h = top[2] / 2
            _box(parent, f"post_{k}{j}", (w, w, half_h), (top[0], top[1], half_h))


def _add_rollers(parent: mujoco.MjsBody, view_point: np.ndarray, spec: ConveyorSpec) -> None:
    """Idler rollers along world y, their near (bearing) ends at the viewed point's y."""
    Ry = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # cylinder z -> world y
    half = spec.roller_length / 2
    for i in range(spec.rollers):
        x = view_point[0] + (i - (spec.rollers - 1) / 2) * spec.roller_spacing
        parent.add_geom(
            name=f"roller_{i}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[spec.roller_radius, half, 0.0],
            pos=[x, view_point[1] - half, view_point[2]],
            quat=list(_quat(Ry)),
            contype=STRUCTURE_CONTYPE,
            conaffinity=STRUCTURE_CONAFFINITY,
            rgba=list(_ROLLER),
        )


def _subtree_bodies(model: mujoco.MjModel, root: int) -> set[int]:
    bodies = {root}
    for b in range(model.nbody):
        p = b
        while p > 0:
            if p == root:
                bodies.add(b)
                break
            p = int(model.body_parentid[p])
    return bodies


def structure_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the geoms of the ``structure`` body tree (empty for a model without one)."""
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, STRUCTURE_BODY) < 0:
        return np.zeros(0, dtype=int)
    bodies = _subtree_bodies(model, model.body(STRUCTURE_BODY).id)
    return np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies], dtype=int)


def plate_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the geoms of the opening's plate (the body ``opening_plate``; empty without one)."""
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PLATE_BODY) < 0:
        return np.zeros(0, dtype=int)
    plate = model.body(PLATE_BODY).id
    return np.flatnonzero(model.geom_bodyid == plate).astype(int)


def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the colliding geoms on bodies that a joint moves (the robot's)."""
    moving = {b for b in range(model.nbody) if _has_joint_above(model, b)}
    return np.array(
        [
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] in moving
            and (model.geom_contype[g] or model.geom_conaffinity[g])
        ],
        dtype=int,
    )


def _has_joint_above(model: mujoco.MjModel, body: int) -> bool:
    while body > 0:
        if model.body_jntnum[body] > 0:
            return True
        body = int(model.body_parentid[body])
    return False


class ContactMonitor:
    """Robot–structure contacts and clearance in a compiled scene.

    Args:
        model: the scene model.
        distmax: clearances above this are reported as ``distmax`` [m]
            (``mj_geomDistance`` stops looking beyond it).
    """

    def __init__(self, model: mujoco.MjModel, distmax: float = DISTMAX) -> None:
        self.model = model
        self.distmax = as_positive(distmax, "distmax")
        self.robot = robot_geoms(model)
        self.structure = structure_geoms(model)
        self._is_robot = np.zeros(model.ngeom, dtype=bool)
        self._is_robot[self.robot] = True
        self._is_structure = np.zeros(model.ngeom, dtype=bool)
        self._is_structure[self.structure] = True
        pairs = [(a, b) for a in self.robot for b in self.structure]
        self._pairs = np.array(pairs, dtype=int).reshape(-1, 2)
        self._reach = model.geom_rbound[self._pairs[:, 0]] + model.geom_rbound[self._pairs[:, 1]]
        self.plate = plate_geoms(model)
        self._on_plate = np.isin(self._pairs[:, 1], self.plate)
        self._force = np.zeros(6)

    def count(self, data: mujoco.MjData) -> int:
        """Robot–structure contacts in ``data.contact`` (after mj_step or mj_collision)."""
        if data.ncon == 0:
            return 0
        g1 = data.contact.geom1[: data.ncon]
        g2 = data.contact.geom2[: data.ncon]
        hit = (self._is_robot[g1] & self._is_structure[g2]) | (
            self._is_structure[g1] & self._is_robot[g2]
        )
        return int(np.count_nonzero(hit))

    def normal_force(self, data: mujoco.MjData) -> float:
        """Sum of the normal forces [N] of the robot–structure contacts in ``data.contact``
        (``mj_contactForce``: after mj_step or mj_forward; 0 without contact)."""
        if data.ncon == 0:
            return 0.0
        total = 0.0
        for i in range(data.ncon):
            contact = data.contact[i]
            g1, g2 = contact.geom1, contact.geom2
            if (self._is_robot[g1] and self._is_structure[g2]) or (
                self._is_structure[g1] and self._is_robot[g2]
            ):
                mujoco.mj_contactForce(self.model, data, i, self._force)
                total += float(self._force[0])
        return total

    def force(self, data: mujoco.MjData) -> np.ndarray:
        """The total force [N] (world axes) the structure puts on the robot through the
        robot–structure contacts in ``data.contact`` (``mj_contactForce``; each contact's
        force, normal and friction, acts on geom2 as given in its frame and on geom1
        reversed)."""
        total = np.zeros(3)
        for i in range(data.ncon):
            contact = data.contact[i]
            g1, g2 = contact.geom1, contact.geom2
            if self._is_structure[g1] and self._is_robot[g2]:
                sign = 1.0
            elif self._is_robot[g1] and self._is_structure[g2]:
                sign = -1.0
            else:
                continue
            mujoco.mj_contactForce(self.model, data, i, self._force)
            frame = np.asarray(contact.frame).reshape(3, 3)  # rows: normal, two tangents
            total += sign * (frame.T @ self._force[:3])
        return total

    def clearance(self, data: mujoco.MjData) -> tuple[float, tuple[str, str]]:
        """Smallest signed distance robot–structure [m] (< 0: penetration) and its geom pair.

        Uses ``mj_geomDistance`` on every robot × structure pair whose bounding spheres
        come within ``distmax`` (needs the geom poses of ``data``: mj_kinematics).
        """
        return self._smallest(data, np.ones(len(self._pairs), dtype=bool))

    def rim_clearance(self, data: mujoco.MjData) -> tuple[float, tuple[str, str]]:
        """:meth:`clearance` to the opening's plate alone (its frame and the hole's side
        boxes): MuJoCo's true clearance from the rim, the counterpart of the controller's
        model (:class:`cjik.constraints.clearance.Clearance`)."""
        return self._smallest(data, self._on_plate)

    def _smallest(self, data: mujoco.MjData, among: np.ndarray) -> tuple[float, tuple[str, str]]:
        if self._pairs.size == 0 or not np.any(among):
            return self.distmax, ("", "")
        xpos = data.geom_xpos
        gap = (
            np.linalg.norm(xpos[self._pairs[:, 0]] - xpos[self._pairs[:, 1]], axis=1) - self._reach
        )
        best, pair = self.distmax, (-1, -1)
        for i in np.flatnonzero((gap < self.distmax) & among):
            a, b = self._pairs[i]
            dist = mujoco.mj_geomDistance(self.model, data, int(a), int(b), self.distmax, None)
            if dist < best:
                best, pair = dist, (int(a), int(b))
        names = (
            ("", "")
            if pair[0] < 0
            else (self.model.geom(pair[0]).name, self.model.geom(pair[1]).name)
        )
        return float(best), names


@dataclass
class Scene:
    """A compiled scene and what the runner and the metrics need to know about it.

    Attributes:
        xml: the MJCF text that was compiled (``spec.to_xml()`` with the robot's own
            ``<inertial>`` elements, :func:`_exact_inertials`; the simulated model is
            compiled from this very text, so it can be saved and re-simulated as is).
        model: the compiled MuJoCo model.
        opening_centre: the opening's centre o in world coordinates [m] (F_r at start).
        plate_axes: columns u, v, n of the plate (n: the link axis at the start).
        conveyor: the structure's dimensions.
        qpos_index: scene qpos address of each robot joint, in robot.joint_names order.
    """

    xml: str
    model: mujoco.MjModel
    opening_centre: np.ndarray
    plate_axes: np.ndarray
    conveyor: ConveyorSpec
    qpos_index: np.ndarray

    @cached_property
    def monitor(self) -> ContactMonitor:
        return ContactMonitor(self.model)


def build_scene(
    robot: Robot,
    q0: npt.ArrayLike,
    constraint: InsertionConstraint,
    conveyor: ConveyorSpec | None = None,
    *,
    structure: bool = True,
) -> Scene:
    """Compose the robot's MJCF with the conveyor structure placed for the start q0.

    Args:
        robot: the robot (its MJCF file is the scene's base).
        q0: start configuration (nv,); the opening is centred on F_r at q0.
        constraint: the insertion constraint (body, point, rotation of F_r).
        conveyor: structure dimensions (defaults: :class:`ConveyorSpec`).
        structure: False gives the robot alone (an empty ``structure`` body).

    Raises:
        ModelError: the composed scene does not compile, or its joints differ from
            the robot's.
    """
    conveyor = ConveyorSpec() if conveyor is None else conveyor
    q0 = robot.check_q(q0)
    oMr = constraint.pose(q0)
    centre = np.array(oMr.translation)
    axes = plate_axes(np.asarray(oMr.rotation)[:, 2])
    ee = robot.ee_pose(q0)
    view_point = ee.translation + conveyor.roller_distance * ee.rotation[:, 2]

    spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    _add_target(spec, ee)
    root = spec.worldbody.add_body(name=STRUCTURE_BODY)
    if structure:
        _add_plate(root, centre, axes, conveyor)
        _add_frame(root, centre, axes, conveyor)
        _add_rollers(root, view_point, conveyor)
    try:
        xml = _exact_inertials(spec.to_xml(), robot.mjcf_path)
        model = mujoco.MjModel.from_xml_string(xml)
    except Exception as exc:  # MuJoCo raises ValueError with its compiler's message
        raise ModelError(f"cannot compile the scene: {exc}") from exc
    return Scene(xml, model, centre, axes, conveyor, _qpos_index(robot, model))


def _exact_inertials(xml: str, mjcf_path: Path) -> str:
    """``xml`` with each robot body's ``<inertial>`` as its MJCF file gives it.

    ``MjSpec.to_xml`` writes a body's inertia diagonalised (``quat`` + ``diaginertia``) at
    6 significant digits: a full tensor (Kinova's, robots/rosi_gen3.xml) comes back
    ~1e-6 off, and the scene would simulate other links than Pinocchio's. Inertials with
    an angle-dependent ``euler`` or ``axisangle`` are left as written (the written
    compiler's angle unit may differ from the file's).
    """
    bodies = ET.parse(mjcf_path).getroot().iter("body")
    source = {body.get("name"): body.find("inertial") for body in bodies}
    root = ET.fromstring(xml)
    for body in root.iter("body"):
        original, written = source.get(body.get("name")), body.find("inertial")
        if original is None or written is None or {"euler", "axisangle"} & set(original.attrib):
            continue
        written.attrib.clear()
        written.attrib.update(original.attrib)
    return ET.tostring(root, encoding="unicode")


#: the mocap body a viewer's mouse drags to give a pose target (cjik.teleop.devices.MouseDevice)
TARGET_BODY = "teleop_target"


def _add_target(spec: mujoco.MjSpec, pose: object) -> None:
    """A mocap body at the end effector's start pose: a small translucent sphere that
    collides with nothing (no degree of freedom: qpos is the robot's alone)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(pose.rotation, dtype=float).ravel())  # type: ignore[attr-defined]
    body = spec.worldbody.add_body(
        name=TARGET_BODY,
        mocap=True,
        pos=np.asarray(pose.translation),
        quat=quat,  # type: ignore[attr-defined]
    )
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.012, 0, 0], rgba=[0.2, 0.8, 1.0, 0.35],
        contype=0, conaffinity=0, group=2,
    )  # fmt: skip


def _qpos_index(robot: Robot, model: mujoco.MjModel) -> np.ndarray:
    """Scene qpos addresses of the robot's joints; they must equal the robot's own."""
    index = []
    for i, name in enumerate(robot.joint_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise ModelError(f"scene has no joint {name!r}")
        index.append(int(model.jnt_qposadr[jid]))
        if model.jnt_dofadr[jid] != index[-1] or index[-1] != i:
            raise ModelError(f"scene joint {name!r} is at qpos {index[-1]}, the robot's at {i}")
    if model.nq != robot.nq or model.nv != robot.nv:
        raise ModelError(
            f"scene has nq={model.nq}, nv={model.nv}; the robot {robot.nq}, {robot.nv}"
        )
    return np.array(index, dtype=int)
