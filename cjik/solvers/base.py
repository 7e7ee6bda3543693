r"""The one solver interface: ``Solver.solve(q, twist, dt, previous=None) -> Solution``, and
the status rule every solver shares.

Every solver computes joint speeds θ̇ that make the end effector move with the
world-aligned twist ū = [v; ω] while the insertion constraint holds. What it achieved
is reported in a :class:`Solution`; a solver never raises for a configuration it cannot
handle (that is a status), only for misuse (bad input: :class:`cjik.CjikError`).

**Bounds.** θ̇ is held inside the step's bounds (:mod:`cjik.limits`): the speed limits and
the ranges over T and, when the caller gives the previous step's speeds θ̇⁻ (``previous``),
the acceleration limits |θ̇ − θ̇⁻| ≤ a_max T (``previous=None``: none; the ``"urdf"`` profile
has none either). With acceleration bounds zero may be outside the bounds (a joint faster
than a_max T cannot stop in one step); where the solvers would fall back on standing still,
they fall back on :func:`cjik.limits.slowest` — the speeds inside the bounds closest to it,
zero where zero is inside.

**Velocity level** (``discrete=False``): A θ̇ = b = −k c(q), the paper's H V_0r = 0 (eq. 10)
with drift feedback on the position-level error c (the opening's offset from the link
axis, k = ``drift_gain``; k = 0 is the paper's velocity-only law).

**Discrete-time form** (default when k > 0). The velocity-level constraint holds at q, but
over a control period T the joints carry the link along a curve, so the opening error
grows with T. The solver therefore promises the position-level constraint at the next
sample,

.. math::  c(q + \dot\theta\,T) = g = (1 - \min(kT, 1))\, c(q),

and meets it by sequential linearisation: each iterate solves the solver's own problem
(the analytic law, or the QP with its bounds: one problem, not a correction on top of
its answer) with the equality

.. math::  J_c(q^+_j)\,\dot\theta = (g - c(q^+_j))/T + J_c(q^+_j)\,\dot\theta_j,
           \qquad q^+_j = q + \dot\theta_j T,

J_c the exact Jacobian of c, starting from standing still (θ̇_0 = 0, q⁺_0 = q: the
first equality is J_c(q) θ̇ = (g − c(q))/T, the velocity-level one up to the difference
between J_c and A, which vanishes with c). An iterate is accepted only if its predicted residual
|c(q + θ̇T) − g| falls, backtracking along it (θ̇_j + α(θ̇ − θ̇_j), α = 1, ½, ¼, ⅛: a blend of
two speeds inside the bounds is inside them). If the promise is not reached within ``discrete_iterations`` and
the predicted error ‖c(q⁺)‖ exceeds ‖c(q)‖ (standing still would not increase it), θ̇ is
blended towards the slowest speeds the bounds allow, θ̇_s = θ̇_0 + s(θ̇ − θ̇_0) with
θ̇_0 = :func:`cjik.limits.slowest` (zero without acceleration bounds) and s = ½, ¼, …, until
it does not: no step increases the opening error (within ``discrete_tol``) — where the bounds
contain zero. Where they do not (the arm faster than a_max T can stop), standing still is no
option and no blend is sure to keep ‖c(q⁺)‖ ≤ ‖c(q)‖: the step is the blend with the smallest
predicted ‖c(q⁺)‖ (the solver's own θ̇ among them), reported as ``correction_limited`` with
the growth.

**Statuses** (one rule, :meth:`Solver._classify`, for every solver): a Solution lists every
condition that applies in ``conditions`` (most severe first) and ``status`` is the first;
``message`` joins their details. OK: tracked, constraint promise met, inside the bounds.
LIMITED: a bound is active (tracking traded). CORRECTION_LIMITED: the step misses the
promised decay of c — the bounds keep it from it (the best the bounds allow is done), or,
with no bound active, the linearisations did not reach it; the message says which, with the
predicted ‖c(q⁺)‖. SINGULAR: σ_min(J_r) below ``singular_threshold``, or the
twist not tracked with no bound active (J_r rank-deficient or not square); or A singular
(zero output). LIMITS_EXCEEDED: θ̇ leaves the step's bounds (only the literal laws,
``on_limit="report"``). CONSTRAINT_VIOLATED: the output does not meet the constraint it
could have met (``on_limit="clip"``, the paper's eq. 12 for m < 6). INFEASIBLE: the
constraint cannot be held at q (zero output). FAILED: the backend failed (zero output).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.constraints.insertion import InsertionConstraint
from cjik.control.objectives import Objective
from cjik.exceptions import InvalidInputError
from cjik.limits import HeightReading, active_bounds, bound_violation, slowest, step_bounds
from cjik.linalg import constrained_singular_values
from cjik.model.robot import Robot
from cjik.validation import as_matrix, as_period, as_positive, as_twist, as_vector

#: Named end-effector tasks: which components of the world-aligned twist [v; ω] to track.
#: "pointing" tracks the angular rates about the tool's x and y axes (they turn its z
#: axis, the pointing direction) and leaves the roll about z free.
TASKS = ("full", "position", "pointing", "position+pointing")

TRACKING_TOL = 1e-6  #: twist tracked when |S(J_e θ̇ − ū)| ≤ TRACKING_TOL · max(1, |ū|)
SECONDARY_TRACKING_TOL = 1e-2  #: the same with a weighted secondary objective on
BOUND_TOL = 1e-12  #: θ̇ leaves a bound when it is beyond it by more than this · max(1, |bound|)


class Status(str, Enum):
    """Outcome of one solve (module docstring: the status rule)."""

    OK = "ok"  #: command tracked, constraint promise met, bounds respected
    LIMITED = "limited"  #: a bound is active: tracking reduced, constraint and bounds kept
    #: the bounds keep the step from the promised decay of the opening error (best done)
    CORRECTION_LIMITED = "correction_limited"
    SINGULAR = "singular"  #: J_r (or A) near singular: damped or least-squares or zero output
    LIMITS_EXCEEDED = "limits_exceeded"  #: the law's output leaves the speed/position bounds
    CONSTRAINT_VIOLATED = "constraint_violated"  #: the output does not meet the constraint
    INFEASIBLE = "infeasible"  #: the constraint cannot be held here: zero output
    FAILED = "failed"  #: the backend failed: zero output


#: Most severe first: a Solution's ``status`` is the most severe of its ``conditions``.
SEVERITY: tuple[Status, ...] = (
    Status.FAILED,
    Status.INFEASIBLE,
    Status.CONSTRAINT_VIOLATED,
    Status.LIMITS_EXCEEDED,
    Status.CORRECTION_LIMITED,
    Status.SINGULAR,
    Status.LIMITED,
    Status.OK,
)


@dataclass
class Solution:
    """Result of one solve.

    Attributes:
        qdot: joint speeds θ̇ (nv,) [rad/s, m/s for the flipper height].
        status: the most severe of ``conditions`` (:class:`Status`).
        conditions: every status that applies, most severe first (``(OK,)`` when clean).
        constraint_velocity: achieved H V_0r = A(q) θ̇ (r,) [m/s, rad/s].
        constraint_target: the velocity-level target −k c(q) (r,).
        constraint_residual: max |A(q) θ̇ + k c(q)|: the velocity-level promise. (The
            discrete-time form promises c(q + θ̇T) = g instead: ``discrete_residual``; its
            θ̇ differs from the velocity-level one by what the curvature over T costs.)
        twist_error: J_e θ̇ − ū (6,): end-effector twist missed.
        bound_violation: largest excess of θ̇ over the step's bounds (0 when inside).
        active_bounds: joints whose speed is on a bound.
        rank: numerical rank of J_r, the constrained Jacobian (eq. 17), for every solver.
        sigma_min: smallest singular value of J_r.
        constraint_rank, constraint_sigma_min: the same of A (r×nv).
        solve_time: wall time of the whole solve [s].
        timings: split of solve_time [s] ("kinematics", "build", "solve", ...).
        discrete_residual: max |c(q + θ̇T) − g| predicted by the discrete-time form (NaN
            when it is off).
        predicted_error: ‖c(q + θ̇T)‖ predicted by the discrete-time form (NaN when off).
        message: human-readable detail of the conditions.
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
    conditions: tuple[Status, ...] = ()
    constraint_rank: int = -1
    constraint_sigma_min: float = float("nan")
    predicted_error: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status is Status.OK


@dataclass
class Step:
    """Everything one solve needs at q (computed once per step).

    ``A`` and ``target`` are the equality the solver's problem holds, A θ̇ = target: the
    velocity-level one (A(q), −k c) or, in the discrete-time form, an iterate's
    linearisation of c(q + θ̇T) = g (:meth:`Solver._solve_discrete`).
    """

    q: np.ndarray
    twist: np.ndarray
    dt: float
    data: pin.Data
    J_e: np.ndarray  # (6, nv) world-aligned end-effector Jacobian
    A: np.ndarray  # (r, nv) constraint Jacobian of the equality
    target: np.ndarray  # (r,) its right-hand side
    lower: np.ndarray  # (nv,) step speed bounds
    upper: np.ndarray
    problem: str | None = None  # why the constraint cannot be held here (solvers stop)
    error: np.ndarray | None = None  # (r,) c(q), the position-level constraint error
    S: np.ndarray | None = None  # (k, 6) task selection (None: the full 6-D twist)
    qdot0: np.ndarray | None = None  # (nv,) secondary objective's joint velocity, or None
    previous: np.ndarray | None = None  # (nv,) the previous step's speeds (acceleration bounds)

    @property
    def J_task(self) -> np.ndarray:
        """S J_e: the rows of the end-effector Jacobian the task tracks."""
        return self.J_e if self.S is None else self.S @ self.J_e

    @property
    def twist_task(self) -> np.ndarray:
        """S ū: the tracked components of the command."""
        return self.twist if self.S is None else self.S @ self.twist


@dataclass
class Attempt:
    """What a solver's problem gave for one :class:`Step` (before the status rule).

    Attributes:
        qdot: joint speeds (nv,).
        notes: conditions the solver itself found, with their details (damping at a
            singularity, a relaxed equality, a backend failure...).
        relaxed: the equality could not hold inside the bounds; the solver met the
            closest target the bounds allow instead (CORRECTION_LIMITED).
        zero: the safe zero output of a failure.
        rank, sigma_min: of J_r (σ_min may be a callable, read lazily).
        constraint_rank, constraint_sigma_min: of A.
        timings: the solver's own split [s].
        info: details that are no condition (a backend result corrected...), for the message.
    """

    qdot: np.ndarray
    notes: dict[Status, list[str]] = field(default_factory=dict)
    relaxed: bool = False
    zero: bool = False
    rank: int = -1
    sigma_min: float | Callable[[], float] = float("nan")
    constraint_rank: int = -1
    constraint_sigma_min: float = float("nan")
    timings: dict[str, float] = field(default_factory=dict)
    info: list[str] = field(default_factory=list)

    def note(self, status: Status, detail: str = "") -> None:
        self.notes.setdefault(status, [])
        if detail:
            self.notes[status].append(detail)


_LINE_SEARCH = (1.0, 0.5, 0.25, 0.125)
#: the options a compiled step (cjik.solvers.kernel.CompiledStep) keeps a copy of
_KERNEL_OPTIONS = frozenset(
    {"drift_gain", "constraint_tol", "discrete", "discrete_iterations", "discrete_tol",
     "singular_threshold", "damping", "weights", "height_reading"}
)  # fmt: skip


# -- the conditions' texts (one place: the readable path and the compiled kernel's
# Solutions say the same words for the same numbers) -----------------------------------------
def note_on_bound(joints: Sequence[str]) -> str:
    return f"on a bound: {', '.join(joints)} (tracking reduced)"


def note_twist_missed(miss: float, rank: int) -> str:
    return (
        f"twist missed by {miss:.3g} with no bound active: J_r "
        f"(rank {rank}) cannot track it (least squares)"
    )


def note_relaxed(residual: float) -> str:
    return f"the bounds allow the drift correction only to within {residual:.3g}"


def note_decay(predicted: float, standing: float, promised: float, bounded: bool) -> str:
    # (the bounds are named only when the last iterate sat on one or relaxed the equality)
    why = (
        "the bounds keep the opening error from its promised decay"
        if bounded
        else "the linearisations did not reach the opening error's promised decay (no bound active)"
    )
    return (
        f"{why}: predicted |c(q⁺)| = {predicted:.3g} (|c(q)| = {standing:.3g}, "
        f"promised {promised:.3g})"
    )


def _scale(s: float) -> str:
    # (a scale of a few 1e-16 is round-off on a zero one: the bound leaves no motion)
    return "0" if s < 1e-12 else f"{s:.4g}"


def note_no_growth(scale: float) -> str:
    return f"speeds scaled by {_scale(scale)} so the opening error does not grow"


def note_least_growth(scale: float) -> str:
    return (
        f"speeds blended by {_scale(scale)} towards the slowest the acceleration bounds allow: "
        "the least growth of the opening error they leave"
    )


def note_scaled(scale: float) -> str:
    return f"speeds scaled by {_scale(scale)} to meet the bounds"


def note_scaled_all(scale: float) -> str:
    return f"speeds scaled by {_scale(scale)} (drift correction included) to meet the bounds"


def conditions_and_message(
    notes: dict[Status, list[str]], info: Sequence[str] = ()
) -> tuple[tuple[Status, ...], str]:
    """(conditions most severe first, the message joining their details)."""
    conditions = tuple(s for s in SEVERITY if s in notes) or (Status.OK,)
    details = [d for s in SEVERITY if s in notes for d in notes[s]] + list(info)
    return conditions, "; ".join(details)


class Solver(ABC):
    """Base of every cjik solver.

    Args:
        robot: the robot.
        constraint: the insertion constraint (engaged at the first solve if needed).
        drift_gain: k [1/s] of the drift feedback A θ̇ = −k c; 0 gives the paper's
            velocity-only law.
        constraint_tol: residual above which an equality counts as not met, relative to
            max(1, |ū|) [m/s].
        discrete: use the discrete-time form (module docstring) when drift_gain > 0.
        discrete_iterations: most linearisations per solve.
        discrete_tol: predicted position-level residual that ends them [m, rad]
            (5e-8: 50 nm; one iterate gets there from the tens of µm of a 40 Hz step).
            The opening error then stays under discrete_tol / min(k dt, 1): 0.2 µm at
            40 Hz, 50 times under the 0.01 mm the opening is held to.
        task: which twist components to track: one of :data:`TASKS` ("full" default;
            "position+pointing" leaves the tool's roll free), or a (k, 6) selection
            matrix in world axes.
        secondary: secondary objective(s) (:mod:`cjik.control.objectives`) for the
            redundancy left by the task and the constraint; none by default.
        secondary_ramp: time [s] over which the secondary objective fades in after the
            first solve or :meth:`reset` (0: at once).
        singular_threshold: σ_min(J_r) below which the step is SINGULAR (the analytic law
            also starts damping there).
        fast: use the compiled step kernel (:mod:`cjik.solvers.kernel`) where it applies;
            it gives the readable path's numbers and hands every other case back to it.
    """

    name = "solver"
    #: the solver keeps its bounds and its constraint (the literal and the clipping laws do
    #: not): the discrete-time form then makes sure no step increases the opening error
    #: where standing still is inside the bounds, and keeps its growth least where not
    guards_opening = True

    def __init__(
        self,
        robot: Robot,
        constraint: InsertionConstraint,
        *,
        drift_gain: float = 10.0,
        constraint_tol: float = 1e-9,
        discrete: bool = True,
        discrete_iterations: int = 4,
        discrete_tol: float = 5e-8,
        task: str | npt.ArrayLike = "full",
        secondary: Objective | Sequence[Objective] | None = None,
        secondary_ramp: float = 1.0,
        singular_threshold: float = 1e-3,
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
        self.singular_threshold = as_positive(singular_threshold, "singular_threshold")
        self._secondary_time = 0.0
        if not isinstance(fast, bool):
            raise InvalidInputError(f"fast must be True or False, got {fast!r}")
        self.fast = fast
        #: how the flipper height in q is read (cjik.limits.HeightReading; None: as
        #: measured): the step's flipper bounds are then the flippers' own, mapped
        self.height_reading: HeightReading | None = None
        self._fast = None  # the solver's compiled step (cjik.solvers.kernel), if it has one
        self.data = robot.model.createData()
        self._next_data = robot.model.createData()  # kinematics at the predicted q⁺

    # a compiled step does not pickle: a copy of the solver attaches its own
    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state.pop("solve", None)
        state["_fast"] = None
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        kernel = state.get("_kernel")  # (attach, qp) of cjik.solvers.kernel, if it had one
        if kernel is not None:
            attach, qp = kernel  # type: ignore[misc]
            attach(self, qp)

    def __setattr__(self, name: str, value: object) -> None:
        # the compiled step holds a copy of the options: re-send them when one changes
        if name == "height_reading" and not (value is None or isinstance(value, HeightReading)):
            raise InvalidInputError(
                f"height_reading must be a cjik.limits.HeightReading or None, got {value!r}"
            )
        object.__setattr__(self, name, value)
        if name in _KERNEL_OPTIONS:
            fast = self.__dict__.get("_fast")
            if fast is not None:
                fast.sync_options()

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

    def sigma_min_at(self, q: npt.ArrayLike) -> float:
        """σ_min(J_r) at q, as a Solution reports it (the task's rows, J_r on null(A))."""
        data = self.robot.update(self.robot.check_q(q), self._next_data)
        J_e = pin.getFrameJacobian(
            self.robot.model, data, self.robot.ee_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        S = self._selection(data)
        sj, _, _ = constrained_singular_values(
            J_e if S is None else S @ J_e, self.constraint.jacobian(data=data)
        )
        return float(sj[-1]) if sj.size else 0.0

    def reset(self) -> None:
        """Forget the state kept between solves (the secondary objective's fade-in)."""
        self._secondary_time = 0.0

    def prepare(
        self,
        q: npt.ArrayLike,
        twist: npt.ArrayLike,
        dt: float,
        previous: npt.ArrayLike | None = None,
    ) -> Step:
        """Validate inputs, engage the constraint, and compute the step's kinematics and
        bounds (with ``previous``, the previous step's speeds: the acceleration bounds)."""
        robot = self.robot
        q = robot.check_q(q)
        twist = as_twist(twist)
        dt = as_period(dt)
        if previous is not None:
            previous = as_vector(previous, robot.nv, "previous")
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
        lower, upper = step_bounds(robot, q, dt, previous, self.height_reading)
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
            previous,
        )

    # -- template --------------------------------------------------------------
    def solve(
        self,
        q: npt.ArrayLike,
        twist: npt.ArrayLike,
        dt: float,
        previous: npt.ArrayLike | None = None,
    ) -> Solution:
        r"""Joint speeds for the end-effector twist ū (6,) at q, for a step of dt [s].

        ``previous``: the joint speeds of the previous step θ̇⁻ (nv,), the command last sent;
        with it θ̇ also keeps the acceleration limits of the robot's profile,
        |θ̇ − θ̇⁻| ≤ a_max T (:mod:`cjik.limits`: the speed and the range win where they
        conflict). None (the default): no acceleration bound.

        (A solver the compiled kernel covers answers through it: its ``solve`` is then the
        compiled step's, which hands what it cannot certify to :meth:`readable_solve`.)
        """
        return self.readable_solve(q, twist, dt, previous)

    def readable_solve(
        self,
        q: npt.ArrayLike,
        twist: npt.ArrayLike,
        dt: float,
        previous: npt.ArrayLike | None = None,
    ) -> Solution:
        """:meth:`solve` by the readable Python path, the reference of the compiled kernel."""
        t0 = time.perf_counter()
        step = self.prepare(q, twist, dt, previous)
        t1 = time.perf_counter()
        residual = predicted = math.nan
        if step.problem is not None:
            attempt = self._zero(Status.INFEASIBLE, step.problem)
        elif self.discrete and self.drift_gain > 0.0:
            attempt, residual, predicted = self._solve_discrete(step)
        else:
            attempt = self._attempt(step)
        t2 = time.perf_counter()
        solution = self._solution(step, attempt, residual, predicted)
        solution.timings = {"kinematics": t1 - t0, **attempt.timings, "solve": t2 - t1}
        solution.solve_time = time.perf_counter() - t0
        return solution

    @abstractmethod
    def _solve(self, step: Step) -> Attempt:
        """The solver's problem for a prepared step: θ̇ with step.A θ̇ = step.target."""

    def _attempt(self, step: Step) -> Attempt:
        """:meth:`_solve`, with the equality it was given checked: CORRECTION_LIMITED when the
        solver relaxed it (the bounds), CONSTRAINT_VIOLATED when it broke it."""
        attempt = self._solve(step)
        if attempt.zero:
            return attempt
        residual = _max_abs(step.A @ attempt.qdot - step.target)
        tol = self.constraint_tol * max(1.0, float(np.linalg.norm(step.twist)))
        if attempt.relaxed:
            attempt.notes.setdefault(Status.CORRECTION_LIMITED, []).insert(
                0, note_relaxed(residual)
            )
        elif residual > tol:
            attempt.note(
                Status.CONSTRAINT_VIOLATED, f"constraint residual {residual:.3g} exceeds {tol:.3g}"
            )
        return attempt

    # -- the discrete-time form ---------------------------------------------------
    def _solve_discrete(self, step: Step) -> tuple[Attempt, float, float]:
        """Sequential linearisation of c(q + θ̇T) = g (module docstring).

        Returns (attempt, |c(q⁺) − g|∞, ‖c(q⁺)‖).
        """
        c, T = self.constraint, step.dt
        assert step.error is not None
        goal = (1.0 - min(self.drift_gain * T, 1.0)) * step.error
        # the first linearisation is at q itself (θ̇_0 = 0: standing still)
        first = replace(step, A=c.error_jacobian(data=step.data), target=(goal - step.error) / T)
        attempt = self._attempt(first)
        if attempt.zero:
            return attempt, math.nan, math.nan
        data = self.robot.update(step.q + attempt.qdot * T, self._next_data)
        c_next = c.error(data=data)
        residual = _max_abs(c_next - goal)
        for _ in range(self.discrete_iterations):
            if residual <= self.discrete_tol:
                break
            J_c = c.error_jacobian(data=data)
            trial_step = replace(step, A=J_c, target=(goal - c_next) / T + J_c @ attempt.qdot)
            trial = self._attempt(trial_step)
            if trial.zero:
                break
            # backtracking: θ̇_j + α(θ̇_trial − θ̇_j), α = 1, 1/2, 1/4, 1/8, the first whose
            # predicted residual falls (a blend of two speeds inside the bounds is inside)
            direction = trial.qdot - attempt.qdot
            for alpha in _LINE_SEARCH:
                qdot = attempt.qdot + alpha * direction if alpha < 1.0 else trial.qdot
                trial_data = self.robot.update(step.q + qdot * T, self._next_data)
                trial_c = c.error(data=trial_data)
                trial_residual = _max_abs(trial_c - goal)
                if trial_residual < residual:
                    break
            else:
                break  # no step along the iterate gets closer: keep θ̇_j
            if alpha < 1.0:  # a blend: the iterate's conditions, θ̇ between the two
                trial = replace(trial, qdot=qdot)
            attempt, data, c_next, residual = trial, trial_data, trial_c, trial_residual
        predicted = float(np.linalg.norm(c_next))
        if residual > self.discrete_tol:
            bounded = attempt.relaxed or bool(
                active_bounds(attempt.qdot, step.lower, step.upper, self.robot.joint_names)
            )
            standing = float(np.linalg.norm(step.error))
            # no growth beyond |c(q)|, or beyond the form's own steady-state accuracy
            ceiling = max(standing, self.discrete_tol / min(self.drift_gain * T, 1.0))
            if self.guards_opening and predicted > ceiling:
                guarded = self._no_growth(step, attempt, goal, ceiling, predicted)
                if guarded is not None:
                    attempt, predicted, residual = guarded
            attempt.note(
                Status.CORRECTION_LIMITED,
                note_decay(predicted, standing, float(np.linalg.norm(goal)), bounded),
            )
        return attempt, residual, predicted

    def _no_growth(
        self, step: Step, attempt: Attempt, goal: np.ndarray, ceiling: float, predicted: float
    ) -> tuple[Attempt, float, float] | None:
        r"""θ̇ blended towards the slowest speeds of the bounds θ̇_0 (:func:`cjik.limits.slowest`:
        zero without acceleration bounds), θ̇_s = θ̇_0 + s(θ̇ − θ̇_0), by the largest s = 2⁻ʲ
        (j ≤ 20, else 0) with ‖c(q + θ̇_s T)‖ ≤ ``ceiling`` (‖c(q)‖, or the form's steady-state
        accuracy discrete_tol / min(kT, 1) if larger): standing still never increases the
        opening error, so no step may. Where θ̇_0 ≠ 0 (zero outside the acceleration bounds)
        and no blend meets the ceiling, the one with the smallest ‖c(q + θ̇_s T)‖, the
        solver's own θ̇ (s = 1, predicted ``predicted``) among them: None when that is θ̇."""
        c, T = self.constraint, step.dt
        rest = slowest(step.lower, step.upper)
        moving = bool(np.any(rest != 0.0))  # zero is outside the bounds
        direction = attempt.qdot - rest
        best: tuple[float, float, np.ndarray | None] = (predicted, 1.0, None)  # (‖c‖, s, c)
        s, met = 1.0, False
        for _ in range(20):
            s *= 0.5
            data = self.robot.placements(step.q + (rest + s * direction) * T, self._next_data)
            c_next = c.error(data=data)
            norm = float(np.linalg.norm(c_next))
            if norm <= ceiling:
                met = True
                break
            if norm < best[0]:
                best = (norm, s, c_next)
        if not met:
            s = 0.0
            if not moving:  # standing still: c(q) itself
                met, c_next = True, step.error
            else:
                data = self.robot.placements(step.q + rest * T, self._next_data)
                c_next = c.error(data=data)
                norm = float(np.linalg.norm(c_next))
                met = norm <= ceiling
                if not met and norm >= best[0]:
                    _, s, best_c = best
                    if best_c is None:
                        return None  # the solver's own θ̇ grows the error least
                    c_next = best_c
        attempt = replace(
            attempt, qdot=rest + s * direction, relaxed=True, notes=dict(attempt.notes)
        )
        attempt.note(Status.CORRECTION_LIMITED, note_no_growth(s) if met else note_least_growth(s))
        return attempt, float(np.linalg.norm(c_next)), _max_abs(c_next - goal)

    # -- the status rule ---------------------------------------------------------------
    def _classify(
        self, step: Step, attempt: Attempt
    ) -> tuple[dict[Status, list[str]], tuple[str, ...]]:
        """Every condition of ``attempt`` (module docstring), from its notes (the solver's and
        :meth:`_attempt`'s: damping, the equality relaxed or broken) and what θ̇ does at q:
        bounds left or active, the twist tracked; (notes, the joints on a bound)."""
        notes = {status: list(details) for status, details in attempt.notes.items()}
        if attempt.zero:
            return notes, ()
        qdot = attempt.qdot
        twist_norm = float(np.linalg.norm(step.twist))
        excess = np.maximum(qdot - step.upper, step.lower - qdot)
        scale = np.maximum(1.0, np.maximum(np.abs(step.lower), np.abs(step.upper)))
        if np.any(excess > BOUND_TOL * scale):
            worst = int(np.argmax(excess / scale))
            notes.setdefault(Status.LIMITS_EXCEEDED, []).append(
                f"joint {self.robot.joint_names[worst]} speed {qdot[worst]:.4g} leaves "
                f"[{step.lower[worst]:.4g}, {step.upper[worst]:.4g}]"
            )
        active = active_bounds(qdot, step.lower, step.upper, self.robot.joint_names)
        if active and Status.LIMITS_EXCEEDED not in notes:
            notes.setdefault(Status.LIMITED, []).insert(0, note_on_bound(active))
        if not active and Status.LIMITS_EXCEEDED not in notes:
            miss = float(np.linalg.norm(step.J_task @ qdot - step.twist_task))
            tracking = TRACKING_TOL if step.qdot0 is None else SECONDARY_TRACKING_TOL
            if miss > tracking * max(1.0, twist_norm) and Status.SINGULAR not in notes:
                notes[Status.SINGULAR] = [note_twist_missed(miss, attempt.rank)]
        return notes, active

    def _solution(
        self, step: Step, attempt: Attempt, residual: float, predicted: float
    ) -> Solution:
        """The Solution of ``attempt``, reported against the velocity-level promise at q
        (``step``) and the discrete one."""
        notes, active = self._classify(step, attempt)
        conditions, message = conditions_and_message(notes, attempt.info)
        qdot = attempt.qdot
        achieved = step.A @ qdot
        return Solution(
            qdot=qdot,
            status=conditions[0],
            constraint_velocity=achieved,
            constraint_target=step.target.copy(),
            constraint_residual=_max_abs(achieved - step.target),
            twist_error=step.J_e @ qdot - step.twist,
            bound_violation=bound_violation(qdot, step.lower, step.upper),
            active_bounds=active,
            rank=attempt.rank,
            sigma_min=float(
                attempt.sigma_min() if callable(attempt.sigma_min) else attempt.sigma_min
            ),
            discrete_residual=residual,
            predicted_error=predicted,
            message=message,
            conditions=conditions,
            constraint_rank=attempt.constraint_rank,
            constraint_sigma_min=attempt.constraint_sigma_min,
        )

    def _zero(self, status: Status, message: str, **fields: object) -> Attempt:
        """The safe output: zero joint speeds, with the reason."""
        attempt = Attempt(np.zeros(self.robot.nv), zero=True, **fields)  # type: ignore[arg-type]
        attempt.note(status, message)
        return attempt

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, constraint={self.constraint!r})"


def _max_abs(x: np.ndarray) -> float:
    """max |x_i| (0 for an empty vector)."""
    return float(np.max(np.abs(x))) if x.size else 0.0
