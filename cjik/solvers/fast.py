r"""Fast per-step paths: the readable solvers' numbers with far fewer calls.

Most of a readable step is Python and NumPy call overhead, not arithmetic (an 8×8
``numpy.linalg.solve`` costs 6 µs, the same solve through LAPACK's ``dgesv`` 1.7 µs; an
8-element bound check is faster on a Python list than as four NumPy calls). A
:class:`Kernel` computes what one step needs with one Pinocchio update into preallocated
buffers and one LAPACK factorisation. It covers the clean common case — a material
insertion point (:class:`~cjik.InsertionConstraint`), the full 6-D task, no secondary
objective, n = 6 + r joints, a regular configuration and speeds strictly inside their
bounds — and returns ``None`` whenever anything falls outside it (bad or non-finite
input, the first solve, a singular or nearly singular configuration, a bound reached, a
discrete-time promise not met), so the readable path computes, reports or raises exactly
as it always does. Tests check that both paths give the same θ̇, status, message and
residuals. LAPACK comes from SciPy when it is installed, else from NumPy (slower, the
same numbers to round-off).

**CJ.** With n = 6 + r the law is the square system

.. math::  M \dot\theta = \begin{bmatrix} J_e \\ A \end{bmatrix} \dot\theta
           = \begin{bmatrix} \bar u \\ b \end{bmatrix}

(J_r regular ⇔ M regular, and then its solution is eq. 18-20's). One ``dgesv`` with the
right-hand sides [[ū; b], [0; I_r], [I_6; 0]] gives θ̇, N = M⁻¹[0; I_r] and K = M⁻¹[I_6; 0].
K gives σ_min(J_r) exactly: K u is the x ∈ null(A) with J_e x = u, so with J_r = J_e Z (Z an
orthonormal basis of null(A)), σ_min(J_r) = 1/‖K‖₂; 1/‖[N, K]‖_F = 1/‖M⁻¹‖_F bounds σ_min(J_r)
and σ_min(A) from below (the regularity certificate).

**QP.** With no bound active, the QP's optimum is the optimum of its equality-constrained
part (the problem is convex), which has a closed form: every x with A x = b is
x = K v + N b (v = J_e x), so ½‖W^½(J_e x − ū)‖² + ½λ‖x‖² is minimised by

.. math::  x = x_{cj} - K (K^\top K + W/\lambda)^{-1} K^\top x_{cj}

(x_cj the CJ solution; the ρ-term of the objective is zero on A x = b). The path checks
that x lies inside the bounds with a margin larger than the readable path's "on a bound"
tolerance, so both paths agree that no bound is active.

**Discrete-time form** (:mod:`cjik.solvers.base`): the rows A are replaced by the exact
error Jacobian J_c at q (first) and at each predicted q⁺, b by (g − c(q⁺))/T + J_c(q⁺) θ̇,
and the same square system is solved again; an iterate is accepted only if its full step
makes the predicted residual fall, and a promise not met within the iterations goes to
the readable path (which backtracks and reports).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import pinocchio as pin

from cjik.constraints.insertion import InsertionConstraint
from cjik.limits import step_bounds_of
from cjik.solvers.base import TRACKING_TOL, LazySolution, Solution, Status

_new = object.__new__
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL
_OK = (Status.OK,)

#: 1/‖M⁻¹‖_F is a lower bound of σ_min(J_r) and of σ_min(A); the fast paths run only where it
#: is ≥ 2 × max(this, the solver's singular_threshold): no damping is due there, the
#: readable status rule sees no singularity, and A has full rank with margin.
REGULAR = 1e-3


def _lapack() -> SimpleNamespace:
    """gesv, posv, nrm2 and syev (eigenvalues) from SciPy's LAPACK/BLAS, or NumPy's."""
    try:
        from scipy.linalg import blas, lapack
    except ImportError:
        return SimpleNamespace(gesv=_np_gesv, posv=_np_posv, nrm2=np.linalg.norm, eigvals=_np_eig)
    return SimpleNamespace(
        gesv=lambda M, B: lapack.dgesv(M, B)[2:],
        posv=lambda S, B: lapack.dposv(S, B)[1:],
        nrm2=blas.dnrm2,
        eigvals=lambda S: lapack.dsyevd(S, compute_v=0)[0],
    )


def _np_gesv(M: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, int]:
    try:
        return np.linalg.solve(M, B), 0
    except np.linalg.LinAlgError:
        return B, 1


def _np_posv(S: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, int]:
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return B, 1
    return np.linalg.solve(L.T, np.linalg.solve(L, B)), 0


def _np_eig(S: np.ndarray) -> np.ndarray:
    return np.linalg.eigvalsh(S)


def eligible(solver) -> bool:  # type: ignore[no-untyped-def]
    """Whether a fast path covers this solver's configuration."""
    return (
        type(solver.constraint) is InsertionConstraint
        and solver.task == "full"
        and not solver.secondary
        and solver.robot.nv == 6 + solver.constraint.r
    )


class Kernel:
    """Buffers and the per-step work of the fast paths.

    The kernel works on a private copy of the robot's Pinocchio model with F_r added as
    an operational frame, so Pinocchio returns J_0r^B = Ad_{g_ra} J_0a^B (eq. 8) and F_r's
    pose directly. :meth:`load` computes, at q: ``M`` = [J_e; A] (n×n, Fortran order), the
    right-hand side [ū; b] with b = −k c, −c and the step's bounds
    (:class:`cjik.limits.StepBounds`); :meth:`factor` solves the square system;
    :meth:`solve` runs the discrete-time form around a solver's ``clean`` step and makes
    the Solution.

    Args:
        solver: the solver whose numbers the kernel reproduces.
        clean: ``clean(X) -> θ̇`` from the factorisation X = [θ̇_cj, N, K] (CJ: X[:, 0]).
        margin: θ̇ must stay this far inside every bound (the QP: more than its "on a
            bound" tolerance).
        tracking_tol: if given, |J_e θ̇ − ū| must be ≤ it · max(1, |ū|).
    """

    def __init__(
        self,
        solver,  # type: ignore[no-untyped-def]
        clean: Callable[[np.ndarray], np.ndarray | None],
        margin: float = 0.0,
        tracking_tol: float | None = None,
    ) -> None:
        robot, c = solver.robot, solver.constraint
        self.solver, self.constraint, self.clean = solver, c, clean
        self.la = _lapack()
        model = pin.Model(robot.model)
        fa = model.frames[c.frame_id]
        self.fr = model.addFrame(
            pin.Frame(
                "cjik_insertion_frame",
                fa.parentJoint,
                c.frame_id,
                fa.placement * c.placement,
                pin.FrameType.OP_FRAME,
            )
        )
        self.model, self.data = model, model.createData()
        self.nv, self.r = robot.nv, c.r
        self.ee = robot.ee_frame_id
        H = np.array(c.H)
        self.H = H
        # H selects position axes of F_r (the paper's "xy", "x", ...): then c = d[rows];
        # otherwise general matrices (rotation rows, a custom H)
        unit = np.all((H == 0.0) | (H == 1.0), axis=1) & (np.count_nonzero(H, axis=1) == 1)
        rows = np.argmax(H, axis=1).tolist()
        self.rows: slice | list[int] | None = None
        if bool(np.all(unit)) and max(rows) <= 2:
            self.rows = (
                slice(rows[0], rows[-1] + 1) if rows == list(range(rows[0], rows[-1] + 1)) else rows
            )
        self.bounds = step_bounds_of(robot)
        self.margin, self.tracking_tol = margin, tracking_tol
        self.threshold = max(solver.singular_threshold, REGULAR)
        n, r = self.nv, self.r
        self.M = np.empty((n, n), order="F")
        B = np.zeros((n, n + 1), order="F")  # [[ū; b], [0; I_r], [I_6; 0]]
        B[6:, 1 : 1 + r] = np.eye(r)
        B[:6, 1 + r :] = np.eye(6)
        self.B = B
        self.rhs = B[:, 0]
        self.q = self.twist = self.minus_error = self.A = self.target = None
        self.inner: tuple[list[float], list[float]] = ([], [])
        self.dt = 0.0

    # -- the step at q --------------------------------------------------------------------
    def load(self, q: object, twist: object, dt: object) -> bool:
        """Compute the step at q; False hands it to the readable path (which validates).

        A non-finite ū is not checked here: it makes the residual NaN, and the path accepts
        a result only if its residual compares ≤ its tolerance.
        """
        try:
            q = np.asarray(q, dtype=float)
            twist = np.asarray(twist, dtype=float)
            dt = float(dt)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return False
        if q.shape != (self.nv,) or twist.shape != (6,) or not (0.0 < dt < math.inf):
            return False
        qs = q.tolist()
        if not math.isfinite(sum(qs)) or not self.constraint.engaged:
            return False  # (the first solve engages the constraint, on validated input)
        model, data, M = self.model, self.data, self.M
        pin.computeJointJacobians(model, data, q)
        M[:6] = pin.getFrameJacobian(model, data, self.ee, _LWA)
        J = pin.getFrameJacobian(model, data, self.fr, _LOCAL)  # J_0r^B
        oMr = pin.updateFramePlacement(model, data, self.fr)
        # A = H J_0r^B (kept: the iterates overwrite M's rows)
        self.A = J[self.rows] if self.rows is not None else self.H.dot(J)
        M[6:] = self.A
        self.minus_error, self.o_r = self._minus_error(oMr)
        self.oMr = oMr
        self.rhs[:6] = twist
        self.target = self.solver.drift_gain * self.minus_error  # b = −k c
        self.rhs[6:] = self.target
        self.q, self.twist, self.dt = q, twist, dt
        lower, upper = self.bounds(qs, dt)
        m = self.margin
        self.inner = ([a + m for a in lower], [b - m for b in upper]) if m else (lower, upper)
        return True

    def inside(self, qdot: np.ndarray) -> bool:
        """lower + margin < θ̇ < upper − margin (strictly: no bound active)."""
        lower, upper = self.inner
        for a, x, b in zip(lower, qdot.tolist(), upper, strict=False):
            if not a < x < b:
                return False
        return True

    def _minus_error(self, oMr: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
        """(−c, o_r) with o_r = R_rᵀ(o − p_r) = −d, the opening's centre in F_r's frame:
        c = H [d; log(R_refᵀ R_r)] (InsertionConstraint.offset; signs kept this way
        round, as they come out of Pinocchio, to save the negations)."""
        o_r = oMr.actInv(self.constraint.opening)
        if self.rows is not None:
            return o_r[self.rows], o_r
        R = self.constraint.reference_rotation
        log = pin.log3(R.T.dot(oMr.rotation)) if R is not None else np.zeros(3)
        return self.H.dot(np.concatenate([o_r, -log])), o_r

    def factor(self) -> np.ndarray | None:
        """M⁻¹ [[ū; b], [0; I_r], [I_6; 0]] = [θ̇_cj, N, K], or None unless
        1/‖M⁻¹‖_F ≥ 2 · threshold (module docstring: no damping or singular status is due,
        A has full rank with margin)."""
        X, info = self.la.gesv(self.M, self.B)
        if info != 0:
            return None
        # (BLAS dnrm2 of the F-ordered columns: scaled, so a huge inverse near a singularity
        # does not overflow; NaN fails the comparison.) A's full-rank test
        # (σ_min(A) ≥ 1e-9 max(1, σ_max(A))) then holds for any arm smaller than a few km.
        if not self.la.nrm2(X[:, 1:].ravel(order="F")) * 2.0 * self.threshold <= 1.0:
            return None
        return X

    def _at_next(self, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray, pin.SE3]:
        """(−c⁺, o_r⁺, F_r's pose) at q⁺ = q + θ̇ dt, with the joint Jacobians there."""
        model, data, fr = self.model, self.data, self.fr
        pin.computeJointJacobians(model, data, qdot * self.dt + self.q)
        oMr = pin.updateFramePlacement(model, data, fr)
        m, o_r = self._minus_error(oMr)
        return m, o_r, oMr

    def _error_jacobian(self, o_r: np.ndarray, oMr: pin.SE3) -> np.ndarray:
        """J_c(q⁺) = H [[I, [d]×], [0, J_log3]] J_0r^B(q⁺), d = −o_r
        (InsertionConstraint.error_jacobian)."""
        J = pin.getFrameJacobian(self.model, self.data, self.fr, _LOCAL)
        if self.rows is not None:
            return (J[:3] - pin.skew(o_r).dot(J[3:]))[self.rows]
        E = np.eye(6)
        E[:3, 3:] = pin.skew(-o_r)
        R = self.constraint.reference_rotation
        if R is not None:
            E[3:, 3:] = pin.Jlog3(R.T.dot(oMr.rotation))
        return self.H.dot(E).dot(J)

    # -- one step ---------------------------------------------------------------------------
    def solve(self, q: object, twist: object, dt: object) -> Solution | None:
        """The whole step (kinematics, clean solve, discrete-time form), or None."""
        t0 = time.perf_counter()
        if not self.load(q, twist, dt):
            return None
        t1 = time.perf_counter()
        s = self.solver
        discrete = s.discrete and s.drift_gain > 0.0
        if discrete:  # the first linearisation, at q: J_c(q) θ̇ = (g − c)/T
            self.M[6:] = self._error_jacobian(self.o_r, self.oMr)
            self.rhs[6:] = min(s.drift_gain, 1.0 / self.dt) * self.minus_error
        X = self.factor()
        if X is None:
            return None
        qdot = self.clean(X)
        if qdot is None or not self.inside(qdot):
            return None
        residual = predicted = math.nan
        if discrete:
            done = self._discrete(qdot, X)
            if done is None:
                return None
            qdot, X, residual, predicted = done
        return self._solution(qdot, X, residual, predicted, t0, t1)

    def _discrete(
        self, qdot: np.ndarray, X: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float, float] | None:
        """Solver._solve_discrete on the square system (module docstring), or None."""
        s, dt = self.solver, self.dt
        # goal g = (1 − min(k dt, 1)) c; with m = −c: m⁺ − (−g) = −(c⁺ − g)
        minus_goal = (1.0 - min(s.drift_gain * dt, 1.0)) * self.minus_error
        m, o_r, oMr = self._at_next(qdot)
        residual = max(map(abs, (m - minus_goal).tolist()))
        for _ in range(s.discrete_iterations):
            if residual <= s.discrete_tol:
                break
            J_c = self._error_jacobian(o_r, oMr)
            self.M[6:] = J_c
            self.rhs[6:] = (m - minus_goal) / dt + J_c.dot(qdot)  # (g − c⁺)/T + J_c θ̇
            trial_X = self.factor()
            if trial_X is None:
                return None
            trial = self.clean(trial_X)
            if trial is None or not self.inside(trial):
                return None
            trial_m, trial_o, trial_oMr = self._at_next(trial)
            trial_residual = max(map(abs, (trial_m - minus_goal).tolist()))
            if not trial_residual < residual:
                return None  # the readable path stops here and reports it
            qdot, X, m, o_r, oMr, residual = (
                trial,
                trial_X,
                trial_m,
                trial_o,
                trial_oMr,
                trial_residual,
            )
        if not residual <= s.discrete_tol:
            return None
        return qdot, X, residual, math.sqrt(float(m.dot(m)))

    def _solution(
        self,
        qdot: np.ndarray,
        X: np.ndarray,
        residual: float,
        predicted: float,
        t0: float,
        t1: float,
    ) -> Solution | None:
        """The Solution of a clean θ̇ (Solver._solution's fields, status OK), or None if the
        equality it solved is not met to the solver's tolerance or (with ``tracking_tol``)
        the twist is not tracked; NaN fails both."""
        solver = self.solver
        twist, r = self.twist, self.r
        J_e = self.M[:6]
        twist_error = J_e.dot(qdot) - twist
        norm2 = float(twist.dot(twist))
        own = self.M[6:].dot(qdot) - self.rhs[6:]  # the equality θ̇ was solved with
        tol = solver.constraint_tol
        worst = max(map(abs, own.tolist()))
        if not (worst <= tol or worst * worst <= tol * tol * norm2):
            return None
        if self.tracking_tol is not None:
            miss, tt = float(twist_error.dot(twist_error)), self.tracking_tol**2
            if not (miss <= tt or miss <= tt * norm2):
                return None
        achieved = self.A.dot(qdot)
        t2 = time.perf_counter()
        solution = _new(LazySolution)  # its fields set at once (no dataclass __init__)
        solution.__dict__.update(
            qdot=qdot,
            status=Status.OK,
            conditions=_OK,
            constraint_velocity=achieved,
            constraint_target=self.target,
            constraint_residual=max(map(abs, (achieved - self.target).tolist())),
            twist_error=twist_error,
            bound_violation=0.0,
            active_bounds=(),
            rank=6,
            _sigma_min=lambda: _sigma_min_Jr(self.la, X[:, 1 + r :]),
            constraint_rank=r,
            _constraint_sigma_min=lambda: _sigma_min_A(self.la, self.A),
            discrete_residual=residual,
            predicted_error=predicted,
            solve_time=t2 - t0,
            timings={"kinematics": t1 - t0, "solve": t2 - t1},
            message="",
        )
        return solution


def _sigma_min_Jr(la: SimpleNamespace, K: np.ndarray) -> float:
    """σ_min(J_r) = 1 / σ_max(K), K = M⁻¹[I_6; 0] (module docstring)."""
    return 1.0 / math.sqrt(max(float(la.eigvals(K.T @ K)[-1]), 1e-300))


def _sigma_min_A(la: SimpleNamespace, A: np.ndarray) -> float:
    """σ_min(A)."""
    return math.sqrt(max(float(la.eigvals(A @ A.T)[0]), 0.0))


def _margin(solver) -> float:  # type: ignore[no-untyped-def]
    """How far inside its bounds a clean θ̇ must be: more than the status rule's "on a bound"
    tolerance (:func:`cjik.limits.active_bounds`, 1e-9 · max(1, |bound|))."""
    return 2e-9 * max(1.0, *solver.robot.velocity_limits)


class FastCJ:
    """Fast path of the null-space constrained-Jacobian solver (square case)."""

    def __init__(self, solver) -> None:  # type: ignore[no-untyped-def]
        self.kernel = Kernel(solver, lambda X: X[:, 0], margin=_margin(solver))

    def solve(self, q: object, twist: object, dt: object) -> Solution | None:
        return self.kernel.solve(q, twist, dt)


class FastQP:
    """Fast path of the QP solver (DAQP, the default backend): with no bound active the
    closed-form optimum (module docstring), no backend call; anything else goes to the
    readable path."""

    def __init__(self, solver) -> None:  # type: ignore[no-untyped-def]
        self.solver = solver
        self.kernel = Kernel(
            solver,
            self._closed_form,
            margin=_margin(solver),
            tracking_tol=TRACKING_TOL,  # else the readable status rule says SINGULAR
        )
        self.W = np.diag(solver.weights)
        self.damping, self.W_over_damping = math.nan, self.W  # W/λ, for the λ last seen

    def _closed_form(self, X: np.ndarray) -> np.ndarray | None:
        """x = x_cj − K (KᵀK + W/λ)⁻¹ Kᵀ x_cj (λ > 0), or x_cj (λ = 0)."""
        s, r = self.solver, self.kernel.r
        x, K = X[:, 0], X[:, 1 + r :]
        if s.damping <= 0.0:
            return x
        if s.damping != self.damping:
            self.damping, self.W_over_damping = s.damping, self.W / s.damping
        Z, info = self.kernel.la.posv(K.T.dot(K) + self.W_over_damping, K.T.dot(x))
        if info != 0:
            return None
        return x - K.dot(Z)

    def solve(self, q: object, twist: object, dt: object) -> Solution | None:
        return self.kernel.solve(q, twist, dt)
