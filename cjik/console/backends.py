"""Where the console's commands go, and what it shows back.

- :class:`SimBackend` (``--sim``): the task's MuJoCo scene and :class:`cjik.Teleop` in this
  process (:class:`cjik.sim.teleop.TeleopLoop`, MuJoCo physics as ``cjik run``), paced to
  real time; when the machine cannot keep up, the status says so (the real-time factor).
- :class:`BridgeBackend` (``--domain N``): an operator of ``cjik bridge`` over DDS — twists
  and the deadman out on the bridge's topics, ``/cjik/status`` in, the robot drawn from
  ``/joint_states``.

Both give the page a :meth:`snapshot` (the bodies' poses and the status an operator needs)
and take the page's inputs through their :class:`cjik.console.operator.ConsoleInput`.

**Contact.** With contact sensing (a task's ``[sensing]``; the bridge's) the status carries
``contact`` (:func:`contact_status`: the estimated force [N], its direction in the plate
[deg], whether the detector still feels it, the reaction's state, how far the opening was
moved; null without a contact), and ``state`` is ``contact`` while the reaction backs the
link off the rim and holds. The page's Reset then resumes, as the operator's reset does
elsewhere: :class:`SimBackend` calls :meth:`cjik.Teleop.reset` at the last measured q
between two control steps; :class:`cjik.console.bridge.BridgeBackend` publishes one True
on the bridge's reset topic. Without a contact, Reset clears the emergency stop (and, with
``--sim``, a supervisor stop) only.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any

import mujoco
import numpy as np

from cjik.console.geometry import describe, poses
from cjik.console.operator import ConsoleInput
from cjik.constraints.opening import default_segment
from cjik.exceptions import ConstraintDefinitionError
from cjik.experiments.taskfile import Task
from cjik.experiments.teleop import teleop_loop
from cjik.sim.teleop import TeleopLoop
from cjik.teleop.controller import Contact, State
from cjik.teleop.reasons import why

#: below this real-time factor (over the last second) the page says the sim falls behind
BEHIND = 0.95


def input_status(device: ConsoleInput) -> dict[str, Any]:
    """The page's side of a status: deadman (as held now), e-stop, jog keys, frame, and the
    longest wait between the page's messages over the last second [ms]."""
    deadman, keys = device.held()
    return {
        "deadman": deadman,
        "estop": device.estop,
        "jog": sorted(keys),
        "frame": device.frame,
        "input_gap_ms": json_number(device.largest_gap() * 1e3, 1),
    }


def json_number(x: float, digits: int = 6) -> float | None:
    """A number for strict JSON (None for NaN or infinity)."""
    return round(float(x), digits) if math.isfinite(x) else None


def contact_status(
    detected: bool, force: float, direction_deg: float, reaction: str, moved_mm: float
) -> dict[str, Any]:
    """The status's ``contact`` (strict JSON): ``detected`` (the detector feels it now),
    ``force_n`` (the estimated lateral force [N]), ``direction_deg`` (its direction in the
    plate, from u towards v [deg]), ``reaction`` (:data:`cjik.sensing.reaction.STATES`:
    ``backing_off``, ``holding``, ``reregistering``...; None without a reaction) and
    ``opening_moved_mm`` (how far the reaction moved the believed opening [mm])."""
    return {
        "detected": bool(detected),
        "force_n": json_number(force, 4),
        "direction_deg": json_number(direction_deg, 2),
        "reaction": reaction or None,
        "opening_moved_mm": json_number(moved_mm, 4),
    }


def teleop_contact(contact: Contact | None) -> dict[str, Any] | None:
    """:func:`contact_status` of a :attr:`cjik.teleop.TeleopStep.contact` (None: none)."""
    if contact is None:
        return None
    return contact_status(
        contact.detected, contact.magnitude, math.degrees(contact.direction), contact.reaction,
        1e3 * contact.opening_moved,
    )  # fmt: skip


class SimBackend:
    """The task's scene under the console's control, at real time, in a thread.

    Args:
        task: the task (scene, robot, start posture, solver).
        duration: the session's length [s] of simulated time (the loop stops by itself).
        solver: a solver name (default: the task's).
        realtime: pace to the wall clock (False: as fast as it can, for tests).
    """

    def __init__(
        self, task: Task, duration: float = 3600.0, solver: str | None = None,
        realtime: bool = True,
    ) -> None:  # fmt: skip
        self.input = ConsoleInput()
        self.loop: TeleopLoop = teleop_loop(task, self.input, solver=solver, duration=duration)
        self.realtime = realtime
        self.task = task.name
        self._lock = threading.Lock()
        self._snapshot: dict[str, Any] = {}
        self._requests: deque[str] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wall: deque[tuple[float, float]] = deque(maxlen=41)  # (wall, sim) over ~1 s
        self.model = self.loop.scene.model
        self.geometry = describe(self.model)
        robot, c = self.loop.robot, self.loop.constraint
        try:
            self._segment: tuple[np.ndarray, np.ndarray] | None = default_segment(robot, c.body)
        except ConstraintDefinitionError:
            self._segment = None
        data = mujoco.MjData(self.model)
        data.qpos[self.loop.scene.qpos_index] = self.loop.q0
        mujoco.mj_kinematics(self.model, data)
        self._publish(0.0, data)
        self.done = threading.Event()

    # -- the page's actions (done between two control steps, in the loop's thread) -------
    def request(self, action: str) -> None:
        """``"reset"``: clear the emergency stop; after a supervisor stop, engage again (the
        opening kept); in a contact hold, resume (:meth:`cjik.Teleop.reset` at the last
        measured q: following again, the opening where the reaction moved it)."""
        self._requests.append(action)

    def _apply_requests(self) -> None:
        while self._requests:
            action = self._requests.popleft()
            if action == "reset":
                self.input.reset_stop()
                tel, c = self.loop.teleop, self.loop.constraint
                if tel.state is State.STOPPED and c.opening is not None:
                    tel.reset(self.loop.last_q, opening=np.array(c.opening))
                elif tel.state is State.CONTACT:
                    # the operator's reset (no opening: the reaction's moved opening and
                    # the sensing are kept), as the bridge does on /cjik/reset
                    tel.reset(self.loop.last_q)

    # -- the loop ---------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="cjik-console-sim", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def _run(self) -> None:
        start = time.perf_counter()

        def on_step(k: int, t: float, data: mujoco.MjData) -> bool:
            if self._stop.is_set():
                return False
            self._apply_requests()
            self.loop.frame = self.input.frame  # the page's frame from the next command on
            now = time.perf_counter()
            self._wall.append((now, t))
            self._publish(t, data)
            if self.realtime:
                lag = start + t + self.loop.period - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
            return True

        try:
            self.log = self.loop.run(on_step=on_step)
        finally:
            self.done.set()

    def realtime_factor(self) -> float:
        """Simulated over wall time over the last second (NaN before there is one)."""
        if len(self._wall) < 2:
            return math.nan
        (w0, t0), (w1, t1) = self._wall[0], self._wall[-1]
        return (t1 - t0) / (w1 - w0) if w1 > w0 else math.nan

    def _publish(self, t: float, data: mujoco.MjData) -> None:
        loop, step = self.loop, self.loop.last_step
        robot, c = loop.robot, loop.constraint
        q = loop.last_q
        status: dict[str, Any] = {
            "t": round(t, 4),
            "state": "idle" if step is None else step.state.value,
            **input_status(self.input),
            "solver_status": None if step is None or step.status is None else step.status.value,
            "message": "" if step is None else why(step.limits, step.message),
            "scale": None if step is None else json_number(step.scale, 4),
            "axis_distance_mm": None if step is None else json_number(step.axis_distance * 1e3, 5),
            "sigma_min": None,
            "limit_use": None,
            "limit_joint": None,
            "real_time_factor": json_number(self.realtime_factor(), 3),
            "speed": None if step is None else json_number(float(np.max(np.abs(step.qdot))), 6),
            # the tool's true position: MuJoCo's, not the controller's model
            "ee_position": json_vector(data.site(robot.ee_site).xpos),
            "contact": None if step is None else teleop_contact(step.contact),
        }
        if step is not None and step.solution is not None:
            status["sigma_min"] = json_number(step.solution.sigma_min, 5)
        if step is not None:
            use = np.abs(step.qdot) / np.asarray(robot.velocity_limits)
            j = int(np.argmax(use))
            status["limit_use"] = json_number(float(use[j]), 4)
            status["limit_joint"] = robot.joint_names[j]
        rtf = status["real_time_factor"]
        status["behind"] = bool(
            self.realtime and rtf is not None and len(self._wall) > 20 and rtf < BEHIND
        )
        markers: dict[str, Any] = {}
        if c.opening is not None:
            pose = c.pose(q)
            axis = pose.rotation[:, 2]
            markers = {
                "opening": json_vector(c.opening),
                "fr": json_vector(pose.translation),
                "axis": [
                    json_vector(pose.translation - 0.15 * axis),
                    json_vector(pose.translation + 0.15 * axis),
                ],  # fmt: skip
                "target": _pose_list(loop.teleop.reference) if step is not None else None,
            }
            if self._segment is not None:
                start, end = self._segment
                length = float(np.linalg.norm(end - start))
                o_body = c.placement.act(pose.actInv(c.opening))  # the opening, body frame
                depth = float((end - start) @ (o_body - start) / length)
                status["depth_mm"] = json_number(depth * 1e3, 2)
                status["segment_mm"] = json_number(length * 1e3, 2)
        snapshot = {"type": "frame", "poses": poses(data), "status": status, "markers": markers}
        with self._lock:
            self._snapshot = snapshot

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return self._snapshot

    def describe(self) -> dict[str, Any]:
        return {"type": "scene", "task": self.task, "backend": "sim", **self.geometry}


def json_vector(v: np.ndarray) -> list[float | None]:
    return [json_number(x) for x in np.asarray(v, dtype=float)]


def _pose_list(pose: Any) -> dict[str, list[float | None]]:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(pose.rotation, dtype=float).ravel())
    return {"position": json_vector(pose.translation), "quaternion": json_vector(quat)}
