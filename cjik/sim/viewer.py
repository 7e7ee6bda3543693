"""The teleoperation loop in MuJoCo's passive viewer, paced to real time: a developer's
window onto a teleoperated run, not an operator's console.

The opening's centre (red), the link axis through F_r (yellow) and the reference pose the
controller tracks (green) are drawn into the viewer's scene; the camera starts on the
opening (the "opening" view of :mod:`cjik.sim.render`); an overlay shows the controller's
state, the deadman, the solver's status and why the arm slows down or stops, the opening's
distance from the link axis, sigma_min(J_r), the speed scale and the real-time factor, and
says when the run falls behind real time (software OpenGL under a virtual X server renders
far slower than the physics). The viewer's own keys stay MuJoCo's (W wireframe, D, I, ...):
cjik binds no key here — the keyboard drives the arm in the browser console
(``cjik console``), whose keys work while held. The mouse (a
:class:`cjik.teleop.devices.MouseDevice`): double-click the blue target sphere at the tool,
then Ctrl + right-drag moves it and Ctrl + left-drag turns it; the arm follows it as a pose
goal. Closing the window ends the run; the log holds what ran.
"""

from __future__ import annotations

import sys
import time

import mujoco
import numpy as np

from cjik.sim.log import RunLog
from cjik.sim.render import aim_at_opening
from cjik.sim.scene import OPENING_SITE
from cjik.sim.teleop import TeleopLoop
from cjik.teleop.devices import Device
from cjik.teleop.reasons import why

_RED, _YELLOW, _GREEN = (1.0, 0.15, 0.1, 0.9), (1.0, 0.85, 0.1, 0.9), (0.1, 0.9, 0.2, 0.7)
#: below this real-time factor (over the last 2 s) the viewer says it falls behind
BEHIND = 0.9


class Pace:
    """Keeps simulated time on the wall clock and measures how far behind it falls."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.start = time.perf_counter()
        self.marks: list[tuple[float, float]] = []  # (wall, simulated) over the last 2 s
        self.warned = False

    def wait(self, t: float, realtime: bool) -> None:
        now = time.perf_counter()
        self.marks = [m for m in self.marks if m[0] > now - 2.0] + [(now, t)]
        if realtime:
            lag = t + self.period - (now - self.start)
            if lag > 0:
                time.sleep(lag)

    def factor(self) -> float:
        """Simulated over wall time over the last 2 s (NaN before there is a second)."""
        if len(self.marks) < 2:
            return float("nan")
        (w0, t0), (w1, t1) = self.marks[0], self.marks[-1]
        return (t1 - t0) / (w1 - w0) if w1 - w0 > 1.0 else float("nan")

    def behind(self) -> bool:
        return self.factor() < BEHIND


def opening_camera(loop: TeleopLoop, data: mujoco.MjData, cam: mujoco.MjvCamera) -> None:
    """Point the viewer's free camera at the opening, from the robot's side of the plate."""
    site = mujoco.mj_name2id(loop.scene.model, mujoco.mjtObj.mjOBJ_SITE, OPENING_SITE)
    if site < 0:
        return
    o = data.site_xpos[site].copy()
    axes = data.site_xmat[site].reshape(3, 3)
    n = axes[:, 2] if (data.xpos[1:].mean(axis=0) - o) @ axes[:, 2] >= 0 else -axes[:, 2]
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    aim_at_opening(cam, o, n, axes[:, 0])


def run_in_viewer(loop: TeleopLoop, device: Device, realtime: bool = True) -> RunLog:
    """Run ``loop`` with the viewer open (``realtime``: sleep to keep simulated = wall time;
    a run that cannot keep up says so, once on stderr and in the overlay)."""
    import mujoco.viewer

    state: dict[str, object] = {}
    pace = Pace(loop.period)

    def on_step(k: int, t: float, data: mujoco.MjData) -> bool:
        viewer = state.get("viewer")
        if viewer is None:
            viewer = state["viewer"] = mujoco.viewer.launch_passive(loop.scene.model, data)
            with viewer.lock():
                opening_camera(loop, data, viewer.cam)
        if not viewer.is_running():
            return False
        with viewer.lock():
            _draw(viewer.user_scn, loop)
        viewer.set_texts(_overlay(loop, pace))  # (takes the viewer's lock itself)
        viewer.sync()
        pace.wait(t, realtime)
        if realtime and pace.behind() and not pace.warned:
            pace.warned = True
            print(
                f"cjik: the viewer runs at {pace.factor():.2f}x real time (rendering is slower "
                "than the physics here); the run takes longer than its simulated time",
                file=sys.stderr,
            )
        return True

    try:
        return loop.run(on_step=on_step)
    finally:
        viewer = state.get("viewer")
        if viewer is not None:
            viewer.close()


def _draw(scn: mujoco.MjvScene, loop: TeleopLoop) -> None:
    """Opening, link axis and reference into the viewer's user scene."""
    scn.ngeom = 0
    c, tel = loop.constraint, loop.teleop
    if c.opening is None or loop.last_step is None:
        return
    q = loop.last_q
    pose = c.pose(q)
    axis = pose.rotation[:, 2]
    _add(scn, mujoco.mjtGeom.mjGEOM_SPHERE, [0.006, 0, 0], c.opening, _RED)
    geom = _next(scn)
    if geom is not None:
        mujoco.mjv_connector(
            geom, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.002,
            pose.translation - 0.12 * axis, pose.translation + 0.12 * axis,
        )  # fmt: skip
        geom.rgba[:] = _YELLOW
    _add(scn, mujoco.mjtGeom.mjGEOM_SPHERE, [0.008, 0, 0], tel.reference.translation, _GREEN)


def _next(scn: mujoco.MjvScene) -> mujoco.MjvGeom | None:
    if scn.ngeom >= scn.maxgeom:
        return None
    scn.ngeom += 1
    return scn.geoms[scn.ngeom - 1]


def _add(scn: mujoco.MjvScene, kind: int, size: list[float], pos: np.ndarray, rgba) -> None:  # type: ignore[no-untyped-def]
    geom = _next(scn)
    if geom is not None:
        mujoco.mjv_initGeom(
            geom, kind, np.asarray(size, float), np.asarray(pos, float), np.eye(3).ravel(),
            np.asarray(rgba, np.float32),
        )  # fmt: skip


def overlay_lines(loop: TeleopLoop, factor: float = float("nan")) -> list[tuple[str, str]]:
    """(label, value) rows of what the operator needs: state, deadman, solver status, why
    it slows or stops, axis distance, sigma_min(J_r), speed scale, real-time factor (ASCII:
    MuJoCo's overlay font has no Greek letters)."""
    step = loop.last_step
    if step is None:
        return [("state", "starting")]
    sigma = step.solution.sigma_min if step.solution is not None else float("nan")
    rows = [
        ("state", step.state.value),
        ("deadman", "held" if loop.teleop.deadman else "released"),
        ("solver", step.status.value if step.status else "-"),
        ("why", (why(step.limits, step.message) or "-")[:70]),
        ("axis distance", f"{1e3 * step.axis_distance:.4f} mm"),
        ("sigma_min(J_r)", f"{sigma:.3g}" if np.isfinite(sigma) else "-"),
        ("speed scale", f"{step.scale:.2f}"),
    ]
    if np.isfinite(factor):
        rows.append(("real time", f"{factor:.2f}x" + ("  BEHIND" if factor < BEHIND else "")))
    return rows


def _overlay(loop: TeleopLoop, pace: Pace) -> tuple[int, int, str, str]:
    rows = overlay_lines(loop, pace.factor())
    labels = "\n".join(label for label, _ in rows)
    values = "\n".join(value for _, value in rows)
    return (mujoco.mjtFontScale.mjFONTSCALE_150, mujoco.mjtGridPos.mjGRID_TOPLEFT, labels, values)


def operator_picture(loop: TeleopLoop, q: np.ndarray, width: int = 960, height: int = 600):  # type: ignore[no-untyped-def]
    """What the operator sees at the end of a run: the opening view at q (offscreen, the
    link axis and the opening marked) with the overlay's rows written on it; (H, W, 3) uint8.

    Raises:
        RenderError: no offscreen OpenGL context (the message says what to install).
    """
    from PIL import Image, ImageDraw, ImageFont

    from cjik.sim.render import render_scene

    image = Image.fromarray(
        render_scene(loop.scene, q, "opening", width, height, link=loop.constraint)
    )
    draw = ImageDraw.Draw(image, "RGBA")
    font = ImageFont.load_default(size=max(12, height // 36))
    rows = overlay_lines(loop)
    line = int(font.size * 1.35)
    box = (8, 8, 8 + int(font.size * 26), 16 + line * len(rows))
    draw.rectangle(box, fill=(0, 0, 0, 150))
    for i, (label, value) in enumerate(rows):
        y = 12 + i * line
        draw.text((14, y), label, font=font, fill=(200, 200, 200, 255))
        draw.text((14 + int(font.size * 9), y), value, font=font, fill=(255, 230, 80, 255))
    return np.asarray(image.convert("RGB"))
