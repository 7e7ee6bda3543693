r"""Closed loop: a cjik solver driving the simulated robot (MuJoCo physics or pure kinematics).

Timing (sample and hold). Physics runs at the MJCF's timestep (1 ms); the controller
runs every T = 1/rate (40 Hz in the paper, §4), an integer number of physics steps.
At each control instant t_k = k T (t_0 = 0 at the first control step) the controller

1. reads only the measured MuJoCo state (``qpos``; plus sensor noise if asked);
2. takes the desired pose and twist of the trajectory at t_k (bound to the pose it
   measured at t_0) and forms ū with the pose law (eq. 21-22);
3. asks the solver for θ̇ (the joint speeds, flipper height speed included), giving it the
   command sent at t_{k−1} (zero at t_0: the robot starts at rest) as the previous speeds,
   so that the robot's acceleration limits hold between commands (:mod:`cjik.limits`; the
   ``"urdf"`` profile has none, and the solver is then called without them);
4. sends θ̇ to the drives, where it is held until t_{k+1}.

Actuation. Each joint has a position servo and a velocity servo in the MJCF
(``<joint>_pos``, ``<joint>_vel``). Every physics step the held command θ̇ is
integrated into the position reference, q_ref += θ̇ δt, and the servos get
ctrl_pos = q_ref, ctrl_vel = θ̇, i.e. τ = k_p (q_ref − q) + k_v (θ̇ − q̇): a position
servo on the integrated command with velocity feed-forward. That is what the Gen3's
low-level loop does with a joint-speed command (it holds position); a pure velocity
servo, τ = k_v (θ̇ − q̇), has no position feedback, so any disturbance torque leaves a
permanent drift and gravity makes it sag by τ_g / k_v. Gravity itself is compensated
by MuJoCo's body ``gravcomp`` (every robot body has gravcomp="1"), standing in for the
Gen3's and the flipper drives' own compensation.

Kinematic mode (``mode="kinematic"``): no dynamics, q ← q + θ̇ T once per control
period (the ideal robot); collisions are still detected. Use it for fast sweeps.

Disturbances plug in at three hook points (:class:`Disturbance`): ``measure`` (what
the controller reads), ``command`` (what leaves the controller for the drives, once per
control period) and ``actuate`` (what the drives execute, every physics step). The
built-in ones come from :class:`SimOptions` (sensor noise, command delay, drive
saturation, tracking lag); pass more to :class:`ClosedLoop` (:mod:`cjik.sim.faults`:
dropped cycles, stalled joints, flipper slip, an opening off its believed position...).
A fourth hook, ``opening``, gives the opening's centre the controller engages with at
t = 0 (the scene's by default). Model error is a controller ``robot`` built from another
file (:func:`cjik.sim.faults.perturbed_robot`); a control rate lower than planned is
``rate`` below ``planned_rate`` (the solver is told dt = 1/planned_rate).

Safe behaviour: an optional :class:`cjik.safety.supervisor.Supervisor` sits between the solver
and the disturbances (solver → supervisor → delay/drops/saturation → drives). It sees
what the controller sees (the measured q, the controller's model, the solver's
Solution) and may replace the command with a controlled stop; its events go to the
log (``events``, ``supervisor``, ``stop_rule``, ``stop_time``). With a supervisor, a
non-finite measurement is not given to the solver (it would raise): the supervisor
stops the arm instead.

Contact sensing (optional: ``sensing``, ``sensors``, ``reaction``; physics only). After
every physics step the loop reads the simulated joint torque sensors
(:class:`cjik.sim.torques.TorqueSensors`) and gives them, with what the encoders read (the
true position plus the period's reading error), to :class:`cjik.sensing.ContactSensing` on
the controller's model — the Gen3 reports its torques at 1 kHz. A new detection starts the
reaction (:class:`cjik.sensing.reaction.ContactReaction`) and stops the drives at once: the
held command is zero for the rest of the period and the position servos hold the measured
position. From the next control step the reference's clock stands still while the reaction
moves the believed opening (the link backs off, or the opening is re-registered), and a
holding reaction sends zero speeds, or the reflex while the contact is still felt. While a
reaction is in progress the supervisor's axis-distance rule watches the link axis against
the reaction's path (:meth:`ContactReaction.path_distance`), as Teleop's does.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence

import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin
from tqdm import tqdm

from cjik.constraints.clearance import Clearance
from cjik.constraints.insertion import InsertionConstraint
from cjik.control.pose import PoseLaw
from cjik.control.trajectories import Reference, Trajectory
from cjik.exceptions import InvalidInputError, ModelError
from cjik.model.robot import Robot
from cjik.safety.supervisor import Supervisor
from cjik.sensing.contact import ContactSensing
from cjik.sensing.force import LateralForce
from cjik.sensing.reaction import (
    MOVING,
    SETTLE_DISTANCE,
    SETTLE_TIME,
    ContactReaction,
    bound_height,
)
from cjik.sim.disturbances import Disturbance
from cjik.sim.log import RunLog
from cjik.sim.options import MAX_DELAY, MODES, SimOptions  # noqa: F401 (MAX_DELAY, MODES: re-exported)
from cjik.sim.scene import Scene
from cjik.sim.torques import TorqueSensors
from cjik.solvers import Solution, Solver
from cjik.validation import as_positive

#: [s] after a re-registration that re-read the platform's height, the task's target
#: returns from where the tool was to the task's own pose with this time constant (the
#: height was wrong, so was the tool's pose: it is corrected smoothly, not in a jump)
OFFSET_TIME = 1.0


class ClosedLoop:
    """The solver in closed loop with the simulated robot (see the module docstring).

    Args:
        robot: the controller's robot model (the same MJCF as the scene's robot, or a
            perturbed one to study model error).
        scene: the simulated scene (:func:`cjik.sim.scene.build_scene`).
        solver: a cjik solver for ``robot`` and ``constraint``.
        trajectory: anything with ``bind(start, insertion_rotation) -> Reference``.
        law: the pose law (eq. 21-22).
        rate: control rate [Hz]; 1 / rate must be a whole number of physics steps.
        duration: run length [s]; samples at t = 0, T, ..., the last one at or before it.
        options: :class:`SimOptions`.
        disturbances: more disturbances, applied after the built-in ones.
        q0: start configuration (default: the robot's ``home`` keyframe).
        task: a name recorded in the log.
        supervisor: a :class:`cjik.safety.supervisor.Supervisor` between the solver and the
            drives (None: the solver's output goes to the drives as is).
        planned_rate: the rate [Hz] the controller was designed for; the solver is given
            dt = 1/planned_rate while the loop runs at ``rate`` (a control rate lower
            than planned; default: ``rate``).
        faults: a description of the injected faults, recorded in the log.
        clearance: the controller's true-clearance model
            (:class:`cjik.constraints.clearance.Clearance`, on its robot and constraint):
            evaluated at each measured q and logged (``model_clearance``); reset with the
            constraint at the start of a run (the plate is placed at the engagement).
        sensing: contact sensing on the controller's model
            (:class:`cjik.sensing.ContactSensing`), fed every physics step by ``sensors``
            (physics mode only; module docstring).
        sensors: the simulated joint torque sensors (:class:`cjik.sim.torques.TorqueSensors`).
        reaction: what a detection does (:class:`cjik.sensing.reaction.ContactReaction`;
            None: detect and log only).
    """

    def __init__(
        self,
        robot: Robot,
        scene: Scene,
        solver: Solver,
        trajectory: Trajectory,
        law: PoseLaw,
        *,
        rate: float = 40.0,
        duration: float = 40.0,
        options: SimOptions | None = None,
        disturbances: Sequence[Disturbance] = (),
        q0: npt.ArrayLike | None = None,
        task: str = "",
        supervisor: Supervisor | None = None,
        planned_rate: float | None = None,
        faults: str = "",
        clearance: Clearance | None = None,
        sensing: ContactSensing | None = None,
        sensors: TorqueSensors | None = None,
        reaction: ContactReaction | None = None,
    ) -> None:
        self.robot = robot
        self.scene = scene
        self.solver = solver
        self.constraint: InsertionConstraint = solver.constraint
        self.trajectory = trajectory
        self.law = law
        self.options = SimOptions() if options is None else options
        self.rate = as_positive(rate, "rate")
        self.duration = as_positive(duration, "duration", allow_zero=True)
        self.q0 = robot.q_home.copy() if q0 is None else robot.check_q(q0, "q0")
        self.task = task
        model = scene.model
        self.timestep = float(model.opt.timestep)
        period = 1.0 / self.rate
        self.substeps = int(round(period / self.timestep))
        if self.substeps < 1 or abs(self.substeps * self.timestep - period) > 1e-9 * period:
            raise InvalidInputError(
                f"control period 1/{self.rate:g} s is not a whole number of physics steps "
                f"of {self.timestep:g} s"
            )
        self.period = self.substeps * self.timestep
        self.samples = int(math.floor(self.duration / self.period + 1e-9)) + 1
        self.disturbances = [*self.options.disturbances(robot), *disturbances]
        self.supervisor = supervisor
        self.planned_rate = (
            1.0 / self.period if planned_rate is None else as_positive(planned_rate, "planned_rate")
        )
        self.solver_dt = 1.0 / self.planned_rate  # what the controller believes T is
        self.faults = str(faults)
        self.clearance = clearance
        self.sensing, self.sensors, self.reaction = sensing, sensors, reaction
        if sensing is not None:
            if sensors is None or self.options.mode != "physics":
                raise InvalidInputError("contact sensing needs the torque sensors and physics")
            if tuple(sensors.joints) != tuple(sensing.joints):
                raise InvalidInputError(
                    f"the torque sensors' joints {list(sensors.joints)} are not the sensing's "
                    f"{list(sensing.joints)}"
                )
        self._pos_act, self._vel_act = self._servos(model)
        self._run = 0  # physics steps in contact in a row (contact_run)
        self._paused = 0.0  # [s] the reference clock stood still (a contact reaction)
        self._halted = False  # a detection stopped the drives until the next command
        # [s] since a re-registration ended, while the link settles on the opening
        self._settle: float | None = None
        self._offset = np.zeros(3)  # [m] the task's target moved with a re-read height
        self._force_rows: list[tuple[float, ...]] = []
        self._reading_error = np.zeros(robot.nv)
        self._period_force, self._period_run = 0.0, 0

    def _servos(self, model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
        pos, vel = [], []
        for joint in self.robot.joint_names:
            for suffix, out in (("_pos", pos), ("_vel", vel)):
                aid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, joint + suffix)
                if aid < 0:
                    raise ModelError(
                        f"the scene has no actuator '{joint}{suffix}' (each joint needs a position "
                        "servo <joint>_pos and a velocity servo <joint>_vel)"
                    )
                out.append(aid)
        return np.array(pos), np.array(vel)

    # -- the loop ----------------------------------------------------------------
    def run(
        self,
        progress: bool = False,
        on_step: Callable[[int, float, mujoco.MjData], bool] | None = None,
    ) -> RunLog:
        """Run the loop from q0 and return the log (``progress``: a tqdm bar on stderr).

        ``on_step(k, t, data)``, if given, is called after each control period (a viewer
        syncs and paces itself there); returning False ends the run after sample k (the
        log then holds samples 0 … k)."""
        robot, scene = self.robot, self.scene
        model = scene.model
        data = mujoco.MjData(model)
        idx = scene.qpos_index
        data.qpos[idx] = self.q0
        mujoco.mj_forward(model, data)
        q_ref = self.q0.copy()  # the position servos' reference, integrated from θ̇
        for d in self.disturbances:
            d.reset(self)
        self._begin()
        self._attach(data)
        c = self.constraint

        # a re-registration pauses the task's clock and then resumes the task: the run is
        # longer by the time it took (at most twice the duration), so the task still ends
        extend = self._extends()
        n, nv = (2 * self.samples if extend else self.samples), robot.nv
        end = self.samples
        log = {
            name: np.zeros((n, nv))
            for name in ("q", "qdot", "q_measured", "qdot_cmd", "qdot_drive", "qdot_solver")
        }
        log.update(
            p_des=np.full((n, 3), np.nan), R_des=np.full((n, 3, 3), np.nan),
            twist_des=np.full((n, 6), np.nan), twist_cmd=np.full((n, 6), np.nan),
            solve_time=np.zeros(n), constraint_residual=np.full(n, np.nan),
            discrete_residual=np.full(n, np.nan),
            contact_steps=np.zeros(n, dtype=int), believed_axis_distance=np.full(n, np.nan),
            model_clearance=np.full(n, np.nan), contact_force=np.zeros(n),
            height_read=np.full(n, np.nan),
            contact_run=np.zeros(n, dtype=int), sensing_contact=np.zeros(n, dtype=bool),
            estimated_force=np.full((n, 3), np.nan), opening_moved=np.zeros((n, 3)),
        )  # fmt: skip
        status = np.empty(n, dtype=object)
        state = np.full(n, "", dtype=object)
        log["controller_state"] = np.full(n, "", dtype=object)
        log["reaction_state"] = np.full(n, "", dtype=object)
        self._point0, self._rotation0 = c.point.copy(), c.rotation.copy()

        with _progress(n, progress, f"{self.task or 'run'} [{self.solver.name}]") as bar:
            for k in range(n):
                if k >= end:
                    n = k
                    break
                t = k * self.period
                q_true = data.qpos[idx].copy()
                q_meas = q_true
                for d in self.disturbances:
                    q_meas = d.measure(k, q_meas)
                if robot.flipper_index is not None:  # the flippers' own (their encoders')
                    log["height_read"][k] = q_meas[robot.flipper_index]
                q_meas = self._reading(q_meas)
                if self.sensing is not None:  # the encoders' error, held over the period
                    error = q_meas - q_true
                    self._reading_error = np.where(np.isfinite(error), error, 0.0)
                cmd, status[k], state[k] = self._control(k, t, q_meas, log)
                cmd = self._command(cmd)
                if extend and (self.reaction.state in MOVING or self._settle is not None):  # type: ignore[union-attr]
                    end = min(end + 1, 2 * self.samples)
                self._halted = False  # the command of this period replaces a sensed stop
                self._log_sensing(k, q_meas, log)
                log["model_clearance"][k] = self._model_clearance(q_meas)
                drive = cmd
                for d in self.disturbances:
                    drive = d.command(k, drive, q_true)
                log["q"][k], log["qdot"][k], log["q_measured"][k] = q_true, data.qvel[idx], q_meas
                log["qdot_cmd"][k], log["qdot_drive"][k] = cmd, drive
                if k < n - 1:  # the last sample is logged, its command not executed
                    log["contact_steps"][k] = self._advance(data, idx, drive, q_ref)
                    log["contact_force"][k] = self._period_force
                    log["contact_run"][k] = self._period_run
                bar.update(1)
                if on_step is not None and not on_step(k, t, data):
                    n = k + 1
                    break
        if n < len(status):
            log = {name: value[:n] for name, value in log.items()}
            status, state = status[:n], state[:n]

        flipper = robot.flipper
        supervisor = self._watching()
        events = () if supervisor is None else tuple(str(e) for e in supervisor.events)
        stop = None if supervisor is None else supervisor.stop_event
        return RunLog(
            t=np.arange(n) * self.period,
            status=status.astype(str),
            scene=scene.xml,
            joint_names=robot.joint_names,
            ee_site=robot.ee_site,
            insertion_body=c.body,
            insertion_point=self._point0,
            insertion_rotation=self._rotation0,
            opening_centre=np.array(scene.opening_centre),
            velocity_limits=np.array(robot.velocity_limits),
            flipper_index=-1 if robot.flipper_index is None else int(robot.flipper_index),
            flipper_length=float("nan") if flipper is None else flipper.length,
            flipper_speed_limit=float("nan") if flipper is None else flipper.speed_limit,
            solver=self.solver.name,
            task=self.task,
            mode=self.options.mode,
            rate=1.0 / self.period,
            timestep=self.timestep if self.options.mode == "physics" else self.period,
            supervisor=state.astype(str),
            events=events,
            stop_rule="" if stop is None else stop.rule,
            stop_time=float("nan") if stop is None else stop.t,
            faults=self.faults,
            sensing=self.sensing is not None,
            detections=np.array([] if self.sensing is None else self.sensing.detections),
            force_samples=np.array(self._force_rows).reshape(-1, 8),
            reaction_outcome="" if self.reaction is None else self.reaction.outcome,
            **{
                **log,
                "controller_state": log["controller_state"].astype(str),
                "reaction_state": log["reaction_state"].astype(str),
            },
        )

    def _attach(self, data: mujoco.MjData) -> None:
        """Give what needs the simulation's state its data (a teleoperation device)."""

    def _reading(self, q_meas: np.ndarray) -> np.ndarray:
        """The measurement as the controller reads it: through the contact reaction's
        height correction (:meth:`cjik.sensing.ContactReaction.reading`), if any."""
        return q_meas if self.reaction is None else self.reaction.reading(q_meas)

    def _extends(self) -> bool:
        """The run is longer by the time a re-registration paused the task's clock."""
        return self.reaction is not None and self.reaction.options.mode == "reregister"

    def _command(self, cmd: np.ndarray) -> np.ndarray:
        """The command as sent: through the reaction's height correction, if any
        (:meth:`cjik.sensing.ContactReaction.command`)."""
        return cmd if self.reaction is None else self.reaction.command(cmd, self.period)

    def _watching(self) -> Supervisor | None:
        """The supervisor whose events go to the log."""
        return self.supervisor

    def _begin(self) -> None:
        """Reset what the controller keeps between runs (constraint, solver, supervisor)."""
        self.constraint.reset()
        reset = getattr(self.solver, "reset", None)  # cjik solvers keep a little state
        if callable(reset):
            reset()
        if self.supervisor is not None:
            self.supervisor.reset(self.robot, self.period, self.constraint)
        if self.clearance is not None:
            self.clearance.reset()  # placed again at this run's engagement
        self._run = 0
        self._reference: Reference | None = None
        self._paused = 0.0  # [s] the reference clock stood still (a contact reaction)
        self._halted = False  # a detection stopped the drives until the next command
        # [s] since a re-registration ended, while the link settles on the opening
        self._settle: float | None = None
        self._offset = np.zeros(3)  # [m] the task's target moved with a re-read height
        self._force_rows: list[tuple[float, ...]] = []
        if self.sensing is not None:
            assert self.sensors is not None
            self.sensing.reset()
            self.sensors.reset()
        if self.reaction is not None:
            self.reaction.reset()
            bound_height(self.reaction, self.solver, self.supervisor)
        # the last command sent (only where the robot has acceleration limits: a solver that
        # predates ``previous=`` keeps working under the "urdf" profile)
        bounded = self.robot.limits.bounds_acceleration
        self._previous: np.ndarray | None = np.zeros(self.robot.nv) if bounded else None

    def _control(
        self, k: int, t: float, q_meas: np.ndarray, log: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, str, str]:
        """The command at control step k from the measurement (the trajectory, the pose law,
        the solver, the supervisor), logging what was asked; (θ̇, status, supervisor state)."""
        robot, c, supervisor = self.robot, self.constraint, self.supervisor
        # with a supervisor a non-finite reading goes to it, not to the solver
        usable = supervisor is None or bool(np.all(np.isfinite(q_meas)))
        sol = None
        if usable and self._reference is None:  # t = 0: bind to the measured start pose
            self._reference = self._engage(q_meas)
            self._point0, self._rotation0 = c.point.copy(), c.rotation.copy()  # F_r at t = 0
        if usable and self._reference is not None:
            q_meas = self._step_reaction(q_meas)
            target, twist_des = self._reference(t - self._paused)
            if np.any(self._offset):
                target = pin.SE3(target.rotation, target.translation + self._offset)
            u = self.law(robot.ee_pose(q_meas), target, twist_des[:3], twist_des[3:])
            if self._previous is None:
                sol = self.solver.solve(q_meas, u, self.solver_dt)
            else:
                sol = self.solver.solve(q_meas, u, self.solver_dt, previous=self._previous)
            log["believed_axis_distance"][k] = c.axis_distance(q_meas)
            self._log_solve(k, log, target, twist_des, u, sol)
        else:
            log["qdot_solver"][k] = np.nan
        status = "skipped" if sol is None else sol.status.value
        if supervisor is None:
            assert sol is not None
            cmd, state = sol.qdot, ""
        else:
            watched = log["believed_axis_distance"][k]
            reaction = self.reaction
            if reaction is not None and self._reacting() and usable:
                # during a reaction the link follows the moving opening with a lag along
                # the reaction's path, as planned: the supervisor watches the path
                watched = reaction.path_distance(q_meas)
            cmd, state = supervisor.step(k, t, q_meas, watched, sol)
        if self.reaction is not None and self.reaction.state == "holding":
            # no correction presses on: the drives hold still, or yield to a contact still felt
            cmd = self._holding_command()
        if self._previous is not None:
            self._previous = np.array(cmd) if np.all(np.isfinite(cmd)) else np.zeros(robot.nv)
        return cmd, status, state

    @staticmethod
    def _log_solve(
        k: int,
        log: dict[str, np.ndarray],
        target: pin.SE3,
        twist_des: np.ndarray,
        u: np.ndarray,
        sol: Solution,
    ) -> None:
        values = dict(
            p_des=target.translation, R_des=target.rotation, twist_des=twist_des,
            twist_cmd=u, solve_time=sol.solve_time, qdot_solver=sol.qdot,
            constraint_residual=sol.constraint_residual,
            discrete_residual=sol.discrete_residual,
        )  # fmt: skip
        for name, value in values.items():
            log[name][k] = value

    def _step_reaction(self, q: np.ndarray) -> np.ndarray:
        """A contact reaction advances one period (it moves the believed opening); while
        it is in progress or holds, and after a re-registration until the link has
        settled on the opening (within SETTLE_DISTANCE, or SETTLE_TIME), the reference's
        clock stands still (``_paused``): the last pose asked before it, twist 0, and from
        there on when the task is followed again. Returns q, read again if the reaction
        changed the height's gain (:meth:`cjik.sensing.ContactReaction.reread`)."""
        reaction = self.reaction
        if reaction is None:
            return q
        assert self.sensing is not None
        was = reaction.following
        reaction.step(self.period, self.sensing.contact, self.sensing)
        anew = reaction.reread(q)
        if anew is not None:  # the height read anew: the tool's model moves, the tool not
            q, moved = anew
            self._offset += moved
            bound_height(reaction, self.solver, self.supervisor)
        if reaction.following and not was:
            self._settle = 0.0
        if self._settle is not None:
            self._settle += self.period
            if (
                self.constraint.axis_distance(q) <= SETTLE_DISTANCE
                or self._settle > SETTLE_TIME
                or not reaction.following
            ):
                self._settle = None
        if self._reacting():
            self._paused += self.period
        # the task's own pose again, within a few OFFSET_TIMEs
        self._offset *= math.exp(-self.period / OFFSET_TIME)
        return q

    def _reacting(self) -> bool:
        """A reaction is in progress, holds, or its link is still settling."""
        reaction = self.reaction
        return reaction is not None and (not reaction.following or self._settle is not None)

    def _sense(self, data: mujoco.MjData, idx: np.ndarray, touching: bool) -> None:
        """One torque sample after a physics step (:meth:`_feel`): what the encoders read
        — the true position plus the error of the period's reading (a fault the controller
        cannot see, such as the unobserved flipper slip, is there) — and the sensors'
        torque. While MuJoCo or the detector sees a contact, the estimated and the true
        lateral force are kept for the metrics."""
        sensing, sensors = self.sensing, self.sensors
        assert sensing is not None and sensors is not None
        q, qdot = data.qpos[idx] + self._reading_error, data.qvel[idx]
        t = float(data.time)
        estimate = self._feel(q, qdot, sensors.read(data), t)
        if not self.constraint.engaged or not (touching or sensing.contact):
            return
        if estimate is None:
            estimate = sensing.estimate(q)
        true = self.scene.monitor.force(data)
        n = np.asarray(self.scene.plate_axes)[:, 2]
        lateral = true - (true @ n) * n
        self._force_rows.append((t, *estimate.force, *lateral, float(touching)))

    def _feel(
        self, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray, t: float
    ) -> LateralForce | None:
        """The observer and the detector on one sample; on a new detection the reaction
        starts and the drives stop at once (``_halted``): the held command is zero until
        the next control step and the position servos hold the measured position (not the
        reference the command had integrated, which the rim held back). Returns the
        estimate it made (None: none)."""
        sensing, reaction = self.sensing, self.reaction
        assert sensing is not None
        sensing.update(q, qdot, tau, t)
        if not sensing.rising or not self.constraint.engaged or reaction is None:
            return None
        estimate = sensing.estimate(q)
        if reaction.trigger(estimate, q, sensing.away):
            self._halted = True
        return estimate

    def _holding_command(self) -> np.ndarray:
        """The command while the reaction holds: zero, or the reflex while in contact."""
        sensing, reaction = self.sensing, self.reaction
        assert sensing is not None and reaction is not None
        if not sensing.contact or reaction.options.reflex == 0.0:
            return np.zeros(self.robot.nv)
        return reaction.reflex(sensing.external, sensing.observer.index, self.robot.nv)

    def _log_sensing(self, k: int, q: np.ndarray, log: dict[str, np.ndarray]) -> None:
        sensing, reaction = self.sensing, self.reaction
        if sensing is not None:
            log["sensing_contact"][k] = sensing.contact
            if sensing.contact and self.constraint.engaged and np.all(np.isfinite(q)):
                log["estimated_force"][k] = sensing.estimate(q).force
        if reaction is not None:
            log["reaction_state"][k] = reaction.state
            log["opening_moved"][k] = reaction.moved

    def _engage(self, q: np.ndarray) -> Reference:
        """Engage the constraint at the first measurement q and bind the trajectory to it.

        The opening's centre is the scene's, as the ``opening`` hooks make the controller
        believe it (an opening error, a registration on a perturbed model).
        """
        opening = np.array(self.scene.opening_centre)
        for d in self.disturbances:
            opening = d.opening(opening, q)
        self.constraint.engage(q, opening=opening)
        return self.trajectory.bind(self.robot.ee_pose(q), self.constraint.pose(q).rotation)

    def _model_clearance(self, q_meas: np.ndarray) -> float:
        """The controller's true clearance at the measured q [m] (NaN: no model, no plate
        yet, or a reading that is not finite)."""
        clearance = self.clearance
        if clearance is None or not clearance.placed or not np.all(np.isfinite(q_meas)):
            return float("nan")
        return clearance.distance(q_meas)

    def _touching(self, in_contact: bool, force: float) -> None:
        """Count a physics step (a period in kinematic mode) for contact_run and
        contact_force."""
        self._run = self._run + 1 if in_contact else 0
        self._period_run = max(self._period_run, self._run)
        self._period_force = max(self._period_force, force)

    def _advance(
        self, data: mujoco.MjData, idx: np.ndarray, drive: np.ndarray, q_ref: np.ndarray
    ) -> int:
        """Execute the held command over one control period; physics steps in contact.

        Physics: every step the drives' speed (after the ``actuate`` hooks) is integrated
        into the position reference ``q_ref`` (updated in place) and given to the position
        and velocity servos. Kinematic: one Euler step q += θ̇ T (no contact forces: NaN).
        Also sets the period's largest contact normal force and longest contact run.
        """
        model, monitor = self.scene.model, self.scene.monitor
        self._period_force, self._period_run = 0.0, 0
        if self.options.mode == "kinematic":
            executed = drive
            for d in self.disturbances:
                executed = d.actuate(self.period, executed)
            data.qpos[idx] += executed * self.period
            data.qvel[idx] = executed
            data.time += self.period
            mujoco.mj_fwdPosition(model, data)  # kinematics and collisions
            touching = monitor.count(data) > 0
            self._touching(touching, 0.0)
            self._period_force = float("nan")
            return int(touching)
        in_contact = 0
        stopped = np.zeros_like(drive)
        for _ in range(self.substeps):
            executed = stopped if self._halted else drive
            for d in self.disturbances:
                executed = d.actuate(self.timestep, executed)
            q_ref += executed * self.timestep
            data.ctrl[self._pos_act] = q_ref
            data.ctrl[self._vel_act] = executed
            mujoco.mj_step(model, data)
            for d in self.disturbances:
                d.stepped(data)
            touching = monitor.count(data) > 0
            self._touching(touching, monitor.normal_force(data) if touching else 0.0)
            in_contact += touching
            if self.sensing is not None:
                halted = self._halted
                self._sense(data, idx, touching)
                if self._halted and not halted:  # stop where the arm is, not where it went
                    q_ref[:] = data.qpos[idx]
        return in_contact


def _progress(total: int, enabled: bool, description: str) -> tqdm:
    """A tqdm bar on stderr, shown on a terminal once the run has lasted 2 s."""
    # disable=None lets tqdm switch itself off when stderr is not a terminal
    return tqdm(
        total=total,
        desc=description,
        unit="step",
        delay=2.0,
        disable=None if enabled else True,
        leave=False,
        file=sys.stderr,
    )
