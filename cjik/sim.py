r"""Closed loop: a cjik solver driving the simulated robot (MuJoCo physics or pure kinematics).

Timing (sample and hold). Physics runs at the MJCF's timestep (1 ms); the controller
runs every T = 1/rate (40 Hz in the paper, §4), an integer number of physics steps.
At each control instant t_k = k T (t_0 = 0 at the first control step) the controller

1. reads only the measured MuJoCo state (``qpos``; plus sensor noise if asked);
2. takes the desired pose and twist of the trajectory at t_k (bound to the pose it
   measured at t_0) and forms ū with the pose law (eq. 21-22);
3. asks the solver for θ̇ (the joint speeds, flipper height speed included);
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
saturation, tracking lag); pass more to :class:`ClosedLoop` (:mod:`cjik.faults`:
dropped cycles, stalled joints, flipper slip, an opening off its believed position...).
A fourth hook, ``opening``, gives the opening's centre the controller engages with at
t = 0 (the scene's by default). Model error is a controller ``robot`` built from another
file (:func:`cjik.faults.perturbed_robot`); a control rate lower than planned is
``rate`` below ``planned_rate`` (the solver is told dt = 1/planned_rate).

Safe behaviour: an optional :class:`cjik.supervisor.Supervisor` sits between the solver
and the disturbances (solver → supervisor → delay/drops/saturation → drives). It sees
what the controller sees (the measured q, the controller's model, the solver's
Solution) and may replace the command with a controlled stop; its events go to the
log (``events``, ``supervisor``, ``stop_rule``, ``stop_time``). With a supervisor, a
non-finite measurement is not given to the solver (it would raise): the supervisor
stops the arm instead.
"""

from __future__ import annotations

import math
import sys
from collections import deque
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from .constraint import InsertionConstraint
from .control import PoseLaw
from .exceptions import InvalidInputError, ModelError
from .robot import Robot
from .scene import Scene
from .solvers import Solver
from .trajectories import Reference, Trajectory
from .validation import as_positive

if TYPE_CHECKING:  # the supervisor imports this module
    from .supervisor import Supervisor

MODES = ("physics", "kinematic")
MAX_DELAY = 10_000  #: [control periods] beyond this a command is not late but lost


@dataclass(frozen=True)
class SimOptions:
    """How the loop is simulated.

    Attributes:
        mode: "physics" (MuJoCo dynamics, servos) or "kinematic" (q += θ̇ T).
        noise: σ of the zero-mean Gaussian noise added to the measured joint positions
            [rad, m for the flipper height]: a scalar or one value per joint.
        delay: whole control periods between a solve and its command reaching the drives.
        lag: time constant τ [s] of a first-order lag between the command and the speed
            the drives execute (joint tracking lag): a scalar or one value per joint;
            0 = none (for that joint).
        saturate: the drives clip each speed command at its limit (the flipper's 45 °/s
            mapped to a height speed at the current angle), as real drives do; False:
            they follow any command (a law's excess then shows only in the commands).
        seed: seed of the noise generator.
    """

    mode: str = "physics"
    noise: float | tuple[float, ...] = 0.0
    delay: int = 0
    lag: float | tuple[float, ...] = 0.0
    saturate: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidInputError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        noise = np.atleast_1d(np.asarray(self.noise, dtype=float))
        if noise.ndim != 1 or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise InvalidInputError(
                f"noise must be finite and >= 0 (scalar or per joint), got {self.noise!r}"
            )
        if (
            not isinstance(self.delay, int)
            or isinstance(self.delay, bool)
            or not 0 <= self.delay <= MAX_DELAY
        ):
            raise InvalidInputError(
                f"delay must be an int in [0, {MAX_DELAY}] (control periods), got {self.delay!r}"
            )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise InvalidInputError(f"seed must be an int >= 0, got {self.seed!r}")
        lag = np.atleast_1d(np.asarray(self.lag, dtype=float))
        if lag.ndim != 1 or not np.all(np.isfinite(lag)) or np.any(lag < 0):
            raise InvalidInputError(
                f"lag must be finite and >= 0 (scalar or per joint), got {self.lag!r}"
            )
        if not isinstance(self.saturate, bool):
            raise InvalidInputError(f"saturate must be true or false, got {self.saturate!r}")

    def disturbances(self, robot: Robot) -> list[Disturbance]:
        """The built-in disturbances these options ask for, in signal order."""
        out: list[Disturbance] = []
        noise = _per_joint(self.noise, robot, "noise")
        lag = _per_joint(self.lag, robot, "lag")
        if np.any(noise > 0):
            out.append(SensorNoise(noise, self.seed))
        if self.delay:
            out.append(CommandDelay(self.delay))
        if self.saturate:
            out.append(Saturation(robot))
        if np.any(lag > 0):
            out.append(TrackingLag(lag if lag.size > 1 and np.ptp(lag) > 0 else float(lag[0])))
        return out


def _per_joint(value: float | tuple[float, ...], robot: Robot, name: str) -> np.ndarray:
    """A scalar or per-joint setting as an (nv,) array (InvalidInputError on a wrong length)."""
    array = np.atleast_1d(np.asarray(value, dtype=float))
    if array.size not in (1, robot.nv):
        raise InvalidInputError(
            f"{name} needs 1 or {robot.nv} values (one per joint), got {array.size}"
        )
    return np.broadcast_to(array, (robot.nv,)).copy()


class Disturbance:
    """A fault or imperfection of the loop; override the hooks it acts on.

    The loop calls, in the order the disturbances are given: ``reset`` once before the
    run, ``measure`` on the controller's reading, ``opening`` once at t = 0 (the centre
    the controller engages the constraint with), ``command`` on the controller's output
    once per control period, ``actuate`` on the drives' speed every physics step.
    Hooks receive and return arrays and must not modify their input.
    """

    def reset(self, loop: ClosedLoop) -> None:
        """Prepare for a run (seed generators, clear buffers)."""

    def opening(self, centre: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The opening's centre (3,) the controller believes in, given the true one and
        its first measurement q (t = 0)."""
        return centre

    def measure(self, k: int, q: np.ndarray) -> np.ndarray:
        """What the controller reads at control step k, given the true positions."""
        return q

    def command(self, k: int, qdot: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        """What reaches the drives at control step k, given the controller's output."""
        return qdot

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        """The speed the drives execute over the next physics step of length dt."""
        return qdot


class SensorNoise(Disturbance):
    """Zero-mean Gaussian noise of σ (nv,) on the measured joint positions."""

    def __init__(self, sigma: npt.ArrayLike, seed: int = 0) -> None:
        self.sigma = np.array(sigma, dtype=float)
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, loop: ClosedLoop) -> None:
        self.rng = np.random.default_rng(self.seed)

    def measure(self, k: int, q: np.ndarray) -> np.ndarray:
        return q + self.sigma * self.rng.standard_normal(q.shape)


class CommandDelay(Disturbance):
    """The command reaches the drives ``periods`` control periods late (zero before)."""

    def __init__(self, periods: int) -> None:
        self.periods = periods
        self.queue: deque[np.ndarray] = deque()

    def reset(self, loop: ClosedLoop) -> None:
        self.queue = deque(np.zeros(loop.robot.nv) for _ in range(self.periods))

    def command(self, k: int, qdot: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        self.queue.append(qdot)
        return self.queue.popleft()


class Saturation(Disturbance):
    """Drives that cannot exceed their rated speeds: θ̇ clipped to the bounds at the true q."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    def command(self, k: int, qdot: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        lower, upper = self.robot.velocity_bounds(q_true)
        return np.clip(qdot, lower, upper)


class TrackingLag(Disturbance):
    r"""First-order lag of time constant τ on the executed speed (exact discretisation).

    .. math::  \dot\theta_{exec} \leftarrow \dot\theta_{exec}
               + (1 - e^{-\delta t/\tau})(\dot\theta_{cmd} - \dot\theta_{exec})

    τ is a scalar, or one value per joint (nv,) with τ_i = 0 for a joint without lag.
    """

    def __init__(self, tau: float | npt.ArrayLike) -> None:
        if np.ndim(tau) == 0:
            self.tau: float | np.ndarray = as_positive(tau, "lag")
        else:
            self.tau = np.array(tau, dtype=float)
            if not np.all(np.isfinite(self.tau)) or np.any(self.tau < 0):
                raise InvalidInputError(f"lag must be finite and >= 0 per joint, got {tau!r}")
        self.state: np.ndarray | None = None

    def reset(self, loop: ClosedLoop) -> None:
        self.state = np.zeros(loop.robot.nv)

    def _gain(self, dt: float) -> float | np.ndarray:
        if isinstance(self.tau, float):
            return 1.0 - math.exp(-dt / self.tau)
        with np.errstate(divide="ignore"):  # τ_i = 0: gain 1, no lag on that joint
            return np.where(self.tau > 0, -np.expm1(-dt / self.tau), 1.0)

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        assert self.state is not None
        self.state = self.state + self._gain(dt) * (qdot - self.state)
        return self.state


@dataclass
class RunLog:
    """Everything logged at the control instants (N samples), enough to recompute every
    metric with MuJoCo alone (:func:`cjik.metrics.compute`; :meth:`save` / :meth:`load`).

    Arrays (joint order = ``joint_names``; world axes unless said):
        t (N,) [s]; q, qdot (N, nv): the true (MuJoCo) positions and speeds;
        q_measured (N, nv): what the controller read; qdot_cmd (N, nv): what the
        controller sent (the solver's output, or the supervisor's stop ramp);
        qdot_drive (N, nv): what reached the drives (after delay/drops/saturation);
        p_des (N, 3), R_des (N, 3, 3), twist_des (N, 6): the desired pose and twist
        (NaN where no solve ran); twist_cmd (N, 6): the pose law's ū; solve_time (N,)
        [s]; status (N,) str (a :class:`cjik.Status` value, "skipped" where no solve ran);
        constraint_residual (N,): the solver's |A θ̇ − target|; contact_steps (N,):
        physics steps with a robot–structure contact in the period after sample k;
        qdot_solver (N, nv): the solver's own output (qdot_cmd is what the controller
        sent: the same, unless the supervisor replaced it; NaN where no solve ran);
        believed_axis_distance (N,) [m]: the opening's distance from the link axis as
        the controller sees it (its measured q, its model, its believed opening);
        supervisor (N,) str: "ok", "warn" or "stop" per sample ("" without one).
    Supervisor: events (str per event, "t=… s (k=…) stop axis_distance: …"),
        stop_rule ("" when it never stopped), stop_time [s] (NaN when it never stopped).
    Metadata: scene (the simulated MJCF text), ee_site, insertion_body,
        insertion_point (body frame) and insertion_rotation of F_r at t = 0 (the
        material point the paper's Fig. 8 follows), opening_centre (world),
        velocity_limits, flipper_length/flipper_speed_limit/flipper_index, solver,
        task, mode, rate [Hz], timestep [s]; faults (a description of the injected
        faults, "" for none).

    Fields with defaults may be missing from logs written before they existed.
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    q_measured: np.ndarray
    qdot_cmd: np.ndarray
    qdot_drive: np.ndarray
    p_des: np.ndarray
    R_des: np.ndarray
    twist_des: np.ndarray
    twist_cmd: np.ndarray
    solve_time: np.ndarray
    status: np.ndarray
    constraint_residual: np.ndarray
    contact_steps: np.ndarray
    scene: str
    joint_names: tuple[str, ...]
    ee_site: str
    insertion_body: str
    insertion_point: np.ndarray
    insertion_rotation: np.ndarray
    opening_centre: np.ndarray
    velocity_limits: np.ndarray
    flipper_index: int
    flipper_length: float
    flipper_speed_limit: float
    solver: str
    task: str
    mode: str
    rate: float
    timestep: float
    qdot_solver: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    believed_axis_distance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    supervisor: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    events: tuple[str, ...] = ()
    stop_rule: str = ""
    stop_time: float = float("nan")
    faults: str = ""

    _STRINGS = (
        "scene",
        "ee_site",
        "insertion_body",
        "solver",
        "task",
        "mode",
        "stop_rule",
        "faults",
    )
    _SCALARS = (
        "flipper_index",
        "flipper_length",
        "flipper_speed_limit",
        "rate",
        "timestep",
        "stop_time",
    )
    _TUPLES = ("joint_names", "events")

    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (no pickles: strings are unicode arrays)."""
        arrays: dict[str, np.ndarray] = {}
        for name, value in vars(self).items():
            if name in self._TUPLES:
                arrays[name] = np.array(value, dtype=str)
            elif name in self._STRINGS or name in ("status", "supervisor"):
                arrays[name] = np.asarray(value, dtype=str)
            else:
                arrays[name] = np.asarray(value)
        path = Path(path)
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        """Read a log written by :meth:`save`."""
        try:
            with np.load(path, allow_pickle=False) as npz:
                values = {k: npz[k] for k in npz.files}
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"cannot read run log {path}: {exc}") from exc
        fields = cls.__dataclass_fields__
        required = [
            n for n, f in fields.items() if f.default is MISSING and f.default_factory is MISSING
        ]
        missing = [name for name in required if name not in values]
        if missing:
            raise InvalidInputError(f"{path} is not a cjik run log (missing {', '.join(missing)})")
        kwargs: dict[str, object] = {}
        for name in fields:
            if name not in values:  # an older log: the field's default
                continue
            value = values[name]
            if name in cls._STRINGS:
                kwargs[name] = str(value)
            elif name in cls._TUPLES:
                kwargs[name] = tuple(str(v) for v in value)
            elif name == "flipper_index":
                kwargs[name] = int(value)
            elif name in cls._SCALARS:
                kwargs[name] = float(value)
            else:
                kwargs[name] = value
        return cls(**kwargs)  # type: ignore[arg-type]


class ClosedLoop:
    """The solver in closed loop with the simulated robot (see the module docstring).

    Args:
        robot: the controller's robot model (the same MJCF as the scene's robot, or a
            perturbed one to study model error).
        scene: the simulated scene (:func:`cjik.scene.build_scene`).
        solver: a cjik solver for ``robot`` and ``constraint``.
        trajectory: anything with ``bind(start, insertion_rotation) -> Reference``.
        law: the pose law (eq. 21-22).
        rate: control rate [Hz]; 1 / rate must be a whole number of physics steps.
        duration: run length [s]; samples at t = 0, T, ..., the last one at or before it.
        options: :class:`SimOptions`.
        disturbances: more disturbances, applied after the built-in ones.
        q0: start configuration (default: the robot's ``home`` keyframe).
        task: a name recorded in the log.
        supervisor: a :class:`cjik.supervisor.Supervisor` between the solver and the
            drives (None: the solver's output goes to the drives as is).
        planned_rate: the rate [Hz] the controller was designed for; the solver is given
            dt = 1/planned_rate while the loop runs at ``rate`` (a control rate lower
            than planned; default: ``rate``).
        faults: a description of the injected faults, recorded in the log.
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
        self._pos_act, self._vel_act = self._servos(model)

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
    def run(self, progress: bool = False) -> RunLog:
        """Run the loop from q0 and return the log (``progress``: a tqdm bar on stderr)."""
        robot, scene = self.robot, self.scene
        model = scene.model
        data = mujoco.MjData(model)
        idx = scene.qpos_index
        data.qpos[idx] = self.q0
        mujoco.mj_forward(model, data)
        q_ref = self.q0.copy()  # the position servos' reference, integrated from θ̇
        for d in self.disturbances:
            d.reset(self)
        c = self.constraint
        c.reset()
        reset = getattr(self.solver, "reset", None)  # cjik solvers keep a little state
        if callable(reset):
            reset()
        supervisor = self.supervisor
        if supervisor is not None:
            supervisor.reset(self)

        n, nv = self.samples, robot.nv
        log = {
            name: np.zeros((n, nv))
            for name in ("q", "qdot", "q_measured", "qdot_cmd", "qdot_drive", "qdot_solver")
        }
        log.update(
            p_des=np.full((n, 3), np.nan), R_des=np.full((n, 3, 3), np.nan),
            twist_des=np.full((n, 6), np.nan), twist_cmd=np.full((n, 6), np.nan),
            solve_time=np.zeros(n), constraint_residual=np.full(n, np.nan),
            contact_steps=np.zeros(n, dtype=int), believed_axis_distance=np.full(n, np.nan),
        )  # fmt: skip
        status = np.empty(n, dtype=object)
        state = np.full(n, "", dtype=object)
        reference: Reference | None = None
        point0, rotation0 = c.point.copy(), c.rotation.copy()

        with _progress(n, progress, f"{self.task or 'run'} [{self.solver.name}]") as bar:
            for k in range(n):
                t = k * self.period
                q_true = data.qpos[idx].copy()
                q_meas = q_true
                for d in self.disturbances:
                    q_meas = d.measure(k, q_meas)
                # with a supervisor a non-finite reading goes to it, not to the solver
                usable = supervisor is None or bool(np.all(np.isfinite(q_meas)))
                sol = None
                if usable and reference is None:  # t = 0: bind to the measured start pose
                    reference = self._engage(q_meas)
                    point0, rotation0 = c.point.copy(), c.rotation.copy()  # F_r at t = 0
                if usable and reference is not None:
                    target, twist_des = reference(t)
                    u = self.law(robot.ee_pose(q_meas), target, twist_des[:3], twist_des[3:])
                    sol = self.solver.solve(q_meas, u, self.solver_dt)
                    log["believed_axis_distance"][k] = c.axis_distance(q_meas)
                    values = dict(
                        p_des=target.translation, R_des=target.rotation, twist_des=twist_des,
                        twist_cmd=u, solve_time=sol.solve_time, qdot_solver=sol.qdot,
                        constraint_residual=sol.constraint_residual,
                    )  # fmt: skip
                    for name, value in values.items():
                        log[name][k] = value
                else:
                    log["qdot_solver"][k] = np.nan
                status[k] = "skipped" if sol is None else sol.status.value
                if supervisor is None:
                    assert sol is not None
                    cmd = sol.qdot
                else:
                    cmd, state[k] = supervisor.step(
                        k, t, q_meas, log["believed_axis_distance"][k], sol
                    )
                drive = cmd
                for d in self.disturbances:
                    drive = d.command(k, drive, q_true)
                log["q"][k], log["qdot"][k], log["q_measured"][k] = q_true, data.qvel[idx], q_meas
                log["qdot_cmd"][k], log["qdot_drive"][k] = cmd, drive
                if k < n - 1:  # the last sample is logged, its command not executed
                    log["contact_steps"][k] = self._advance(data, idx, drive, q_ref)
                bar.update(1)

        flipper = robot.flipper
        events = () if supervisor is None else tuple(str(e) for e in supervisor.events)
        stop = None if supervisor is None else supervisor.stop_event
        return RunLog(
            t=np.arange(n) * self.period,
            status=status.astype(str),
            scene=scene.xml,
            joint_names=robot.joint_names,
            ee_site=robot.ee_site,
            insertion_body=c.body,
            insertion_point=point0,
            insertion_rotation=rotation0,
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
            **log,
        )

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

    def _advance(
        self, data: mujoco.MjData, idx: np.ndarray, drive: np.ndarray, q_ref: np.ndarray
    ) -> int:
        """Execute the held command over one control period; physics steps in contact.

        Physics: every step the drives' speed (after the ``actuate`` hooks) is integrated
        into the position reference ``q_ref`` (updated in place) and given to the position
        and velocity servos. Kinematic: one Euler step q += θ̇ T.
        """
        model, monitor = self.scene.model, self.scene.monitor
        if self.options.mode == "kinematic":
            executed = drive
            for d in self.disturbances:
                executed = d.actuate(self.period, executed)
            data.qpos[idx] += executed * self.period
            data.qvel[idx] = executed
            data.time += self.period
            mujoco.mj_fwdPosition(model, data)  # kinematics and collisions
            return int(monitor.count(data) > 0)
        in_contact = 0
        for _ in range(self.substeps):
            executed = drive
            for d in self.disturbances:
                executed = d.actuate(self.timestep, executed)
            q_ref += executed * self.timestep
            data.ctrl[self._pos_act] = q_ref
            data.ctrl[self._vel_act] = executed
            mujoco.mj_step(model, data)
            in_contact += monitor.count(data) > 0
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
