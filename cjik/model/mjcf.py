"""What cjik reads from an MJCF file besides Pinocchio's kinematics, without MuJoCo.

Pinocchio's MJCF parser builds the kinematic tree but not the ``<custom><numeric>``
entries (speed limits, flipper figures) or the ``<keyframe>`` postures; this module reads
them with :mod:`xml.etree.ElementTree`, with MuJoCo's conventions: joints in depth-first
document order under ``<worldbody>``, a keyframe's missing qpos values taken from the
joints' ``ref`` (qpos0), a numeric given by ``size`` alone filled with zeros.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from cjik.exceptions import ModelError


@dataclass(frozen=True)
class MjcfExtras:
    """The parts of an MJCF file cjik needs beyond the kinematics.

    Attributes:
        joints: joint names in MuJoCo's order (depth-first under ``<worldbody>``).
        refs: each joint's ``ref`` (its qpos0 entry), same order.
        sites: site names, in document order.
        numerics: ``<custom><numeric>`` name -> values.
        keyframes: (name, qpos) of each ``<keyframe><key>``, in document order.
    """

    joints: tuple[str, ...]
    refs: tuple[float, ...]
    sites: tuple[str, ...]
    numerics: dict[str, tuple[float, ...]]
    keyframes: tuple[tuple[str, tuple[float, ...]], ...]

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
    return MjcfExtras(tuple(joints), tuple(refs), sites, numerics, keyframes)
