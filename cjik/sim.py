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
saturation, tracking lag); pass more to :class:`ClosedLoop` (dropped cycles, stalled
joints, flipper slip...). Model error is a controller ``robot`` built from another file.
"""

from __future__ import annotations

import math
import sys
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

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

MODES = ("physics", "kinematic")


@dataclass(frozen=True)
class SimOptions:
    """How the loop is simulated.

    Attributes:
        mode: "physics" (MuJoCo dynamics, servos) or "kinematic" (q += θ̇ T).
        noise: σ of the zero-mean Gaussian noise added to the measured joint positions
            [rad, m for the flipper height]: a scalar or one value per joint.
        delay: whole control periods between a solve and its command reaching the drives.
        lag: time constant τ [s] of a first-order lag between the command and the speed
            the drives execute (joint tracking lag); 0 = none.
        saturate: the drives clip each speed command at its limit (the flipper's 45 °/s
            mapped to a height speed at the current angle), as real drives do; False:
            they follow any command (a law's excess then shows only in the commands).
        seed: seed of the noise generator.
    """

    mode: str = "physics"
    noise: float | tuple[float, ...] = 0.0
    delay: int = 0
    lag: float = 0.0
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
        if not isinstance(self.delay, int) or isinstance(self.delay, bool) or self.delay < 0:
            raise InvalidInputError(
                f"delay must be an int >= 0 (control periods), got {self.delay!r}"
            )
        as_positive(self.lag, "lag", allow_zero=True)
        if not isinstance(self.saturate, bool):
            raise InvalidInputError(f"saturate must be true or false, got {self.saturate!r}")

    def disturbances(self, robot: Robot) -> list[Disturbance]:
        """The built-in disturbances these options ask for, in signal order."""
        out: list[Disturbance] = []
        noise = np.broadcast_to(np.asarray(self.noise, dtype=float), (robot.nv,))
        if np.any(noise > 0):
            out.append(SensorNoise(noise, self.seed))
        if self.delay:
            out.append(CommandDelay(self.delay))
        if self.saturate:
            out.append(Saturation(robot))
        if self.lag > 0:
            out.append(TrackingLag(self.lag))
        return out


class Disturbance:
    """A fault or imperfection of the loop; override the hooks it acts on.

    The loop calls, in the order the disturbances are given: ``reset`` once before the
    run, ``measure`` on the controller's reading, ``command`` on the controller's output
    once per control period, ``actuate`` on the drives' speed every physics step.
    Hooks receive and return (nv,) arrays and must not modify their input.
    """

    def reset(self, loop: ClosedLoop) -> None:
        """Prepare for a run (seed generators, clear buffers)."""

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
    """

    def __init__(self, tau: float) -> None:
        self.tau = as_positive(tau, "lag")
        self.state: np.ndarray | None = None

    def reset(self, loop: ClosedLoop) -> None:
        self.state = np.zeros(loop.robot.nv)

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        assert self.state is not None
        self.state = self.state + (1.0 - math.exp(-dt / self.tau)) * (qdot - self.state)
        return self.state


@dataclass
class RunLog:
    """Everything logged at the control instants (N samples), enough to recompute every
    metric with MuJoCo alone (:func:`cjik.metrics.compute`; :meth:`save` / :meth:`load`).

    Arrays (joint order = ``joint_names``; world axes unless said):
        t (N,) [s]; q, qdot (N, nv): the true (MuJoCo) positions and speeds;
        q_measured (N, nv): what the controller read; qdot_cmd (N, nv): the solver's
        output; qdot_drive (N, nv): what reached the drives (after delay/saturation);
        p_des (N, 3), R_des (N, 3, 3), twist_des (N, 6): the desired pose and twist;
        twist_cmd (N, 6): the pose law's ū; solve_time (N,) [s]; status (N,) str;
        constraint_residual (N,): the solver's |A θ̇ − target|; contact_steps (N,):
        physics steps with a robot–structure contact in the period after sample k.
    Metadata: scene (the simulated MJCF text), ee_site, insertion_body,
        insertion_point (body frame) and insertion_rotation of F_r at t = 0 (the
        material point the paper's Fig. 8 follows), opening_centre (world),
        velocity_limits, flipper_length/flipper_speed_limit/flipper_index, solver,
        task, mode, rate [Hz], timestep [s].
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

    _STRINGS = ("scene", "ee_site", "insertion_body", "solver", "task", "mode")
    _SCALARS = ("flipper_index", "flipper_length", "flipper_speed_limit", "rate", "timestep")

    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (no pickles: strings are unicode arrays)."""
        arrays: dict[str, np.ndarray] = {}
        for name, value in vars(self).items():
            if name == "joint_names":
                arrays[name] = np.array(value, dtype=str)
            elif name in self._STRINGS or name == "status":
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
        missing = [name for name in cls.__dataclass_fields__ if name not in values]
        if missing:
            raise InvalidInputError(f"{path} is not a cjik run log (missing {', '.join(missing)})")
        kwargs: dict[str, object] = {}
        for name in cls.__dataclass_fields__:
            value = values[name]
            if name in cls._STRINGS:
                kwargs[name] = str(value)
            elif name == "joint_names":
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

        n, nv = self.samples, robot.nv
        log = {
            name: np.zeros((n, nv))
            for name in ("q", "qdot", "q_measured", "qdot_cmd", "qdot_drive")
        }
        log.update(
            p_des=np.zeros((n, 3)), R_des=np.zeros((n, 3, 3)), twist_des=np.zeros((n, 6)),
            twist_cmd=np.zeros((n, 6)), solve_time=np.zeros(n), constraint_residual=np.zeros(n),
            contact_steps=np.zeros(n, dtype=int),
        )  # fmt: skip
        status = np.empty(n, dtype=object)
        reference: Reference | None = None
        point0, rotation0 = c.point.copy(), c.rotation.copy()

        with _progress(n, progress, f"{self.task or 'run'} [{self.solver.name}]") as bar:
            for k in range(n):
                q_true = data.qpos[idx].copy()
                q_meas = q_true
                for d in self.disturbances:
                    q_meas = d.measure(k, q_meas)
                if reference is None:  # t = 0: bind the trajectory to the measured start pose
                    c.engage(q_meas, opening=scene.opening_centre)
                    point0, rotation0 = c.point.copy(), c.rotation.copy()  # F_r at t = 0
                    reference = self.trajectory.bind(robot.ee_pose(q_meas), c.pose(q_meas).rotation)
                target, twist_des = reference(k * self.period)
                u = self.law(robot.ee_pose(q_meas), target, twist_des[:3], twist_des[3:])
                sol = self.solver.solve(q_meas, u, self.period)
                drive = sol.qdot
                for d in self.disturbances:
                    drive = d.command(k, drive, q_true)
                values = dict(
                    q=q_true, qdot=data.qvel[idx], q_measured=q_meas, qdot_cmd=sol.qdot,
                    qdot_drive=drive, p_des=target.translation, R_des=target.rotation,
                    twist_des=twist_des, twist_cmd=u, solve_time=sol.solve_time,
                    constraint_residual=sol.constraint_residual,
                )  # fmt: skip
                for name, value in values.items():
                    log[name][k] = value
                status[k] = sol.status.value
                if k < n - 1:  # the last sample is logged, its command not executed
                    log["contact_steps"][k] = self._advance(data, idx, drive, q_ref)
                bar.update(1)

        flipper = robot.flipper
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
            **log,
        )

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
