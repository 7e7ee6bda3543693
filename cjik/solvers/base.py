r"""The one solver interface: ``Solver.solve(q, twist, dt) -> Solution``.

Every solver computes joint speeds θ̇ that make the end effector move with the
world-aligned twist ū = [v; ω] while the insertion constraint holds,
A θ̇ = −k c(q) (H V_0r = 0 plus drift feedback, DESIGN trap 3). What it achieved is
reported in a :class:`Solution`; a solver never raises for a configuration it cannot
handle (that is a status), only for misuse (bad input: :class:`cjik.CjikError`).

Discrete-time form (default when drift_gain > 0). The velocity-level constraint holds
at q, but over one control period the joints carry the insertion point along a
curve, so the opening error grows with dt. Each solve therefore predicts
q⁺ = q + θ̇ dt and corrects θ̇ with a few Gauss–Newton steps so that the position-level
constraint holds at the next sample:

.. math::  c(q + \dot\theta\,dt) = (1 - \min(k\,dt, 1))\, c(q),

moving the equality's target by A(q) δ, where δ is the Newton step that cancels the
predicted residual r with the exact Jacobian of c at q⁺ while keeping J_e δ = 0, and
solving again. ``discrete=False``, or drift_gain = 0 (the paper's velocity-only law),
turns it off.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.constraints.insertion import InsertionConstraint
from cjik.control.objectives import Objective
from cjik.exceptions import InvalidInputError
from cjik.limits import bound_violation, step_bounds
from cjik.model.robot import Robot
from cjik.validation import as_matrix, as_positive, as_vector

#: Named end-effector tasks: which components of the world-aligned twist [v; ω] to track.
#: "pointing" tracks the angular rates about the tool's x and y axes (they turn its z
#: axis, the pointing direction) and leaves the roll about z free.
TASKS = ("full", "position", "pointing", "position+pointing")


class Status(str, Enum):
    """Outcome of one solve."""

    OK = "ok"  #: command tracked, constraint met, bounds respected
    LIMITED = "limited"  #: bounds active: tracking reduced, constraint and bounds kept
    LIMITS_EXCEEDED = "limits_exceeded"  #: the law's output leaves the speed/position bounds
    CONSTRAINT_VIOLATED = "constraint_violated"  #: the output does not meet the constraint
    SINGULAR = "singular"  #: J_r (or A) near singular: damped or zero output
    INFEASIBLE = "infeasible"  #: constraint and bounds cannot hold together: zero output
    FAILED = "failed"  #: the backend failed: zero output


@dataclass
class Solution:
    """Result of one solve.

    Attributes:
        qdot: joint speeds θ̇ (nv,) [rad/s, m/s for the flipper height].
        status: what was achieved (:class:`Status`).
        constraint_velocity: achieved H V_0r = A θ̇ (r,) [m/s, rad/s].
        constraint_target: what it should be, −k c (r,).
        constraint_residual: max |A θ̇ − target|.
        twist_error: J_e θ̇ − ū (6,): end-effector twist missed.
        bound_violation: largest excess of θ̇ over the step's bounds (0 when inside).
        active_bounds: joints whose speed is on a bound.
        rank: numerical rank of the task Jacobian used (J_r for CJ solvers).
        sigma_min: smallest singular value of that Jacobian.
        solve_time: wall time of the whole solve [s].
        timings: split of solve_time [s] ("kinematics", "build", "solve").
        discrete_residual: max |c(q + θ̇ dt) − goal| predicted by the discrete-time form
            (NaN when it is off).
        message: human-readable detail of the status.
    """

    qdot: np.ndarray
    status: Status
    constraint_velocity: np.ndarray
    constraint_target: np.ndarray
    constraint_residual: float
    twist_error: np.ndarray
    bound_violation: float = 0.0
    active_bounds: tuple[str, ...] = ()
    rank: int = -1
    sigma_min: float = float("nan")
    solve_time: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    discrete_residual: float = float("nan")
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is Status.OK


class LazySolution(Solution):
    """A Solution whose ``sigma_min`` is computed on first read (the fast paths: the
    exact σ_min(J_r) costs an eigen-solve a control loop rarely reads). Give
    ``sigma_min`` as a zero-argument callable; reading it calls it once."""

    @property  # type: ignore[override]
    def sigma_min(self) -> float:
        value = self.__dict__["_sigma_min"]
        if callable(value):
            value = self.__dict__["_sigma_min"] = float(value())
        return value

    @sigma_min.setter
    def sigma_min(self, value: float | Callable[[], float]) -> None:
        self.__dict__["_sigma_min"] = value


@dataclass
class Step:
    """Everything one solve needs at q (computed once per step)."""

    q: np.ndarray
    twist: np.ndarray
    dt: float
    data: pin.Data
    J_e: np.ndarray  # (6, nv) world-aligned end-effector Jacobian
    A: np.ndarray  # (r, nv) constraint Jacobian
    target: np.ndarray  # (r,) -k c
    lower: np.ndarray  # (nv,) step speed bounds
    upper: np.ndarray
    problem: str | None = None  # why the constraint cannot be held here (solvers stop)
    error: np.ndarray | None = None  # (r,) c(q), the position-level constraint error
    S: np.ndarray | None = None  # (k, 6) task selection (None: the full 6-D twist)
    qdot0: np.ndarray | None = None  # (nv,) secondary objective's joint velocity, or None

    @property
    def J_task(self) -> np.ndarray:
        """S J_e: the rows of the end-effector Jacobian the task tracks."""
        return self.J_e if self.S is None else self.S @ self.J_e

    @property
    def twist_task(self) -> np.ndarray:
        """S ū: the tracked components of the command."""
        return self.twist if self.S is None else self.S @ self.twist


_CORRECTABLE = (Status.OK, Status.LIMITED, Status.SINGULAR)


class Solver(ABC):
    """Base of every cjik solver.

    Args:
        robot: the robot.
        constraint: the insertion constraint (engaged at the first solve if needed).
        drift_gain: k [1/s] of the drift feedback A θ̇ = −k c (DESIGN trap 3);
            0 gives the paper's velocity-only law.
        constraint_tol: residual above which the constraint counts as not met,
            relative to max(1, |ū|) [m/s].
        discrete: use the discrete-time form (module docstring) when drift_gain > 0.
        discrete_iterations: most Newton corrections per solve.
        discrete_tol: predicted position-level residual that ends them [m, rad]
            (5e-8: 50 nm; one Newton step gets there from the tens of µm of a 40 Hz
            step). The opening error then stays under discrete_tol / min(k dt, 1):
            0.2 µm at 40 Hz, 50 times under the 0.01 mm the opening is held to.
        task: which twist components to track: one of :data:`TASKS` ("full" default;
            "position+pointing" leaves the tool's roll free), or a (k, 6) selection
            matrix in world axes.
        secondary: secondary objective(s) (:mod:`cjik.control.objectives`) for the redundancy
            left by the task and the constraint; none by default.
        secondary_ramp: time [s] over which the secondary objective fades in after the
            first solve or :meth:`reset` (0: at once).
        fast: use the solver's fast path (:mod:`cjik.solvers.fast`) where it applies; it
            gives the readable path's numbers and hands every other case back to it.
    """

    name = "solver"

    def __init__(
        self,
        robot: Robot,
        constraint: InsertionConstraint,
        *,
        drift_gain: float = 10.0,
        constraint_tol: float = 1e-9,
        discrete: bool = True,
        discrete_iterations: int = 3,
        discrete_tol: float = 5e-8,
        task: str | npt.ArrayLike = "full",
        secondary: Objective | Sequence[Objective] | None = None,
        secondary_ramp: float = 1.0,
        fast: bool = True,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInputError(f"robot must be a cjik.Robot, got {type(robot).__name__}")
        if not isinstance(constraint, InsertionConstraint):
            raise InvalidInputError(
                f"constraint must be an InsertionConstraint, got {type(constraint).__name__}"
            )
        if constraint.robot is not robot:
            raise InvalidInputError("the constraint was built for another Robot instance")
        self.robot = robot
        self.constraint = constraint
        self.drift_gain = as_positive(drift_gain, "drift_gain", allow_zero=True)
        self.constraint_tol = as_positive(constraint_tol, "constraint_tol")
        if not isinstance(discrete, bool):
            raise InvalidInputError(f"discrete must be True or False, got {discrete!r}")
        if not isinstance(discrete_iterations, int) or discrete_iterations < 1:
            raise InvalidInputError(
                f"discrete_iterations must be an int >= 1, got {discrete_iterations!r}"
            )
        self.discrete = discrete
        self.discrete_iterations = discrete_iterations
        self.discrete_tol = as_positive(discrete_tol, "discrete_tol")
        self.task, self._task_matrix = self._check_task(task)
        if secondary is None:
            secondary = ()
        elif isinstance(secondary, Objective):
            secondary = (secondary,)
        self.secondary = tuple(secondary)
        if not all(isinstance(o, Objective) for o in self.secondary):
            raise InvalidInputError(
                "secondary must be cjik.control.objectives.Objective instance(s)"
            )
        self.secondary_ramp = as_positive(secondary_ramp, "secondary_ramp", allow_zero=True)
        self._secondary_time = 0.0
        if not isinstance(fast, bool):
            raise InvalidInputError(f"fast must be True or False, got {fast!r}")
        self.fast = fast
        self._fast = None  # a solver's fast path object (cjik.solvers.fast), if it has one
        self.data = robot.model.createData()
        self._next_data = robot.model.createData()  # kinematics at the predicted q⁺

    @staticmethod
    def _check_task(task: object) -> tuple[str, np.ndarray | None]:
        if isinstance(task, str):
            if task not in TASKS:
                raise InvalidInputError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
            return task, None
        S = as_matrix(task, (None, 6), "task selection")
        if S.shape[0] == 0 or np.linalg.matrix_rank(S) < S.shape[0]:
            raise InvalidInputError("a task selection matrix needs full row rank, k >= 1")
        return "custom", S

    def _selection(self, data: pin.Data) -> np.ndarray | None:
        """S (k, 6) for this step (the pointing rows follow the tool's current axes)."""
        if self.task == "full":
            return None
        if self.task == "custom":
            return self._task_matrix
        R = data.oMf[self.robot.ee_frame_id].rotation
        rows = []
        if "position" in self.task:
            rows.append(np.hstack([np.eye(3), np.zeros((3, 3))]))
        if "pointing" in self.task:
            rows.append(np.hstack([np.zeros((2, 3)), R[:, :2].T]))
        return np.vstack(rows)

    def reset(self) -> None:
        """Forget the state kept between solves (the secondary objective's fade-in)."""
        self._secondary_time = 0.0

    # -- template --------------------------------------------------------------
    def solve(self, q: npt.ArrayLike, twist: npt.ArrayLike, dt: float) -> Solution:
        """Joint speeds for the end-effector twist ū (6,) at q, for a step of dt [s]."""
        if self._fast is not None:
            solution = self._fast.solve(q, twist, dt)
            if solution is not None:
                return solution
        t0 = time.perf_counter()
        step = self.prepare(q, twist, dt)
        t1 = time.perf_counter()
        if step.problem is not None:
            solution = self._zero(step, Status.INFEASIBLE, step.problem)
        else:
            solution = self._solve(step)
            if self.discrete and self.drift_gain > 0.0 and solution.status in _CORRECTABLE:
                solution = self._correct_discrete(step, solution)
        t2 = time.perf_counter()
        solution.timings.setdefault("kinematics", t1 - t0)
        solution.timings.setdefault("solve", t2 - t1)
        solution.solve_time = t2 - t0
        return solution

    def prepare(self, q: npt.ArrayLike, twist: npt.ArrayLike, dt: float) -> Step:
        """Validate inputs, engage the constraint, and compute the step's kinematics."""
        robot = self.robot
        q = robot.check_q(q)
        twist = as_vector(twist, 6, "twist")
        dt = as_positive(dt, "dt")
        c = self.constraint
        if not c.engaged:
            c.engage(q)
        data = robot.update(q, self.data)  # q checked above
        problem = c.problem(data=data)
        J_e = pin.getFrameJacobian(
            robot.model, data, robot.ee_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        A = c.jacobian(data=data)
        error = c.error(data=data)
        target = -self.drift_gain * error
        lower, upper = step_bounds(robot, q, dt)
        qdot0 = None
        if self.secondary:
            # faded in over secondary_ramp: a self-motion that starts at full speed is a
            # step in the joint commands the drives cannot follow without a transient
            self._secondary_time += dt
            fade = (
                min(1.0, self._secondary_time / self.secondary_ramp) if self.secondary_ramp else 1.0
            )
            qdot0 = fade * sum(o.velocity(robot, q) for o in self.secondary)
        return Step(
            q,
            twist,
            dt,
            data,
            J_e,
            A,
            target,
            lower,
            upper,
            problem,
            error,
            self._selection(data),
            qdot0,
        )

    def _correct_discrete(self, step: Step, solution: Solution) -> Solution:
        """Newton steps on c(q + θ̇ dt) = (1 − min(k dt, 1)) c(q) (module docstring).

        Each step finds the smallest δ with J_e δ = 0 and J_c(q⁺) δ dt = −r (J_c the exact
        Jacobian of c at the predicted q⁺, r the predicted residual) and moves the
        equality's target by A(q) δ, so every solver keeps its own A θ̇ = target form.
        """
        c = self.constraint
        goal = (1.0 - min(self.drift_gain * step.dt, 1.0)) * step.error
        for _ in range(self.discrete_iterations):
            data = self.robot.update(step.q + solution.qdot * step.dt, self._next_data)
            residual = c.error(data=data) - goal
            solution.discrete_residual = float(np.max(np.abs(residual)))
            if solution.discrete_residual <= self.discrete_tol:
                return solution
            M = np.vstack([step.J_task, c.error_jacobian(data=data)])
            rhs = np.concatenate([np.zeros(M.shape[0] - residual.size), -residual / step.dt])
            delta = np.linalg.lstsq(M, rhs, rcond=None)[0]
            step.target = step.target + step.A @ delta
            corrected = self._solve(step)
            if corrected.status not in _CORRECTABLE:
                return solution  # keep the last usable solution
            solution = corrected
        data = self.robot.placements(step.q + solution.qdot * step.dt, self._next_data)
        solution.discrete_residual = float(np.max(np.abs(c.error(data=data) - goal)))
        return solution

    @abstractmethod
    def _solve(self, step: Step) -> Solution:
        """Compute the Solution for a prepared step."""

    # -- helpers ---------------------------------------------------------------
    def _solution(self, step: Step, qdot: np.ndarray, status: Status, **fields: object) -> Solution:
        """Fill the residuals of θ̇ and upgrade the status if the constraint is not met."""
        achieved = step.A @ qdot
        residual = float(np.max(np.abs(achieved - step.target))) if achieved.size else 0.0
        violation = bound_violation(qdot, step.lower, step.upper)
        message = str(fields.pop("message", ""))
        tol = self.constraint_tol * max(1.0, float(np.linalg.norm(step.twist)))
        if residual > tol and status in (Status.OK, Status.LIMITED, Status.LIMITS_EXCEEDED):
            status = Status.CONSTRAINT_VIOLATED
            message = (message + "; " if message else "") + (
                f"constraint residual {residual:.3g} exceeds {tol:.3g}"
            )
        return Solution(
            qdot=qdot,
            status=status,
            constraint_velocity=achieved,
            constraint_target=step.target.copy(),
            constraint_residual=residual,
            twist_error=step.J_e @ qdot - step.twist,
            bound_violation=violation,
            message=message,
            **fields,  # type: ignore[arg-type]
        )

    def _zero(self, step: Step, status: Status, message: str, **fields: object) -> Solution:
        """The safe output: zero joint speeds, with the reason."""
        qdot = np.zeros(self.robot.nv)
        achieved = step.A @ qdot
        return Solution(
            qdot=qdot,
            status=status,
            constraint_velocity=achieved,
            constraint_target=step.target.copy(),
            constraint_residual=float(np.max(np.abs(step.target))) if step.target.size else 0.0,
            twist_error=-step.twist,
            message=message,
            **fields,  # type: ignore[arg-type]
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, constraint={self.constraint!r})"
