"""The teleoperation loop in MuJoCo's passive viewer, paced to real time.

The opening's centre (red), the link axis through F_r (yellow) and the reference pose the
controller tracks (green) are drawn into the viewer's scene; an overlay shows the
controller's state, the solver's status, the opening's distance from the link axis,
σ_min(J_r) and the speed scale. Keys (a :class:`cjik.teleop.devices.KeyboardDevice`): W/S,
A/D, R/F move along x, y, z; I/K, J/L, U/O turn about them; space toggles the deadman.
The mouse (a :class:`cjik.teleop.devices.MouseDevice`): double-click the blue target sphere
at the tool, then Ctrl + right-drag moves it and Ctrl + left-drag turns it; the arm
follows it as a pose goal.
Closing the window ends the run; the log holds what ran.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from cjik.sim.log import RunLog
from cjik.sim.teleop import TeleopLoop
from cjik.teleop.devices import Device, KeyboardDevice

_RED, _YELLOW, _GREEN = (1.0, 0.15, 0.1, 0.9), (1.0, 0.85, 0.1, 0.9), (0.1, 0.9, 0.2, 0.7)


def run_in_viewer(loop: TeleopLoop, device: Device, realtime: bool = True) -> RunLog:
    """Run ``loop`` with the viewer open (``realtime``: sleep to keep simulated = wall time)."""
    import mujoco.viewer

    state: dict[str, object] = {}
    key = device.key if isinstance(device, KeyboardDevice) else None
    start = time.perf_counter()

    def on_step(k: int, t: float, data: mujoco.MjData) -> bool:
        viewer = state.get("viewer")
        if viewer is None:
            viewer = state["viewer"] = mujoco.viewer.launch_passive(
                loop.scene.model, data, key_callback=key
            )
        if not viewer.is_running():
            return False
        with viewer.lock():
            _draw(viewer.user_scn, loop)
        viewer.set_texts(_overlay(loop))  # (takes the viewer's lock itself)
        viewer.sync()
        if realtime:
            lag = t + loop.period - (time.perf_counter() - start)
            if lag > 0:
                time.sleep(lag)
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


def _overlay(loop: TeleopLoop) -> tuple[int, int, str, str]:
    step = loop.last_step
    if step is None:
        return (mujoco.mjtFontScale.mjFONTSCALE_150, mujoco.mjtGridPos.mjGRID_TOPLEFT, "cjik", "")
    sigma = step.solution.sigma_min if step.solution is not None else float("nan")
    labels = "state\nsolver\naxis distance\nσ_min(J_r)\nspeed scale\n" + (
        "note" if step.message else ""
    )
    values = (
        f"{step.state.value}\n{step.status.value if step.status else '–'}\n"
        f"{1e3 * step.axis_distance:.4f} mm\n{sigma:.3g}\n{step.scale:.2f}\n"
        + (step.message[:60] if step.message else "")
    )
    return (mujoco.mjtFontScale.mjFONTSCALE_150, mujoco.mjtGridPos.mjGRID_TOPLEFT, labels, values)
