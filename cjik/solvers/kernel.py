r"""The compiled step kernel: the whole default step of "cj" and "qp" in one C++ call.

Most of a readable step is Python, NumPy and Pinocchio call overhead, not arithmetic. The
kernel (``cjik/_kernel/step.cpp``, nanobind on the Pinocchio C++ of the ``pin`` wheel
cjik depends on, built when cjik is installed) does in one call what the readable solvers
do in about forty: the kinematics at q, the step's exact bounds (:mod:`cjik.limits`: the
speed, the range and, given the previous step's speeds, the acceleration bounds), the
discrete-time form (sequential linearisation of c(q + θ̇T) = g with backtracking and the
no-growth guard, :mod:`cjik.solvers.base`) and, for every linearisation, the solver's own
problem by the null-space method — A^⊤ = QR, x_p = Q_1 R^{-⊤} b, Z = Q_2, B = J_e Z = J_r:

- **cj**: θ̇ = x_p + Z B^⊤(BB^⊤)^{-1}(ū − J_e x_p) (eq. 17-20 in null-space form: the
  minimum-norm ν of eq. 18 whatever the basis), then the scaling of ``on_limit="scale"``
  when a bound is left (:mod:`cjik.solvers.cj`; where acceleration bounds keep zero and x_p
  out, its origin is the least-norm speed inside the bounds that holds the equality, by the
  same active set as the QP's, min ½‖θ̇‖² on the equality and the bounds);
- **qp**: with no bound active the closed form y = B_w^⊤(B_w B_w^⊤ + λI)^{-1} d_w (B_w = W^½B),
  exact whatever λ (the 6×6 Gram matrix is well conditioned where J_r is regular); with
  bounds active a primal-dual active-set iteration on the bounds whose every subproblem is
  that exact solve, accepted only at a verified KKT point (free speeds inside their bounds,
  the multipliers of the fixed ones of the right sign: the unique optimum, λ > 0); when the
  equality and the bounds cannot hold together, the bounded least squares of the equality
  and the QP at the target the bounds reach (:mod:`cjik.solvers.qp`).

What the kernel covers: an :class:`~cjik.InsertionConstraint` (any axes, H, point,
rotation), the full 6-D task, no secondary objective, n ≥ 6 + r joints (at most 16, one
coordinate each), "cj" with ``variant="nullspace", on_limit="scale"`` and "qp" with the
direct DAQP backend (the defaults), the discrete-time form or the velocity level. Anything
else goes to the readable Python path, as does every step the kernel cannot certify: bad or
non-finite input, the first solve (it engages the constraint), J_r with σ_min below twice
``singular_threshold`` (the readable path damps or reports SINGULAR there), A nearly
singular, an active set not verified within 3n + 3 iterations, an equality the step breaks,
an equality the bounds cannot hold (the bounded least squares' relaxed target). The previous
step's speeds (``solve(q, twist, dt, previous)``) are read in place like q; with them the
kernel computes the acceleration bounds and the bounds' slowest speeds (:mod:`cjik.limits`)
exactly as the readable path does.
The kernel's Solution has the readable path's numbers, statuses and messages (the tests
compare them step by step); its ``sigma_min`` and ``constraint_sigma_min`` are computed on
first read, from J_r and A the kernel stored.

If the extension cannot be imported (cjik installed without a compiler, or a ``pin``
other than the one it was built against), :func:`status` says why, one warning says it
once, and the solvers run the readable path: slower, the same numbers.
"""

from __future__ import annotations

import importlib
import warnings
from collections import Counter
from typing import TYPE_CHECKING

import numpy as np

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.solvers.base import (
    Solution,
    Status,
    conditions_and_message,
    note_decay,
    note_least_growth,
    note_no_growth,
    note_on_bound,
    note_relaxed,
    note_scaled,
    note_scaled_all,
    note_twist_missed,
)
from cjik.validation import as_period, as_twist, as_vector

if TYPE_CHECKING:
    from cjik.constraints.insertion import InsertionConstraint as _Constraint
    from cjik.model.robot import Robot
    from cjik.solvers.base import Solver


def load_extension(module: str, what: str) -> tuple[object | None, str]:
    """(the compiled module ``cjik.<module>``, "") or (None, why not): it must import and
    have been built against this environment's Pinocchio. ``what`` names it in the reason."""
    try:
        import pinocchio  # loads the pin wheel's libraries the extension links to

        extension = importlib.import_module(f"cjik.{module}")
    except ImportError as exc:
        return None, f"{what} cannot be imported ({exc})"
    if extension.PINOCCHIO_VERSION != pinocchio.__version__:
        return None, (
            f"{what} was built against Pinocchio {extension.PINOCCHIO_VERSION}, "
            f"this environment has {pinocchio.__version__}"
        )
    return extension, ""


_step, _WHY = load_extension("_step", "the compiled step kernel")
_WARNED: list[bool] = []  # (one warning per process)

# flags of the kernel's record (step.cpp: Flag)
HANDBACK, LIMITED_SCALE, SCALE_ALL, RELAXED = 1, 2, 4, 8
NO_GROWTH, DECAY, ACTIVE, MISSED, BOUNDED = 16, 32, 64, 128, 256
_NOTED = SCALE_ALL | LIMITED_SCALE | RELAXED | NO_GROWTH | DECAY | ACTIVE | MISSED  # (_notes)
# scalars at the head of the record (step.cpp: Scalar)
(
    _FLAGS,
    _CONSTRAINT_RESIDUAL,
    _BOUND_VIOLATION,
    _DISCRETE_RESIDUAL,
    _PREDICTED,
    _KINEMATICS_TIME,
    _TOTAL_TIME,
    _LIMITED_SCALE,
    _SCALE_ALL,
    _RELAX_RESIDUAL,
    _NO_GROWTH_SCALE,
    _STANDING,
    _PROMISED,
    _MISS,
    _RANK,
    _CONSTRAINT_RANK,
    _NO_GROWTH_MET,
    _SCALARS,
) = range(18)
#: why a step went to the readable path (the fallback's reason; step.cpp: Reason)
HANDBACK_REASONS = (
    "none",
    "input (bad, non-finite, or the constraint not engaged)",
    "J_r near singular (or fewer than 6 + r joints free)",
    "A near singular",
    "active set not verified",
    "bounded least squares not verified (or the equality beyond the bounds' reach)",
    "equality broken",
    "speed beyond a bound",
    "a speed within round-off of a bound (cj: scaled or not)",
    "a bound active with self-motions free (qp, n − r > 6: the readable QP's rule)",
)
_vector = np.ascontiguousarray


def status() -> str:
    """ "available", or why the compiled kernel is not (the solvers then run the readable path)."""
    return "available" if _step is not None else _WHY


def available() -> bool:
    return _step is not None


def _unavailable() -> None:
    if not _WARNED:
        _WARNED.append(True)
        warnings.warn(
            f"cjik: {_WHY}; the solvers run the readable Python path (the same numbers, about "
            "80× slower). Reinstall cjik where a C++17 compiler is present to build it.",
            RuntimeWarning,
            stacklevel=4,
        )


def eligible(solver: Solver) -> bool:
    """Whether the kernel covers this solver's configuration (module docstring)."""
    robot, c = solver.robot, solver.constraint
    return (
        type(c) is InsertionConstraint
        and solver.task == "full"
        and not solver.secondary
        and robot.model.nq == robot.nv
        and 6 + c.r <= robot.nv <= 16
    )


def make_kernel(robot: Robot, constraint: _Constraint, qp: bool = False) -> object:
    """A ``StepKernel`` for a robot and a material insertion point (its opening unset)."""
    assert _step is not None
    lower, upper = robot.position_limits
    flipper, index = robot.flipper, robot.flipper_index
    return _step.StepKernel(
        robot.model.saveToString(),
        int(robot.ee_frame_id),
        int(constraint.frame_id),
        np.ascontiguousarray(constraint.placement.homogeneous),
        np.ascontiguousarray(constraint.H, dtype=float),
        np.ascontiguousarray(robot.velocity_limits, dtype=float),
        np.ascontiguousarray(robot.acceleration_limits, dtype=float),
        np.ascontiguousarray(lower, dtype=float),
        np.ascontiguousarray(upper, dtype=float),
        -1 if flipper is None or index is None else int(index),
        *((0.0, 0.0, 0.0, 0.0) if flipper is None else (
            flipper.length, flipper.alpha_min, flipper.alpha_max, flipper.speed_limit,
        )),
        bool(qp),
    )  # fmt: skip


class _Layout:
    """Where a Solution's fields sit in the kernel's record (step.cpp: finish)."""

    def __init__(self, n: int, r: int, names: tuple[str, ...]) -> None:
        at = _SCALARS
        self.qdot = slice(at, at + n)
        self.constraint_velocity = slice(at + n, at + n + r)
        self.constraint_target = slice(at + n + r, at + n + 2 * r)
        self.twist_error = slice(at + n + 2 * r, at + n + 2 * r + 6)
        start = at + n + 2 * r + 6
        self.active = slice(start, start + n)
        self.B = slice(start + n, start + n + 6 * (n - r))
        self.A = slice(start + n + 6 * (n - r), start + n + 6 * (n - r) + r * n)
        self.n, self.r, self.names = n, r, names
        self.size = self.A.stop


class _FromRecord:
    """A Solution field computed from the kernel's record on first read, then kept (a
    non-data descriptor: the instance's own value, once set, is read directly)."""

    def __init__(self, compute) -> None:  # type: ignore[no-untyped-def]
        self.compute = compute

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj, cls=None):  # type: ignore[no-untyped-def]
        if obj is None:
            return self
        value = obj.__dict__[self.name] = self.compute(obj.__dict__["_record"], obj._layout)
        return value


def _array(part: str):  # type: ignore[no-untyped-def]
    return _FromRecord(lambda rec, lay: rec[getattr(lay, part)])


def _scalar(index: int):  # type: ignore[no-untyped-def]
    return _FromRecord(lambda rec, lay: float(rec[index]))


def _integer(index: int):  # type: ignore[no-untyped-def]
    return _FromRecord(lambda rec, lay: int(rec[index]))


def _sigma_min(rec: np.ndarray, lay: _Layout) -> float:
    B = rec[lay.B].reshape((6, lay.n - lay.r), order="F")
    return float(np.linalg.svd(B, compute_uv=False)[-1])


def _constraint_sigma_min(rec: np.ndarray, lay: _Layout) -> float:
    A = rec[lay.A].reshape((lay.r, lay.n), order="F")
    return float(np.linalg.svd(A, compute_uv=False)[-1])


def _active(rec: np.ndarray, lay: _Layout) -> tuple[str, ...]:
    return tuple(name for name, on in zip(lay.names, rec[lay.active].tolist(), strict=True) if on)


def _message(rec: np.ndarray, lay: _Layout) -> str:
    flags = int(rec[_FLAGS])
    if not flags & _NOTED:  # (most steps: nothing to say, nothing to format)
        return ""
    return conditions_and_message(_notes(flags, rec, lay))[1]


def _timings(rec: np.ndarray, lay: _Layout) -> dict[str, float]:
    kinematics = float(rec[_KINEMATICS_TIME])
    return {"kinematics": kinematics, "solve": float(rec[_TOTAL_TIME]) - kinematics}


class KernelSolution(Solution):
    """A :class:`Solution` made by the compiled kernel: its fields are read from the kernel's
    record when first asked for (a control loop reads θ̇ and the status; the rest costs
    nothing until read: the message is written, σ_min an SVD of the stored J_r)."""

    message = _FromRecord(_message)
    constraint_velocity = _array("constraint_velocity")
    constraint_target = _array("constraint_target")
    twist_error = _array("twist_error")
    constraint_residual = _scalar(_CONSTRAINT_RESIDUAL)
    bound_violation = _scalar(_BOUND_VIOLATION)
    discrete_residual = _scalar(_DISCRETE_RESIDUAL)
    predicted_error = _scalar(_PREDICTED)
    solve_time = _scalar(_TOTAL_TIME)
    rank = _integer(_RANK)
    constraint_rank = _integer(_CONSTRAINT_RANK)
    active_bounds = _FromRecord(_active)
    timings = _FromRecord(_timings)
    sigma_min = _FromRecord(_sigma_min)
    constraint_sigma_min = _FromRecord(_constraint_sigma_min)

    def __reduce__(self):  # type: ignore[no-untyped-def]
        # a plain Solution with every field read (pickles without the record)
        from dataclasses import fields

        return (Solution, tuple(getattr(self, f.name) for f in fields(Solution)))


def _notes(flags: int, rec: np.ndarray, lay: _Layout) -> dict[Status, list[str]]:
    """The conditions of a kernel step, in the order the readable path notes them
    (Solver._attempt, ConstrainedJacobianSolver._solve, Solver._solve_discrete, _classify)."""
    notes: dict[Status, list[str]] = {}
    if flags & SCALE_ALL:
        notes[Status.CORRECTION_LIMITED] = [note_scaled_all(float(rec[_SCALE_ALL]))]
    if flags & LIMITED_SCALE:
        notes[Status.LIMITED] = [note_scaled(float(rec[_LIMITED_SCALE]))]
    if flags & RELAXED:
        notes.setdefault(Status.CORRECTION_LIMITED, []).insert(
            0, note_relaxed(float(rec[_RELAX_RESIDUAL]))
        )
    if flags & NO_GROWTH:
        scale = float(rec[_NO_GROWTH_SCALE])
        met = bool(rec[_NO_GROWTH_MET] != 0.0)  # (0: zero outside the acceleration bounds)
        notes.setdefault(Status.CORRECTION_LIMITED, []).append(
            note_no_growth(scale) if met else note_least_growth(scale)
        )
    if flags & DECAY:
        notes.setdefault(Status.CORRECTION_LIMITED, []).append(
            note_decay(
                float(rec[_PREDICTED]),
                float(rec[_STANDING]),
                float(rec[_PROMISED]),
                bool(flags & BOUNDED),
            )
        )
    if flags & ACTIVE:
        notes.setdefault(Status.LIMITED, []).insert(0, note_on_bound(_active(rec, lay)))
    if flags & MISSED:
        notes[Status.SINGULAR] = [note_twist_missed(float(rec[_MISS]), int(rec[_RANK]))]
    return notes


_ANY_LAYOUT = _Layout(1, 1, ("joint",))


def _conditions(flags: int) -> tuple[Status, ...]:
    """The conditions of a kernel step's flags (which statuses its notes name depends on the
    flags alone, not on the record's numbers)."""
    notes = _notes(flags, np.zeros(_ANY_LAYOUT.size), _ANY_LAYOUT)
    return conditions_and_message(notes)[0]


#: flags -> the step's conditions, most severe first (None: handed back); StepKernel.call
_CONDITIONS = tuple(None if flags & HANDBACK else _conditions(flags) for flags in range(512))


class CompiledStep:
    """A solver's compiled step: the kernel, kept in step with the solver's options and its
    constraint's opening. Its ``solve`` (the solver's, :func:`attach`) is the kernel's own
    one-call step, which makes the :class:`KernelSolution`; where that step does not answer
    (the opening changed since it was sent, arguments it cannot read in place, a step it
    hands back) it calls :meth:`_fallback`, which answers the same way by the longer path.

    Args:
        solver: a "cj" or "qp" solver the kernel covers (:func:`eligible`).
        qp: solve the QP (else the constrained-Jacobian law).
    """

    def __init__(self, solver: Solver, qp: bool) -> None:
        self.solver, self.constraint, self.qp = solver, solver.constraint, qp
        self.kernel = make_kernel(solver.robot, solver.constraint, qp)
        self.layout = _Layout(solver.robot.nv, solver.constraint.r, solver.robot.joint_names)
        assert self.layout.size == self.kernel.record_size
        self.readable = solver.readable_solve
        #: steps handed to the readable path, by reason (HANDBACK_REASONS)
        self.handbacks: Counter[str] = Counter()
        self.sync_options()
        kernel = self.kernel
        kernel.bind(self._fallback, self.constraint, KernelSolution, self.layout, _CONDITIONS)
        #: the whole step (module docstring), q, twist, dt, previous=None -> Solution:
        #: StepKernel.call behind a builtin function bound to the kernel (step.cpp:
        #: step_kernel_solve)
        self.solve = kernel.solve_function()

    def sync_options(self) -> None:
        s = self.solver
        weights = getattr(s, "weights", None)
        self.kernel.set_options(
            float(s.drift_gain),
            float(s.constraint_tol),
            bool(s.discrete),
            int(s.discrete_iterations),
            float(s.discrete_tol),
            float(s.singular_threshold),
            float(getattr(s, "damping", 0.0)),
            np.ones(6) if weights is None else np.ascontiguousarray(weights, dtype=float),
        )
        reading = getattr(s, "height_reading", None)
        if reading is None:
            self.kernel.set_height_reading(1.0, 0.0)
        else:
            self.kernel.set_height_reading(float(reading.gain), float(reading.origin))

    def _sync_opening(self) -> bool:
        c = self.constraint
        if not c.engaged:
            return False
        R = c.reference_rotation
        self.kernel.set_opening(
            np.asarray(c.opening, dtype=float),
            np.eye(3) if R is None else np.asarray(R, dtype=float),
            R is not None,
            c.version,
        )
        return True

    def _fallback(
        self, q: object, twist: object, dt: object, previous: object = None, reason: int = -1
    ) -> Solution:
        """The step where the kernel's one-call step did not answer: ``reason`` ≥ 0, the
        step it handed back (the readable path's answer); −1, the opening re-sent and the
        arguments converted once, then the one-call step again (else the readable path,
        which says what is wrong)."""
        if reason >= 0:
            return self._handback(reason, q, twist, dt, previous)
        if self.constraint.version != self.kernel.version and not self._sync_opening():
            return self._handback(1, q, twist, dt, previous)
        try:  # (the checks of Solver.prepare; the readable path says what is wrong)
            q_ = _vector(as_vector(q, self.layout.n, "q"))
            twist_, dt_ = _vector(as_twist(twist)), as_period(dt)
            prev_ = (
                None
                if previous is None
                else _vector(as_vector(previous, self.layout.n, "previous"))
            )
        except InvalidInputError:
            return self._handback(1, q, twist, dt, previous)
        return self.solve(q_, twist_, dt_, prev_)  # (readable in place now: no second fallback)

    def _handback(
        self, reason: int, q: object, twist: object, dt: object, previous: object = None
    ) -> Solution:
        """The readable path's answer, the reason counted (HANDBACK_REASONS)."""
        self.handbacks[HANDBACK_REASONS[reason]] += 1
        return self.readable(q, twist, dt, previous)


def compiled_step(solver: Solver, qp: bool) -> CompiledStep | None:
    """The solver's compiled step, or None (the kernel does not cover it, or is missing:
    then one warning says so)."""
    if not eligible(solver):
        return None
    if _step is None:
        _unavailable()
        return None
    return CompiledStep(solver, qp)


def attach(solver: Solver, qp: bool) -> None:
    """Give ``solver`` its compiled step where the kernel covers it (its ``solve`` is then
    the kernel's own: no Python between the caller and the C++ step); else it keeps the
    readable path."""
    step = compiled_step(solver, qp)
    d = solver.__dict__
    d["_fast"], d["_kernel"] = step, (attach, qp)
    if step is not None:
        d["solve"] = step.solve


__all__ = [
    "CompiledStep",
    "KernelSolution",
    "attach",
    "available",
    "compiled_step",
    "eligible",
    "make_kernel",
    "status",
]
