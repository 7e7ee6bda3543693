r"""Offscreen pictures and videos of the simulated scene (MuJoCo's ``mujoco.Renderer``).

Two views (:data:`VIEWS`):

- ``"scene"``: a free camera framing the robot and the port plate (and the conveyor
  beyond), from the robot's side of the plate at 55° to its normal: the plate's face
  with the hole, the arm reaching into it, the wrist coming out behind;
- ``"opening"``: a close-up of the opening, looking at its centre at 45° to the plate's
  normal from the robot's side (from above), the inserted link, its parent and what
  hangs below it drawn translucent so the link axis inside them shows.

On top of the model the close-up draws (``marks``; MuJoCo scene geoms added with
``mjv_initGeom`` after ``update_scene``, labelled) the opening's centre o (green ball)
and the plate's normal through it (green line), the link axis (F_r's z axis, red line)
and, when it is longer than 0.1 mm, the perpendicular from o to the axis (yellow): its
length is the *axis distance* the constraint keeps at zero. The opening comes from the
scene's ``opening_centre`` site (its frame is the plate's); the link axis needs the
insertion body, point and rotation: a :class:`~cjik.sim.log.RunLog` carries them; for a
:class:`~cjik.sim.scene.Scene` or MJCF text pass ``link=`` (the insertion constraint).

The picture is drawn from a decorated copy of the scene's MJCF (:func:`decorate`): a
ground grid at z = 0 (where the structure's posts stand), a gradient sky, a shadow-casting
spot light, a fill light and an offscreen buffer as large as the picture; the robot and
the structure are the simulated ones, and qpos is the robot's q. On Mesa's software
renderer a 960×600 picture takes about 0.1 s (shadows and 4× MSAA are most of it).

OpenGL: MuJoCo picks its context class once, when ``mujoco`` is first imported, from
``MUJOCO_GL`` (unset: GLFW on Linux, which needs a display); ``cjik.sim`` imports mujoco
long before anything is drawn, so setting the variable here would be too late. The
context is chosen instead at each renderer's creation (:func:`make_renderer`):
``MUJOCO_GL`` if the user set it (read then), else EGL on Linux — headless, on the GPU's
driver or Mesa's llvmpipe without one (Debian/Ubuntu: ``apt-get install libegl1
libopengl0 libgl1-mesa-dri``) — else MuJoCo's own choice (CGL on macOS, GLFW on
Windows). No environment variable is needed. Any failure to get a context is one
:class:`RenderError` that says what to install.

Video: :func:`video` replays a run log's q kinematically (``mj_kinematics`` on the model
compiled from ``log.scene``) and pipes the frames to ffmpeg through ``imageio-ffmpeg``
(its wheel carries the ffmpeg binary), H.264 in MP4.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

import mujoco
import numpy as np
import numpy.typing as npt

from cjik.exceptions import CjikError, InvalidInputError, ModelError
from cjik.optional import require
from cjik.sim.scene import OPENING_SITE, PLATE_BODY, Scene, robot_geoms

if TYPE_CHECKING:
    from cjik.sim.log import RunLog

VIEWS = ("scene", "opening")
Source = Union[Scene, "RunLog", str, mujoco.MjModel]

#: the packages a Debian/Ubuntu machine without a GPU or display needs for MUJOCO_GL=egl
EGL_PACKAGES = "libegl1 libopengl0 libgl1-mesa-dri"

_GREEN = np.array([0.1, 0.85, 0.2, 1.0], dtype=np.float32)
_RED = np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32)
_YELLOW = np.array([1.0, 0.85, 0.0, 1.0], dtype=np.float32)
_TRANSLUCENT = 0.35  # alpha of the robot's geoms in the close-up
_AXIS_HALF = 0.15  # [m] the link axis is drawn this far either side of F_r
_NORMAL_HALF = 0.1  # [m] the plate's normal through o, either side


# cameras: angles [deg] off the plate's normal and turns within it; distances [m]
_SCENE_TILT, _SCENE_TURN, _SCENE_FIT, _SCENE_PULL = 55.0, 12.0, 1.0, 0.55
_SCENE_DROP = 0.15
_PLATE_MARGIN = 0.25  # [m] around the opening's centre, kept in the scene view
_OPENING_TILT, _OPENING_DISTANCE = 45.0, 0.6


class RenderError(CjikError):
    """A picture or video cannot be made: no OpenGL context, or no video encoder."""


# --------------------------------------------------------------------------- OpenGL


def gl_backend() -> str:
    """The OpenGL backend a renderer made now uses.

    ``MUJOCO_GL`` (lower case) if set, else ``"egl"`` on Linux, else ``""`` (MuJoCo's
    default: CGL on macOS, GLFW elsewhere).
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    return "egl" if sys.platform.startswith("linux") else ""


_SWAP = threading.Lock()
_GL_MODULES = {name: f"mujoco.{name}" for name in ("egl", "osmesa", "glfw", "cgl")}


@contextlib.contextmanager
def _context_class(backend: str) -> Iterator[None]:
    """Make ``mujoco.Renderer`` create a context of ``backend`` while inside the block.

    ``mujoco.Renderer.__init__`` instantiates ``mujoco.rendering.classic.gl_context.GLContext``,
    bound when mujoco was imported (from MUJOCO_GL then). When that is another backend's
    class, it is replaced for the renderer's creation and put back after (under a lock);
    the renderer keeps its context instance, so nothing else changes.
    """
    from mujoco.rendering.classic import gl_context

    current = getattr(gl_context, "GLContext", None)
    module = _GL_MODULES.get(backend)
    if module is None or getattr(current, "__module__", "") == module:
        yield  # MuJoCo's own choice ("", "1"...), or already the wanted class
        return
    wanted = importlib.import_module(module).GLContext
    with _SWAP:
        gl_context.GLContext = wanted
        try:
            yield
        finally:
            if current is None:
                del gl_context.GLContext
            else:
                gl_context.GLContext = current


def _gl_hint(backend: str) -> str:
    if backend == "osmesa":
        return "install OSMesa (Debian/Ubuntu: apt-get install libosmesa6), or use MUJOCO_GL=egl"
    if backend == "egl":
        return (
            f"install Mesa's EGL (Debian/Ubuntu: apt-get install {EGL_PACKAGES}), or set "
            "MUJOCO_GL=osmesa (libosmesa6) or, with a display, MUJOCO_GL=glfw"
        )
    return "on a machine without a display set MUJOCO_GL=egl (Mesa's EGL) or MUJOCO_GL=osmesa"


def make_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` on the chosen OpenGL backend (:func:`gl_backend`).

    Enlarges the model's offscreen buffer to the picture if needed.

    Raises:
        RenderError: no OpenGL context could be made; the message says what to install.
    """
    width, height = _size(width, "width"), _size(height, "height")
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    backend = gl_backend()
    try:
        with _context_class(backend):
            return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # ImportError, RuntimeError, mujoco.FatalError, OpenGL errors
        detail = " ".join(str(exc).split()).rstrip(".") or type(exc).__name__
        raise RenderError(
            f"cannot make an offscreen OpenGL context (MUJOCO_GL={backend or 'default'}): "
            f"{detail}; {_gl_hint(backend)}"
        ) from exc


def _size(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 16 <= value:
        raise InvalidInputError(f"picture {name} must be an int >= 16, got {value!r}")
    if value > 8192:
        raise InvalidInputError(f"picture {name} must be at most 8192, got {value!r}")
    return int(value)


# --------------------------------------------------------------------------- the model


def decorate(xml: str, width: int = 640, height: int = 480) -> mujoco.MjModel:
    """Compile a scene's MJCF with a ground grid, sky, lights and a big enough offscreen buffer.

    The added ground is a plane at z = 0 that collides with nothing; the joints are the
    scene's, so its qpos is the robot's q.

    Raises:
        ModelError: the MJCF does not compile.
    """
    try:
        spec = mujoco.MjSpec.from_string(xml)
    except Exception as exc:
        raise ModelError(f"cannot read the scene's MJCF: {exc}") from exc
    glob = spec.visual.global_
    glob.offwidth = max(int(glob.offwidth), width)
    glob.offheight = max(int(glob.offheight), height)
    spec.visual.quality.shadowsize = 2048
    spec.visual.quality.offsamples = 4  # MSAA; software GL spends most of its time here
    head = spec.visual.headlight
    head.ambient = [0.3, 0.3, 0.3]
    head.diffuse = [0.35, 0.35, 0.35]
    head.specular = [0.1, 0.1, 0.1]
    spec.add_texture(
        name="cjik_sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.82, 0.87, 0.93],
        rgb2=[0.35, 0.42, 0.52],
        width=256,
        height=1536,
    )
    spec.add_texture(
        name="cjik_grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.62, 0.62, 0.60],
        rgb2=[0.54, 0.54, 0.52],
        mark=mujoco.mjtMark.mjMARK_EDGE,
        markrgb=[0.55, 0.55, 0.55],
        width=512,
        height=512,
    )
    grid = spec.add_material(name="cjik_grid", texrepeat=[8, 8])
    textures = list(grid.textures)
    textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = "cjik_grid"
    grid.textures = textures
    spec.worldbody.add_geom(
        name="cjik_ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[4.0, 4.0, 0.05],
        material="cjik_grid",
        contype=0,
        conaffinity=0,
    )
    # a spot light from above (MuJoCo's directional lights speckle the ground with shadow
    # acne in this scene) and a weak directional fill light from the other side
    spec.worldbody.add_light(
        type=mujoco.mjtLightType.mjLIGHT_SPOT,
        pos=[-0.5, 1.0, 4.0],
        dir=list(_unit([0.15, -0.25, -1.0])),
        cutoff=45.0,
        exponent=2.0,
        diffuse=[0.55] * 3,
        specular=[0.2] * 3,
        castshadow=True,
    )
    spec.worldbody.add_light(
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[2.0, -1.5, 2.0],
        dir=list(_unit([-0.62, 0.47, -0.62])),
        diffuse=[0.2] * 3,
        specular=[0.1] * 3,
        castshadow=False,
    )
    try:
        return spec.compile()
    except Exception as exc:
        raise ModelError(f"cannot compile the scene for rendering: {exc}") from exc


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    """The body ``root`` and every body below it."""
    found = {root}
    for b in range(root + 1, model.nbody):  # MuJoCo numbers parents before children
        if int(model.body_parentid[b]) in found:
            found.add(b)
    return found


def _unit(v: Sequence[float]) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class Link:
    """F_r on the inserted link: body name, point [m] and rotation in the body frame."""

    body: str
    point: np.ndarray
    rotation: np.ndarray

    @classmethod
    def of(cls, link: Any) -> Link:
        """From a Link, an insertion constraint (``body``, ``point``, ``rotation``) or a
        tuple (body, point[, rotation])."""
        if isinstance(link, Link):
            return link
        if isinstance(link, tuple):
            body, point, *rest = link
            rotation = rest[0] if rest else np.eye(3)
        else:
            body, point, rotation = link.body, link.point, link.rotation
        point = np.asarray(point, dtype=float).reshape(3)
        rotation = np.asarray(rotation, dtype=float).reshape(3, 3)
        return cls(str(body), point, rotation)


def _source(source: Any, link: Any) -> tuple[str | None, mujoco.MjModel | None, Link | None]:
    """(MJCF text or None, compiled model or None, link or None) of what to draw."""
    from cjik.sim.log import RunLog

    found = None if link is None else Link.of(link)
    if isinstance(source, RunLog):
        if found is None and source.insertion_body:
            found = Link(
                source.insertion_body,
                np.asarray(source.insertion_point, dtype=float),
                np.asarray(source.insertion_rotation, dtype=float),
            )
        return source.scene, None, found
    if isinstance(source, Scene):
        return source.xml, None, found
    if isinstance(source, str):
        return source, None, found
    if isinstance(source, mujoco.MjModel):
        return None, source, found
    raise InvalidInputError(
        f"cannot draw a {type(source).__name__}: pass a Scene, a RunLog, MJCF text or an MjModel"
    )


# --------------------------------------------------------------------------- drawing


class SceneRenderer:
    """Draws one scene at many postures (one model, one data, one OpenGL context).

    Args:
        source: a :class:`Scene`, a :class:`RunLog` (its ``scene`` MJCF and insertion
            metadata), MJCF text, or a compiled ``MjModel`` (drawn as is, without the
            ground, sky and lights :func:`decorate` adds).
        width, height: picture size [pixels].
        link: F_r for the link axis (a :class:`Link`, an insertion constraint or a tuple
            (body, point, rotation)); a RunLog's own by default. None: no link axis.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self, source: Source, width: int = 960, height: int = 600, *, link: Any = None
    ) -> None:
        width, height = _size(width, "width"), _size(height, "height")
        xml, model, self.link = _source(source, link)
        self.model = decorate(xml, width, height) if model is None else model
        self.data = mujoco.MjData(self.model)
        self.width, self.height = width, height
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, OPENING_SITE)
        self._body = -1
        if self.link is not None:
            self._body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.link.body)
            if self._body < 0:
                raise ModelError(f"the scene has no body {self.link.body!r} (the inserted link)")
        self._robot = robot_geoms(self.model)
        self._see_through = np.zeros(self.model.ngeom, dtype=bool)
        if self._body >= 0:  # the inserted link, its parent and what hangs below it
            parent = int(self.model.body_parentid[self._body])
            near = {parent, *_subtree(self.model, self._body)}
            self._see_through[[g for g in self._robot if self.model.geom_bodyid[g] in near]] = True
        else:
            self._see_through[self._robot] = True
        plate = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, PLATE_BODY)
        self._plate = self.model.geom_bodyid == plate if plate >= 0 else np.zeros(0, bool)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 1
        self._option.sitegroup[:] = 0  # the overlay draws the opening; no site balls
        self._renderer = make_renderer(self.model, width, height)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- posture and geometry

    def set_q(self, q: npt.ArrayLike) -> None:
        """Put the robot at q (the scene's qpos) and compute the poses (mj_kinematics, and
        mj_camlight for the lights)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.model.nq,) or not np.all(np.isfinite(q)):
            raise InvalidInputError(
                f"q must be {self.model.nq} finite joint positions, got shape {q.shape}"
            )
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def opening(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(centre o, plate axes: columns u, v, n) from the ``opening_centre`` site."""
        if self._site < 0:
            return None
        return (
            self.data.site_xpos[self._site].copy(),
            self.data.site_xmat[self._site].reshape(3, 3).copy(),
        )

    def link_axis(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(F_r's position p_r, the link axis direction: F_r's z) at the current q."""
        if self.link is None:
            return None
        R = self.data.xmat[self._body].reshape(3, 3)
        p = self.data.xpos[self._body] + R @ self.link.point
        return p, (R @ self.link.rotation)[:, 2]

    def axis_distance(self) -> float:
        """Distance of the opening's centre from the link axis [m] (NaN if unknown)."""
        opening, axis = self.opening(), self.link_axis()
        if opening is None or axis is None:
            return float("nan")
        off = opening[0] - axis[0]
        return float(np.linalg.norm(off - (off @ axis[1]) * axis[1]))

    def link_tilt(self, q: npt.ArrayLike | None = None) -> float:
        """Angle between the link axis and the plate's normal [deg] at q (or the current
        posture); NaN without a link or an opening."""
        if q is not None:
            self.set_q(q)
        opening, axis = self.opening(), self.link_axis()
        if opening is None or axis is None:
            return float("nan")
        z, n = axis[1], opening[1][:, 2]
        return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(z, n)), abs(z @ n))))

    # ---------------------------------------------------------------- cameras

    def camera(self, view: str) -> mujoco.MjvCamera:
        """The free camera of ``view`` (:data:`VIEWS`) at the current posture."""
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        opening = self.opening()
        if view == "scene":
            self._scene_camera(cam, opening)
        elif view == "opening":
            if opening is None:
                raise ModelError(f"the scene has no {OPENING_SITE!r} site: no opening to show")
            self._opening_camera(cam, *opening)
        else:
            raise InvalidInputError(f"unknown view {view!r}; valid views: {', '.join(VIEWS)}")
        return cam

    def _scene_camera(self, cam: mujoco.MjvCamera, opening: Any) -> None:
        """From the robot's side of the plate, 55° off its normal, turned towards +u: the
        plate's face with the hole, the arm reaching into it and the conveyor beyond."""
        if opening is None:
            mujoco.mjv_defaultFreeCamera(self.model, cam)
            return
        o, axes = opening
        centre, radius = self._extent(o)
        side = self._robot_side(o, axes[:, 2], centre)
        u, v, n = axes[:, 0], axes[:, 1], side * axes[:, 2]
        phi, theta = np.radians(_SCENE_TURN), np.radians(_SCENE_TILT)
        w = np.cos(phi) * u + np.sin(phi) * v
        _aim(cam, np.cos(theta) * n + np.sin(theta) * w)
        cam.lookat[:] = (1 - _SCENE_PULL) * centre + _SCENE_PULL * o
        cam.lookat[2] -= _SCENE_DROP * radius  # less sky, more ground
        half_fov = np.radians(float(self.model.vis.global_.fovy)) / 2
        cam.distance = _SCENE_FIT * radius / np.sin(half_fov)

    def _extent(self, o: np.ndarray) -> tuple[np.ndarray, float]:
        """Centre and radius of a ball around the robot's geoms and the port plate."""
        pos = self.data.geom_xpos[self._robot]
        reach = self.model.geom_rbound[self._robot]
        lo = np.vstack([pos - reach[:, None], o[None, :] - _PLATE_MARGIN])
        hi = np.vstack([pos + reach[:, None], o[None, :] + _PLATE_MARGIN])
        centre = 0.5 * (lo.min(axis=0) + hi.max(axis=0))
        radius = float(np.max(np.linalg.norm(np.vstack([lo, hi]) - centre, axis=1)))
        return centre, radius

    def _robot_side(self, o: np.ndarray, n: np.ndarray, fallback: np.ndarray) -> float:
        """+1 if the robot (the inserted link's parent) is on the +n side of the plate."""
        if self._body >= 0:
            fallback = self.data.xpos[int(self.model.body_parentid[self._body])]
        return 1.0 if (fallback - o) @ n >= 0 else -1.0

    def _opening_camera(self, cam: mujoco.MjvCamera, o: np.ndarray, axes: np.ndarray) -> None:
        """At o from the robot's side, 45° off the plate's normal, from above."""
        robot = self.data.geom_xpos[self._robot] if self._robot.size else o[None, :]
        n = self._robot_side(o, axes[:, 2], robot.mean(axis=0)) * axes[:, 2]
        aim_at_opening(cam, o, n, axes[:, 0])

    # ---------------------------------------------------------------- overlay

    def _add(self, type_: int, rgba: np.ndarray, label: str = "") -> mujoco.MjvGeom | None:
        scn = self._renderer.scene
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, type_, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        if label:
            g.label = label
        scn.ngeom += 1
        return g

    def _segment(self, a: np.ndarray, b: np.ndarray, width: float, rgba: np.ndarray) -> None:
        g = self._add(mujoco.mjtGeom.mjGEOM_CAPSULE, rgba)
        if g is not None:
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, a, b)

    def _ball(self, p: np.ndarray, radius: float, rgba: np.ndarray, label: str = "") -> None:
        g = self._add(mujoco.mjtGeom.mjGEOM_SPHERE, rgba, label)
        if g is not None:
            g.size[:] = radius
            g.pos[:] = p

    def _marks(self, scale: float, labels: bool) -> None:
        """The opening's centre o and the plate's normal through it (green), the link axis
        (red) and the perpendicular from o to it (yellow, when longer than 0.1 mm)."""
        opening, axis = self.opening(), self.link_axis()
        side = 1.0
        if opening is not None:
            o, axes = opening
            side = self._robot_side(o, axes[:, 2], o)
            n = side * axes[:, 2]
            self._segment(o - _NORMAL_HALF * n, o + _NORMAL_HALF * n, 0.0015 * scale, _GREEN)
            self._ball(o, 0.006 * scale, _GREEN, "  o" if labels else "")
            self._ball(
                o - _NORMAL_HALF * n, 0.003 * scale, _GREEN, "  plate normal" if labels else ""
            )
        if axis is not None:
            p, z = axis
            if opening is not None and (z @ n) < 0:
                z = -z  # the end drawn first is on the robot's side
            self._segment(p - _AXIS_HALF * z, p + _AXIS_HALF * z, 0.002 * scale, _RED)
            self._ball(p + _AXIS_HALF * z, 0.004 * scale, _RED, "  link axis" if labels else "")
            if opening is not None:
                o = opening[0]
                foot = p + ((o - p) @ z) * z
                d = float(np.linalg.norm(o - foot))
                if d > 1e-4:
                    self._segment(o, foot, 0.0015 * scale, _YELLOW)
                    text = f"  axis distance {1e3 * d:.1f} mm" if labels else ""
                    self._ball(foot, 0.003 * scale, _YELLOW, text)

    def _separate_plate(self) -> None:
        """Give the plate's boxes slightly different thicknesses (drawn only).

        The boxes overlap with coplanar faces; with shadows, MuJoCo lights the scene in
        several passes and coplanar faces z-fight into speckles.
        """
        scn = self._renderer.scene
        k = 0
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and self._plate[g.objid]:
                g.size[2] *= 1.0 + 0.002 * k
                k += 1

    def _translucent_robot(self) -> None:
        """See through the geoms around the inserted link (the whole robot without one)."""
        scn = self._renderer.scene
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and self._see_through[g.objid]:
                g.rgba[3] = _TRANSLUCENT
                g.transparent = 1

    # ---------------------------------------------------------------- pictures

    def render(
        self,
        q: npt.ArrayLike,
        view: str = "scene",
        *,
        marks: bool | None = None,
        camera: mujoco.MjvCamera | None = None,
    ) -> np.ndarray:
        """The picture (height, width, 3) uint8 of the scene at q from ``view``.

        Args:
            marks: draw the opening's centre, the plate's normal, the link axis and the
                axis distance (labelled); None: in the close-up only.
            camera: this camera instead of the view's own, which follows the posture
                (a video keeps the first frame's).
        """
        self.set_q(q)
        if view not in VIEWS:
            raise InvalidInputError(f"unknown view {view!r}; valid views: {', '.join(VIEWS)}")
        cam = self.camera(view) if camera is None else camera
        self._renderer.update_scene(self.data, cam, self._option)
        if self._plate.any():
            self._separate_plate()
        if view == "opening":
            self._translucent_robot()
        show = view == "opening" if marks is None else marks
        if show:
            self._marks(1.0 if view == "opening" else 2.5, labels=view == "opening")
        return self._renderer.render()


def aim_at_opening(
    cam: mujoco.MjvCamera, o: np.ndarray, n: np.ndarray, fallback: np.ndarray
) -> None:
    """The opening view: the camera looks at o from the side ``n`` (the plate's unit normal
    towards the robot), 45° off it towards the world's up, 0.6 m away (``fallback``: a
    direction in the plate, used when n is vertical)."""
    up = np.array([0.0, 0.0, 1.0])
    w = up - (up @ n) * n
    w = w / np.linalg.norm(w) if np.linalg.norm(w) > 1e-6 else fallback
    theta = np.radians(_OPENING_TILT)
    _aim(cam, np.cos(theta) * n + np.sin(theta) * w)
    cam.lookat[:] = o
    cam.distance = _OPENING_DISTANCE


def _aim(cam: mujoco.MjvCamera, toward: np.ndarray) -> None:
    """Point the free camera so that it sits along ``toward`` (unit, lookat -> camera)."""
    f = -toward / np.linalg.norm(toward)
    cam.azimuth = float(np.degrees(np.arctan2(f[1], f[0])))
    cam.elevation = float(np.degrees(np.arcsin(np.clip(f[2], -1.0, 1.0))))


def render_scene(
    source: Source,
    q: npt.ArrayLike,
    camera: str = "scene",
    width: int = 960,
    height: int = 600,
    *,
    link: Any = None,
    marks: bool | None = None,
) -> np.ndarray:
    """One picture (height, width, 3) uint8 of ``source`` at q from the view ``camera``.

    See :class:`SceneRenderer` for ``source`` and ``link``; :data:`VIEWS` for the views.

    Raises:
        RenderError: no OpenGL context (the message says what to install).
        InvalidInputError: bad q, size or view name.
    """
    with SceneRenderer(source, width, height, link=link) as r:
        return r.render(q, camera, marks=marks)


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an (H, W, 3) uint8 picture as PNG (Pillow if present, else matplotlib)."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.dtype != np.uint8:
        raise InvalidInputError(
            f"expected an (H, W, 3) uint8 picture, got {image.shape} {image.dtype}"
        )
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            from PIL import Image
        except ImportError:
            plt_image = require("matplotlib.image", "sim", "saving pictures")
            plt_image.imsave(path, image, format="png")
        else:
            Image.fromarray(image).save(path, format="PNG", optimize=True)
    except OSError as exc:
        raise CjikError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return path


# --------------------------------------------------------------------------- video


def _frames(log: RunLog, fps: float, frames: int | None) -> np.ndarray:
    """Times at which to draw the log (real time at ``fps``, or ``frames`` evenly spaced)."""
    t = np.asarray(log.t, dtype=float)
    if t.size == 0:
        raise InvalidInputError("the run log has no samples")
    if frames is not None:
        if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
            raise InvalidInputError(f"frames must be an int >= 1, got {frames!r}")
        return np.linspace(t[0], t[-1], int(frames))
    return np.arange(t[0], t[-1] + 0.5 / fps, 1.0 / fps)


def interpolate_q(log: RunLog, times: Sequence[float]) -> np.ndarray:
    """The logged joint positions at ``times`` (linear between samples; all joints are
    revolute or slide, so q interpolates as a vector)."""
    t = np.asarray(log.t, dtype=float)
    q = np.asarray(log.q, dtype=float)
    return np.column_stack([np.interp(times, t, q[:, j]) for j in range(q.shape[1])])


def video(
    log: RunLog,
    path: str | Path,
    fps: float = 30,
    view: str = "scene",
    *,
    width: int = 640,
    height: int = 400,
    frames: int | None = None,
    marks: bool | None = None,
    progress: bool = False,
) -> Path:
    """Replay ``log``'s q kinematically and write an H.264 MP4 to ``path``.

    Args:
        fps: frames per second of the file; the run plays in real time.
        view: one of :data:`VIEWS`.
        width, height: frame size [pixels] (even numbers: H.264's 4:2:0 needs them).
        frames: draw exactly this many frames, evenly spaced over the run, instead of
            real time (a short preview).
        progress: a tqdm bar of the frames on stderr (shown on a terminal only; a frame
            costs about 0.1 s on Mesa's software renderer: minutes for a long run).

    Raises:
        MissingExtraError: imageio-ffmpeg is not installed (``pip install "cjik[sim]"``).
        RenderError: no OpenGL context, or ffmpeg failed.
    """
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and 1 <= fps <= 240):
        raise InvalidInputError(f"fps must be in [1, 240], got {fps!r}")
    if view not in VIEWS:
        raise InvalidInputError(f"unknown view {view!r}; valid views: {', '.join(VIEWS)}")
    for value, name in ((width, "width"), (height, "height")):
        if _size(value, name) % 2:
            raise InvalidInputError(f"video {name} must be even (H.264 4:2:0), got {value}")
    ffmpeg = require("imageio_ffmpeg", "sim", "cjik.sim.render.video (MP4 encoding)")
    times = _frames(log, float(fps), frames)
    qs = interpolate_q(log, times)
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CjikError(f"cannot write {path}: {exc.strerror or exc}") from exc
    with SceneRenderer(log, width, height) as r:
        writer = ffmpeg.write_frames(
            str(path),
            (width, height),
            fps=float(fps),
            codec="libx264",
            pix_fmt_out="yuv420p",
            quality=7,
            macro_block_size=2,
            ffmpeg_log_level="error",
        )
        r.set_q(qs[0])
        camera = r.camera(view)  # one camera for the whole video
        try:
            writer.send(None)  # start ffmpeg
            from tqdm import tqdm  # (the [sim] extra, as mujoco's renderer)

            bar = tqdm(
                qs, desc=f"video {path.name}", unit="frame", leave=False, file=sys.stderr,
                disable=None if progress else True,  # None: off when stderr is no terminal
            )  # fmt: skip
            for q in bar:
                frame = r.render(q, view, marks=marks, camera=camera)
                writer.send(np.ascontiguousarray(frame))
        except (OSError, RuntimeError) as exc:
            raise RenderError(
                f"ffmpeg (imageio-ffmpeg) could not write {path}: {exc}; if ffmpeg is missing, "
                'reinstall it with: pip install --force-reinstall "cjik[sim]"'
            ) from exc
        finally:
            with contextlib.suppress(OSError, RuntimeError):
                writer.close()
    return path
