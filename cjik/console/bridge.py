"""The console as an operator of ``cjik bridge`` over DDS (``cjik console --domain N``).

The page's inputs (:class:`cjik.console.operator.ConsoleInput`) go out as the bridge takes
them — :class:`cjik.ros.operator.Operator`: TwistStamped on ``/cjik/twist`` (its frame the
page's) and the Bool deadman on ``/cjik/enable``, at 40 Hz — and the bridge's
``/cjik/status`` (state, solver status, axis distance, σ_min, scale, the reason, and with
contact sensing the contact: its force, direction, whether it is still felt, the
reaction's state) comes back to the page. The page's Reset while the bridge reports
``contact`` publishes one True on ``/cjik/reset`` (the bridge resumes from the contact
hold); otherwise it clears the page's emergency stop only. The robot is drawn from
``/joint_states`` in the task's scene (the four flipper angles mapped to the flipper height
as the bridge does; MuJoCo's kinematics, no physics); the opening is the scene's. A pose dragged on the page is not sent (the bridge takes
twists). DDS stays on loopback unless a Cyclone DDS configuration is given.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import mujoco
import numpy as np

from cjik.console.backends import contact_status, input_status, json_number, json_vector
from cjik.console.geometry import describe, poses
from cjik.console.operator import ConsoleInput
from cjik.exceptions import InvalidInputError
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import Task
from cjik.ros import messages as m
from cjik.ros.bridge import BridgeConfig, flipper_height
from cjik.ros.messages import SENSOR_QOS
from cjik.ros.operator import Operator
from cjik.ros.transport import Participant, loopback_config
from cjik.teleop.controller import State


class BridgeBackend:
    """An operator of ``cjik bridge`` on DDS domain ``domain`` (module docstring).

    Args:
        task: the task the bridge runs (its robot and scene, to draw them).
        domain: the DDS domain.
        duration: the session's length [s] (the loop stops by itself).
        config: the bridge's configuration (topics, QoS, flipper joints); default the defaults.
        dds_config: Cyclone DDS XML; default: loopback only.
        rate: how often the page's inputs are published [Hz].
    """

    def __init__(
        self, task: Task, domain: int, duration: float = 3600.0,
        config: BridgeConfig | None = None, dds_config: str | None = None, rate: float = 40.0,
    ) -> None:  # fmt: skip
        self.input = ConsoleInput()
        self.task, self.duration, self.rate = task.name, duration, rate
        self.config = BridgeConfig() if config is None else config
        base = build_loop(task, mode="kinematic", duration=0.025)  # (the scene and robot only)
        self.robot, self.scene = base.robot, base.scene
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self.data.qpos[self.scene.qpos_index] = base.q0
        mujoco.mj_kinematics(self.model, self.data)
        self.geometry = describe(self.model)
        self.constraint = base.constraint
        self.q: np.ndarray | None = None
        self._participant = Participant(domain, dds_config or loopback_config())
        self.operator = Operator(self._participant, self.input, self.config, rate=rate)
        self._states = self._participant.subscriber(
            self.config.topics["joint_states"], m.JointState, SENSOR_QOS
        )
        self._lock = threading.Lock()
        self._snapshot: dict[str, Any] = {}
        self._stop = threading.Event()
        self.done = threading.Event()
        self._thread: threading.Thread | None = None
        self.rejected: list[str] = []
        self._publish(0.0)

    def describe(self) -> dict[str, Any]:
        return {"type": "scene", "task": self.task, "backend": "bridge", **self.geometry}

    def request(self, action: str) -> None:
        """``"reset"``: clear the emergency stop; while the bridge's last status says
        ``contact``, also ask it to resume (one True on its reset topic, published by the
        operator's next cycle). A supervisor stop is the bridge's to reset (it ignores a
        reset from the wire outside a contact hold)."""
        if action == "reset":
            self.input.reset_stop()
            if self.operator.status.values.get("state") == State.CONTACT.value:
                self.input.ask_reset()

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return self._snapshot

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="cjik-console-dds", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self._participant.close()

    # -- the loop -------------------------------------------------------------------------
    def _run(self) -> None:
        t0 = time.monotonic()
        period = 1.0 / self.rate
        try:
            for k in range(int(self.duration * self.rate) + 1):  # bounded in count and time
                if self._stop.is_set():
                    break
                now = time.monotonic() - t0
                self.operator.frame = self.input.frame
                self.operator.spin_once(now)
                self._read_states()
                self._publish(now)
                time.sleep(max(0.0, t0 + (k + 1) * period - time.monotonic()))
        finally:
            self.operator.halt()  # the deadman released and a zero twist
            self.done.set()

    def _read_states(self) -> None:
        got = self._states.take(64)
        if not got:
            return
        msg = got[-1]
        try:
            self.q = self._q_of(msg)
        except InvalidInputError as exc:
            self.rejected = [*self.rejected[-99:], str(exc)]
            return
        self.data.qpos[self.scene.qpos_index] = self.q
        mujoco.mj_kinematics(self.model, self.data)

    def _q_of(self, msg: m.JointState) -> np.ndarray:
        """The robot's q from a JointState by name (the flipper's four angles → its height)."""
        index = {name: i for i, name in enumerate(msg.name)}
        robot, flippers = self.robot, tuple(self.config.flipper_joints)
        q = np.empty(robot.nv)
        for i, name in enumerate(robot.joint_names):
            if i == robot.flipper_index and robot.flipper is not None and flippers:
                missing = [n for n in flippers if n not in index]
                if missing:
                    raise InvalidInputError(f"joint state lacks {', '.join(missing)}")
                q[i] = flipper_height(robot.flipper, [msg.position[index[n]] for n in flippers])
            elif name in index and index[name] < len(msg.position):
                q[i] = msg.position[index[name]]
            else:
                raise InvalidInputError(f"joint state lacks {name}")
        if not np.all(np.isfinite(q)):
            raise InvalidInputError("joint state not finite")
        return q

    def _publish(self, now: float) -> None:
        heard = self.operator.status
        values = heard.values

        def number(key: str, scale: float = 1.0, digits: int = 5) -> float | None:
            try:
                return json_number(float(values[key]) * scale, digits)
            except (KeyError, ValueError):
                return None

        state = values.get("state", "not heard")
        status: dict[str, Any] = {
            "t": round(now, 3),
            "state": state,
            **input_status(self.input),
            "solver_status": values.get("solver status") or None,
            "message": values.get("reason")
            or heard.message
            or ("" if heard.heard else "waiting for cjik bridge's /cjik/status"),
            "scale": number("scale", digits=4),
            "axis_distance_mm": number("axis_distance_mm"),
            "sigma_min": number("sigma_min"),
            "limit_use": None,
            "limit_joint": None,
            "real_time_factor": None,
            "behind": False,
            "speed": None,
            "bridge_level": heard.level,
            "contact": _contact_of(values),
        }
        markers: dict[str, Any] = {"opening": json_vector(np.array(self.scene.opening_centre))}
        if self.q is not None:
            # (from the joint states the robot reports, through the model)
            status["ee_position"] = json_vector(self.robot.ee_pose(self.q).translation)
            pose = self.constraint.pose(self.q)  # (F_r: no opening needed)
            axis = pose.rotation[:, 2]
            markers["fr"] = json_vector(pose.translation)
            markers["axis"] = [json_vector(pose.translation - 0.15 * axis),
                               json_vector(pose.translation + 0.15 * axis)]  # fmt: skip
        snapshot = {"type": "frame", "poses": poses(self.data), "status": status,
                    "markers": markers}  # fmt: skip
        with self._lock:
            self._snapshot = snapshot


def _contact_of(values: dict[str, str]) -> dict[str, Any] | None:
    """The status's ``contact`` from the bridge's status values (``contact`` "detected" or
    "released", ``contact_force_n``, ``contact_direction_deg``, ``contact_reaction``,
    ``opening_moved_mm``: :mod:`cjik.ros.bridge`); None without a contact (``contact``
    "none" or "off", or a bridge without sensing)."""
    kind = values.get("contact")
    if kind not in ("detected", "released"):
        return None

    def number(key: str) -> float:
        try:
            return float(values[key])
        except (KeyError, ValueError):
            return math.nan  # (null on the page)

    return contact_status(
        kind == "detected", number("contact_force_n"), number("contact_direction_deg"),
        values.get("contact_reaction", ""), number("opening_moved_mm"),
    )  # fmt: skip
