"""What cjik reads from an MJCF file besides Pinocchio's kinematics, without MuJoCo.

Pinocchio's MJCF parser builds the kinematic tree but not the ``<custom><numeric>``
entries (speed limits, flipper figures) or the ``<keyframe>`` postures; this module reads
them with :mod:`xml.etree.ElementTree`, with MuJoCo's conventions: joints in depth-first
document order under ``<worldbody>``, a keyframe's missing qpos values taken from the
joints' ``ref`` (qpos0), a numeric given by ``size`` alone filled with zeros.

It also reads the bodies' geoms (:class:`MjcfGeom`: type, radius, axis segment in the body
frame, whether it collides), which Pinocchio's kinematic model does not keep, for the true
clearance (:mod:`cjik.constraints.clearance`). Attribute values follow MuJoCo's defaults: a
geom's ``class`` (else the nearest ``childclass`` of its bodies, else ``main``) selects a
``<default>`` whose ``<geom>`` attributes it inherits, nested defaults inheriting their
parent's; MuJoCo's own defaults below that (type sphere, contype = conaffinity = 1).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from cjik.exceptions import ModelError

#: MuJoCo's own defaults of the geom attributes cjik reads
_GEOM_DEFAULTS = {"type": "sphere", "contype": "1", "conaffinity": "1", "size": "0 0 0"}
WORLD_BODY = "world"  #: the parent name of a body directly under <worldbody>


@dataclass(frozen=True)
class MjcfGeom:
    """One ``<geom>`` of a body, in that body's frame.

    Attributes:
        name: the geom's name ("" if unnamed); body: its body's name.
        kind: the MJCF type ("capsule", "cylinder", "sphere", "box", ...).
        radius: size[0] [m] (the radius of a capsule, cylinder or sphere).
        start, end: the geom's axis segment in the body frame [m]: a capsule's or a
            cylinder's ``fromto``, or pos ∓ half-length × its z axis; a sphere's centre
            twice; the geom's position twice for the other types.
        colliding: contype or conaffinity is not zero (it takes part in contacts).
        problem: why the pose could not be read ("" when it could): an orientation other
            than ``fromto``, ``quat``, ``zaxis`` or ``axisangle``, or a ``<frame>`` parent.
    """

    name: str
    body: str
    kind: str
    radius: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    colliding: bool
    problem: str = ""


@dataclass(frozen=True)
class MjcfExtras:
    """The parts of an MJCF file cjik needs beyond the kinematics.

    Attributes:
        joints: joint names in MuJoCo's order (depth-first under ``<worldbody>``).
        refs: each joint's ``ref`` (its qpos0 entry), same order.
        sites: site names, in document order.
        numerics: ``<custom><numeric>`` name -> values.
        keyframes: (name, qpos) of each ``<keyframe><key>``, in document order.
        geoms: every geom of a body under ``<worldbody>`` (:class:`MjcfGeom`), document order.
        body_parents: body name -> its parent body's name (:data:`WORLD_BODY` at the top).
    """

    joints: tuple[str, ...]
    refs: tuple[float, ...]
    sites: tuple[str, ...]
    numerics: dict[str, tuple[float, ...]]
    keyframes: tuple[tuple[str, tuple[float, ...]], ...]
    geoms: tuple[MjcfGeom, ...] = ()
    body_parents: dict[str, str] = field(default_factory=dict)

    def qpos0(self, names: tuple[str, ...]) -> list[float]:
        """The joints' ``ref`` values in the order of ``names``."""
        ref = dict(zip(self.joints, self.refs, strict=True))
        return [ref.get(name, 0.0) for name in names]


def _floats(path: Path, where: str, text: str | None) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in (text or "").split())
    except ValueError:
        raise ModelError(f"{path.name}: {where}: {text!r} is not a list of numbers") from None


def read_extras(path: str | Path) -> MjcfExtras:
    """Parse ``path`` for :class:`MjcfExtras` (ModelError on a file that is not MJCF)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ModelError(f"cannot load {path.name}: {exc}") from exc
    if root.tag != "mujoco":
        raise ModelError(f"{path.name} is not an MJCF file (root element <{root.tag}>)")
    if root.find(".//include") is not None:
        raise ModelError(f"{path.name}: <include> is not supported; give cjik one MJCF file")
    worldbody = root.find("worldbody")
    joints: list[str] = []
    refs: list[float] = []
    if worldbody is not None:
        for element in worldbody.iter():
            if element.tag in ("joint", "freejoint"):
                joints.append(element.get("name", ""))
                ref = _floats(path, f"joint {element.get('name')!r} ref", element.get("ref"))
                refs.append(ref[0] if ref else 0.0)
    sites = tuple(e.get("name", "") for e in root.iter("site"))
    numerics: dict[str, tuple[float, ...]] = {}
    for custom in root.iter("custom"):
        for numeric in custom.iter("numeric"):
            name = numeric.get("name", "")
            data = _floats(path, f"numeric {name!r}", numeric.get("data"))
            size = numeric.get("size")
            if not data and size is not None:
                data = (0.0,) * int(_floats(path, f"numeric {name!r} size", size)[0])
            numerics[name] = data
    keyframes = tuple(
        (key.get("name", ""), _floats(path, f"key {key.get('name')!r} qpos", key.get("qpos")))
        for keyframe in root.iter("keyframe")
        for key in keyframe.iter("key")
    )
    geoms, parents = _read_geoms(path, root)
    return MjcfExtras(
        tuple(joints), tuple(refs), sites, numerics, keyframes, geoms=geoms, body_parents=parents
    )


def _geom_classes(root: ET.Element) -> dict[str, dict[str, str]]:
    """Default class name -> the ``<geom>`` attributes it sets, nested classes inheriting."""
    classes: dict[str, dict[str, str]] = {"main": dict(_GEOM_DEFAULTS)}

    def walk(element: ET.Element, inherited: dict[str, str]) -> None:
        name = element.get("class", "main")
        attrs = dict(inherited)
        for geom in element.findall("geom"):
            attrs.update(geom.attrib)
        classes[name] = attrs
        for child in element.findall("default"):
            walk(child, attrs)

    for top in root.findall("default"):
        walk(top, classes["main"])
    return classes


def _rotate(quat: tuple[float, ...], v: tuple[float, float, float]) -> tuple[float, ...]:
    """v rotated by the unit quaternion (w, x, y, z) (normalised first, as MuJoCo does)."""
    norm = math.sqrt(sum(x * x for x in quat)) or 1.0
    w, x, y, z = (c / norm for c in quat)
    # R = I + 2 w [q]x + 2 [q]x^2, q = (x, y, z)
    cx = (y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0])
    ccx = (y * cx[2] - z * cx[1], z * cx[0] - x * cx[2], x * cx[1] - y * cx[0])
    return tuple(v[i] + 2.0 * w * cx[i] + 2.0 * ccx[i] for i in range(3))


def _geom_axis(
    path: Path, attrs: dict[str, str], where: str, degrees: bool
) -> tuple[tuple[float, ...], str]:
    """The geom's z axis in the body frame, and a problem ("" when read)."""
    if "quat" in attrs:
        return _rotate(_floats(path, f"{where} quat", attrs["quat"]), (0.0, 0.0, 1.0)), ""
    if "zaxis" in attrs:
        z = _floats(path, f"{where} zaxis", attrs["zaxis"])
        norm = math.sqrt(sum(c * c for c in z)) or 1.0
        return tuple(c / norm for c in z), ""
    if "axisangle" in attrs:
        ax, ay, az, angle = _floats(path, f"{where} axisangle", attrs["axisangle"])
        angle = math.radians(angle) if degrees else angle
        norm = math.sqrt(ax * ax + ay * ay + az * az) or 1.0
        s = math.sin(angle / 2) / norm
        return _rotate((math.cos(angle / 2), ax * s, ay * s, az * s), (0.0, 0.0, 1.0)), ""
    for other in ("euler", "xyaxes"):
        if other in attrs:
            why = f"{where}: orientation by {other!r} is not read (use fromto, quat, zaxis, axisangle)"
            return (0.0, 0.0, 1.0), why
    return (0.0, 0.0, 1.0), ""


def _read_geoms(path: Path, root: ET.Element) -> tuple[tuple[MjcfGeom, ...], dict[str, str]]:
    """The geoms of every body under ``<worldbody>`` and each body's parent (module doc)."""
    worldbody = root.find("worldbody")
    if worldbody is None:
        return (), {}
    compiler = root.find("compiler")
    degrees = compiler is None or compiler.get("angle", "degree") == "degree"
    classes = _geom_classes(root)
    geoms: list[MjcfGeom] = []
    parents: dict[str, str] = {}

    def walk(element: ET.Element, body: str, childclass: str, framed: bool) -> None:
        for child in element:
            if child.tag == "body":
                name = child.get("name", "")
                parents[name] = body
                walk(child, name, child.get("childclass", childclass), False)
            elif child.tag == "frame":
                walk(child, body, child.get("childclass", childclass), True)
            elif child.tag == "geom" and body != WORLD_BODY:
                geoms.append(_geom(path, child, body, classes, childclass, framed, degrees))

    walk(worldbody, WORLD_BODY, "main", False)
    return tuple(geoms), parents


def _geom(
    path: Path,
    element: ET.Element,
    body: str,
    classes: dict[str, dict[str, str]],
    childclass: str,
    framed: bool,
    degrees: bool,
) -> MjcfGeom:
    name = element.get("name", "")
    where = f"geom {name or '(unnamed)'!r} of body {body!r}"
    cls = element.get("class", childclass)
    if cls not in classes:
        raise ModelError(f"{path.name}: {where}: unknown default class {cls!r}")
    attrs = {**classes[cls], **element.attrib}
    kind = attrs.get("type", "sphere")
    size = _floats(path, f"{where} size", attrs.get("size")) or (0.0,)
    pos = _floats(path, f"{where} pos", attrs.get("pos", "0 0 0"))
    if len(pos) != 3:
        raise ModelError(f"{path.name}: {where}: pos needs 3 numbers, got {attrs.get('pos')!r}")
    problem = f"{where}: a geom inside a <frame> is not read" if framed else ""
    if "fromto" in attrs:
        ends = _floats(path, f"{where} fromto", attrs["fromto"])
        if len(ends) != 6:
            raise ModelError(
                f"{path.name}: {where}: fromto needs 6 numbers, got {attrs['fromto']!r}"
            )
        start, end = ends[:3], ends[3:]
    elif kind in ("capsule", "cylinder"):
        axis, why = _geom_axis(path, attrs, where, degrees)
        problem = problem or why
        half = size[1] if len(size) > 1 else 0.0
        start = tuple(pos[i] - half * axis[i] for i in range(3))
        end = tuple(pos[i] + half * axis[i] for i in range(3))
    else:
        start = end = tuple(pos)
    flags = [_floats(path, f"{where} {k}", attrs.get(k, "1")) for k in ("contype", "conaffinity")]
    colliding = any(flag[:1] != (0.0,) for flag in flags)
    a = (float(start[0]), float(start[1]), float(start[2]))
    b = (float(end[0]), float(end[1]), float(end[2]))
    return MjcfGeom(name, body, kind, float(size[0]), a, b, colliding, problem)
