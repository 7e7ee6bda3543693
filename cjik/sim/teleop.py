"""The conveyor scene driven by an operator: :class:`cjik.Teleop` in the simulated loop.

Each control period the loop reads the device at the simulated time, gives its reading to
the controller (:meth:`cjik.Teleop.command`), and sends :meth:`cjik.Teleop.update`'s joint
speeds to the drives exactly as :class:`cjik.sim.loop.ClosedLoop` does (MuJoCo physics or
kinematics, the same disturbances and run log). Every reading delivered is kept in
``readings`` — (control time, stamp, twist, deadman) — which is all a replay needs: the
simulation is deterministic, so the same readings at the same control steps give the same
run. ``history`` (:class:`cjik.teleop.reasons.LimitHistory`) gathers every step's
:attr:`cjik.teleop.TeleopStep.limits` into episodes (what slowed or stopped the arm, from
when, for how long), and ``observer(t, step)``, if set, sees each step as it is made (a live
status line).

Contact sensing: a controller with ``sensing`` (:class:`cjik.Teleop`'s) is fed every physics
step from the scene's torque sensors (``sensors``, :class:`cjik.sim.torques.TorqueSensors`:
what the encoders read — the true position plus the period's reading error — with the
sensors' torque), through :meth:`cjik.Teleop.feel`; on a detection that starts the reaction
the drives stop at once, as :class:`cjik.sim.loop.ClosedLoop` stops them (the held command
zero until the next control step, the position servos on the measured position). The run
log's sensing fields are filled as ClosedLoop fills them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.control.trajectories import Hold
from cjik.exceptions import InvalidInputError
from cjik.model.robot import Robot
from cjik.safety.supervisor import Supervisor
from cjik.sensing.force import LateralForce
from cjik.sim.disturbances import Disturbance
from cjik.sim.loop import ClosedLoop
from cjik.sim.options import SimOptions
from cjik.sim.scene import Scene
from cjik.sim.torques import TorqueSensors
from cjik.teleop.controller import State, Teleop, TeleopStep
from cjik.teleop.devices import Device, DeviceReading
from cjik.teleop.reasons import LimitHistory


def reading_row(t: float, reading: DeviceReading) -> list[float]:
    """A reading as numbers: [t, stamp, vx, vy, vz, wx, wy, wz, deadman] and, for a pose
    goal, [px, py, pz, qw, qx, qy, qz] after them (16 numbers)."""
    row = [t, reading.stamp, *map(float, reading.twist), float(reading.deadman)]
    if reading.pose is not None:
        quat = pin.Quaternion(reading.pose.rotation)
        row += [*map(float, reading.pose.translation), quat.w, quat.x, quat.y, quat.z]
    return row


def row_reading(row: list[float] | np.ndarray) -> DeviceReading:
    """The inverse of :func:`reading_row`."""
    row = np.asarray(row, dtype=float)
    pose = None
    if row.size == 16:
        w, x, y, z = row[12:16]
        pose = pin.SE3(pin.Quaternion(w, x, y, z).normalized().matrix(), row[9:12].copy())
    return DeviceReading(row[2:8].copy(), bool(row[8] > 0.5), float(row[1]), pose=pose)


class TeleopLoop(ClosedLoop):
    """The simulated robot under teleoperation.

    Args:
        robot, scene: as :class:`ClosedLoop`.
        teleop: the controller (its solver, constraint and supervisor are used).
        device: what the operator commands (:mod:`cjik.teleop.devices`).
        frame: the frame of the device's twists ("world", "tool", "insertion").
        rate, duration, options, disturbances, q0, task, faults: as :class:`ClosedLoop`.
        sensors: the scene's joint torque sensors, needed when ``teleop`` has contact
            sensing (physics mode only).
    """

    def __init__(
        self,
        robot: Robot,
        scene: Scene,
        teleop: Teleop,
        device: Device,
        *,
        frame: str = "world",
        rate: float = 40.0,
        duration: float = 10.0,
        options: SimOptions | None = None,
        disturbances: Sequence[Disturbance] = (),
        q0: npt.ArrayLike | None = None,
        task: str = "",
        faults: str = "",
        sensors: TorqueSensors | None = None,
    ) -> None:
        super().__init__(
            robot,
            scene,
            teleop.solver,
            Hold(),
            teleop.law,
            rate=rate,
            duration=duration,
            options=options,
            disturbances=disturbances,
            q0=q0,
            task=task,
            faults=faults,
            sensing=teleop.sensing,
            sensors=sensors,
            reaction=teleop.reaction,
        )
        if abs(1.0 / rate - teleop.period) > 1e-12:
            raise InvalidInputError(
                f"the controller's period {teleop.period:g} s is not the loop's 1/{rate:g} s"
            )
        self.teleop = teleop
        self.device = device
        self.frame = frame
        self.readings: list[list[float]] = []  # reading_row()s
        self.rejected: list[str] = []
        self.last_step: TeleopStep | None = None  # (for a viewer's overlay)
        self.last_q = self.q0
        self.history = LimitHistory(self.period)
        self.observer: Callable[[float, TeleopStep], None] | None = None

    def _reading(self, q_meas: np.ndarray) -> np.ndarray:
        return q_meas  # (Teleop reads q and sends θ̇ through its reaction itself)

    def _command(self, cmd: np.ndarray) -> np.ndarray:
        return cmd

    def _extends(self) -> bool:
        return False  # the operator's stream keeps its own time

    def _watching(self) -> Supervisor | None:
        return self.teleop.supervisor

    def _attach(self, data: object) -> None:
        attach = getattr(self.device, "attach", None)  # a device that reads the scene
        if callable(attach):
            attach(self.scene.model, data)

    def _begin(self) -> None:
        reset = getattr(self.device, "reset", None)
        if callable(reset):
            reset()
        self.readings, self.rejected = [], []
        self.history = LimitHistory(self.period)
        self._started = False
        self._halted = False  # a detection stopped the drives until the next command
        self._force_rows = []
        if self.sensors is not None:
            self.sensors.reset()  # (the controller's reset at t = 0 restarts the sensing)
        for clearance in {id(c): c for c in self._clearances()}.values():
            clearance.reset()  # placed again at this run's engagement

    def _clearances(self) -> list:
        """The controller's clearance models (Teleop's, the sensing's): their plates."""
        tel = self.teleop
        models = [tel.clearance, None if tel.sensing is None else tel.sensing.clearance]
        return [c for c in models if c is not None]

    def _feel(
        self, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray, t: float
    ) -> LateralForce | None:
        """One torque sample to :meth:`cjik.Teleop.feel`; a sample that starts a reaction
        stops the drives at once (ClosedLoop's ``_halted``)."""
        if self.teleop.feel(q, qdot, tau, t):
            self._halted = True
        return None

    def _control(
        self, k: int, t: float, q_meas: np.ndarray, log: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, str, str]:
        tel, c = self.teleop, self.constraint
        if not self._started:  # t = 0: engage where the scene's opening is
            opening = np.array(self.scene.opening_centre)
            for d in self.disturbances:
                opening = d.opening(opening, q_meas)
            tel.reset(q_meas, opening=opening)
            self._point0, self._rotation0 = c.point.copy(), c.rotation.copy()
            self._started = True
        reading = self.device.read(t)
        if reading is not None:
            self.readings.append(reading_row(t, reading))
            try:
                if reading.pose is not None:
                    tel.target(reading.pose, reading.stamp, deadman=reading.deadman)
                else:
                    tel.command(
                        reading.twist, reading.stamp, frame=self.frame, deadman=reading.deadman
                    )
            except InvalidInputError as exc:  # bad input is refused, the last command stays
                self.rejected.append(f"t={t:.3f} s: {exc}")
        step = tel.update(q_meas, t)
        self.last_step, self.last_q = step, q_meas
        self.history.add(t, step.limits)
        if self.observer is not None:
            self.observer(t, step)
        reference = tel.reference
        log["p_des"][k], log["R_des"][k] = reference.translation, reference.rotation
        log["twist_des"][k], log["twist_cmd"][k] = tel.operator_twist, step.twist
        log["believed_axis_distance"][k] = step.axis_distance
        log["controller_state"][k] = step.state.value
        sol = step.solution
        if sol is not None:
            log["solve_time"][k], log["qdot_solver"][k] = sol.solve_time, sol.qdot
            log["constraint_residual"][k] = sol.constraint_residual
            log["discrete_residual"][k] = sol.discrete_residual
        else:
            log["qdot_solver"][k] = np.nan
        status = "skipped" if step.status is None else step.status.value
        supervisor = tel.supervisor
        if supervisor is None:
            return step.qdot, status, ""
        if step.state is State.STOPPED:
            return step.qdot, status, "stop"
        warn = step.axis_distance > supervisor.options.warn_distance
        return step.qdot, status, "warn" if warn else "ok"
