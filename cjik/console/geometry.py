"""The scene as the page draws it: MuJoCo's geoms (the robot from its MJCF, the conveyor's
plate with its opening, the rollers) once, then the bodies' poses each frame.

A geom is drawn as the primitive MuJoCo simulates (box, sphere, capsule, cylinder,
ellipsoid, plane) at its pose in its body's frame; the page places each body at the
pose of the last frame (position [m], quaternion w, x, y, z in world axes). Geoms of the
visual-only groups MuJoCo hides by default (3–5) are left out.
"""

from __future__ import annotations

import mujoco
import numpy as np

_TYPES = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}


def _rounded(values: np.ndarray, digits: int = 6) -> list[float]:
    return [round(float(v), digits) for v in values]


def describe(model: mujoco.MjModel) -> dict[str, object]:
    """The static scene: bodies (names) and geoms (type, MuJoCo size, local pose, colour)."""
    geoms = []
    for g in range(model.ngeom):
        kind = _TYPES.get(int(model.geom_type[g]))
        if kind is None or int(model.geom_group[g]) >= 3:
            continue
        rgba = model.geom_rgba[g]
        matid = int(model.geom_matid[g])
        if matid >= 0:
            rgba = model.mat_rgba[matid]
        geoms.append(
            {
                "body": int(model.geom_bodyid[g]),
                "type": kind,
                "size": _rounded(model.geom_size[g]),
                "pos": _rounded(model.geom_pos[g]),
                "quat": _rounded(model.geom_quat[g]),
                "rgba": _rounded(rgba, 3),
                "name": model.geom(g).name,
            }
        )
    bodies = [model.body(b).name for b in range(model.nbody)]
    return {"bodies": bodies, "geoms": geoms}


def poses(data: mujoco.MjData) -> list[list[float]]:
    """Each body's world pose [x, y, z, qw, qx, qy, qz] (after mj_kinematics or a step)."""
    return np.round(np.hstack([data.xpos, data.xquat]), 6).tolist()
