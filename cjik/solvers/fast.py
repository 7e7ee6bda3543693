r"""Fast per-step paths: the readable solvers' numbers with far fewer calls (issue 5).

Most of a readable step is Python and NumPy call overhead, not arithmetic (an 8×8
``numpy.linalg.solve`` costs 6 µs, the same solve through LAPACK's ``dgesv`` 1.7 µs; an
8-element bound check is faster on a Python list than as four NumPy calls). A
:class:`Kernel` computes what one step needs with one Pinocchio update into preallocated
buffers and one LAPACK factorisation. It covers the common case — a material insertion
point (:class:`~cjik.InsertionConstraint`), the full 6-D task, no secondary objective,
n = 6 + r joints — and returns ``None`` whenever anything falls outside it (bad or
non-finite input, the first solve, a singular or nearly singular configuration, a CJ
output beyond a bound, a QP result that needs care), so the readable path computes,
reports or raises exactly as it always does. Tests check that both paths give the same
θ̇, status, message and residuals.

**CJ.** With n = 6 + r the law is the square system

.. math::  M \dot\theta = \begin{bmatrix} J_e \\ A \end{bmatrix} \dot\theta
           = \begin{bmatrix} \bar u \\ b \end{bmatrix}

(J_r regular ⇔ M regular, and then its solution is eq. 18-20's). One ``dgesv`` with the
right-hand sides [[ū; b], [0; I_r], [I_6; 0]] gives θ̇, N = M⁻¹[0; I_r] (J_e N = 0,
A N = I: a basis of null(J_e)) and K = M⁻¹[I_6; 0]. K also gives σ_min(J_r) exactly:
K u is the x ∈ null(A) with J_e x = u, so with J_r = J_e Z (Z an orthonormal basis of
null(A)), σ_min(J_r) = 1/‖K‖₂.

**QP.** With no bound active, the QP's optimum is the optimum of its equality-constrained
part (the box then only cuts away points the objective does not prefer: the problem is
convex), which has a closed form. Every x with A x = b is x = K v + N b (v = J_e x), so
½‖W^½(J_e x − ū)‖² + ½λ‖x‖² is minimised by (W + λKᵀK) v = W ū − λKᵀN b, i.e.

.. math::  x = x_{cj} - K (K^\top K + W/\lambda)^{-1} K^\top x_{cj}

(x_cj the CJ solution; the ρ-term of the objective is zero on A x = b). The path checks
that x lies inside the bounds with a margin larger than the readable path's "on a bound"
tolerance, so both paths agree that no bound is active. Otherwise DAQP solves the QP on
the kernel's matrices, as the readable path calls it, and the result is taken when it
needs no correction (the readable path's status rules then apply unchanged).

**Discrete-time form** (:mod:`cjik.solvers.base`). The readable path's Newton step is the
δ with J_e δ = 0 and J_c(q⁺) δ dt = −r, J_c the exact error Jacobian at q⁺. With N a
basis of null(J_e), δ = N y, (J_c(q⁺) N) y = −r/dt: an r×r solve, no second
factorisation. Moving the target by A δ = y moves the CJ solution by N y = δ exactly and,
with no bound active, the QP solution by (I − K(KᵀK + W/λ)⁻¹Kᵀ) N y (both are affine in
b); with a bound active the QP is solved again.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial

import numpy as np
import pinocchio as pin
from scipy.linalg import blas, lapack

from cjik.constraints.insertion import InsertionConstraint
from cjik.solvers.base import LazySolution, Solution, Status, Step

_new = object.__new__
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL

#: 1/‖M⁻¹‖_F is a lower bound of σ_min(J_r) = 1/‖K‖₂ and of σ_min(A); the fast paths run
#: only where it is ≥ 2 × this (the CJ law's default damping threshold): no damping is due
#: there, and A has full rank with margin.
REGULAR = 1e-3

#: QP statuses the bounded fast path returns (any other goes to the readable path)
_FAST_STATUSES = (Status.OK, Status.LIMITED)


def spd_extremes(S: np.ndarray) -> tuple[float, float]:
    """(λ_min, λ_max) of a small symmetric PSD matrix (closed form for 1×1 and 2×2)."""
    n = S.shape[0]
    if n <= 2:
        rows = S.tolist()
        if n == 1:
            return rows[0][0], rows[0][0]
        (a, b), (c, d) = rows
        half_trace = 0.5 * (a + d)
        root = math.sqrt(max(half_trace * half_trace - (a * d - b * c), 0.0))
        return max(half_trace - root, 0.0), half_trace + root
    eig = lapack.dsyevd(S, compute_v=0)[0]
    return max(float(eig[0]), 0.0), float(eig[-1])


def _sigma_min_Jr(K: np.ndarray) -> float:
    """σ_min(J_r) = 1 / σ_max(K), K = M⁻¹[I_6; 0] (module docstring)."""
    return 1.0 / math.sqrt(max(float(lapack.dsyevd(K.T @ K, compute_v=0)[0][-1]), 1e-300))


def _sigma_min_A(A: np.ndarray) -> float:
    """σ_min(A) (the QP reports A's conditioning)."""
    return math.sqrt(spd_extremes(A @ A.T)[0])


def _solve_small(C: np.ndarray, g: list[float]) -> list[float] | None:
    """y with C y = g for a small square C (closed form for r ≤ 2); None if singular."""
    if len(g) <= 2:
        C = C.tolist()
    if len(g) == 1:
        c = C[0][0]
        return [g[0] / c] if c != 0.0 and math.isfinite(c) else None
    if len(g) == 2:
        (a, b), (c, d) = C
        det = a * d - b * c
        if det == 0.0 or not math.isfinite(det):
            return None
        return [(d * g[0] - b * g[1]) / det, (a * g[1] - c * g[0]) / det]
    _, _, y, info = lapack.dgesv(C, np.array(g))
    return y.tolist() if info == 0 else None


def _moved(
    response: np.ndarray, inside: Callable[[np.ndarray], bool], qdot: np.ndarray, y: np.ndarray
) -> np.ndarray | None:
    """θ̇ + response · y, the solution for a target moved by y, if inside the bounds."""
    qdot = qdot + response.dot(y)
    return qdot if inside(qdot) else None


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
    pose directly. :meth:`load` computes, at q: ``M`` = [J_e; A] (n×n, Fortran order),
    the right-hand side [ū; b] with b = −k c (``rhs``; ``target`` is b), ``minus_error``
    −c and the step's speed bounds (Python lists with
    :func:`cjik.limits.step_bounds`'s numbers). :meth:`factor` solves the square system;
    :meth:`discrete` applies the discrete-time form.
    """

    def __init__(self, solver, margin: float = 0.0) -> None:  # type: ignore[no-untyped-def]
        robot, c = solver.robot, solver.constraint
        self.solver = solver
        self.constraint = c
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
        self.model, self.data = model, model.createData()  # at q, then at the predicted q⁺
        self.nv, self.r = robot.nv, c.r
        self.q_shape = (robot.nv,)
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
        qmin, qmax = robot.position_limits
        self.limits = list(
            zip(robot.velocity_limits.tolist(), qmin.tolist(), qmax.tolist(), strict=True)
        )
        self.flip = robot.flipper_index
        if robot.flipper is not None:
            f = robot.flipper
            self.h_lo, self.h_hi = f.height_range
            self.l_f, self.flip_rate = f.length, f.speed_limit
        # a step is handed over if θ̇ comes within `margin` of a bound (the QP: its "on a
        # bound" test, cjik.limits.active_bounds, uses 1e-9 × max(1, |bound|) ≤ margin)
        self.margin = margin
        n, r = self.nv, self.r
        self.M = np.empty((n, n), order="F")
        B = np.zeros((n, n + 1), order="F")  # [[ū; b], [0; I_r], [I_6; 0]]
        B[6:, 1 : 1 + r] = np.eye(r)
        B[:6, 1 + r :] = np.eye(6)
        self.B = B
        self.rhs, self.target = B[:, 0], B[6:, 0]
        self.q = self.twist = self.minus_error = self.A = None
        self.lower: list[float] = []  # the step's bounds, and inside them by the margin
        self.upper: list[float] = []
        self.inner: tuple[list[float], list[float]] = ([], [])
        self.dt = 0.0

    # -- the step at q --------------------------------------------------------------------
    def load(self, q: object, twist: object, dt: object) -> bool:
        """Compute the step at q; False hands it to the readable path (which validates).

        A non-finite ū is not checked here: it makes the residual NaN, and every fast path
        accepts a result only if its residual compares ≤ its tolerance.
        """
        try:
            q = np.asarray(q, dtype=float)
            twist = np.asarray(twist, dtype=float)
            dt = float(dt)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return False
        if q.shape != self.q_shape or twist.shape != (6,) or not (0.0 < dt < math.inf):
            return False
        qs = q.tolist()
        c = self.constraint
        if not math.isfinite(sum(qs)) or not c.engaged:
            return False  # (the first solve engages the constraint, on validated input)
        model, data, M = self.model, self.data, self.M
        pin.computeJointJacobians(model, data, q)
        M[:6] = pin.getFrameJacobian(model, data, self.ee, _LWA)
        J = pin.getFrameJacobian(model, data, self.fr, _LOCAL)  # J_0r^B
        oMr = pin.updateFramePlacement(model, data, self.fr)
        # A = H J_0r^B (J is new every step, so a Solution may keep A)
        self.A = M[6:] = J[self.rows] if self.rows is not None else self.H.dot(J)
        self.minus_error = self._minus_error(oMr)[0]
        self.rhs[:6] = twist
        np.multiply(self.minus_error, self.solver.drift_gain, out=self.target)  # b = −k c
        self.q, self.twist, self.dt = q, twist, dt
        self._bounds(qs, dt)
        return True

    def _bounds(self, qs: list[float], dt: float) -> None:
        """cjik.limits.step_bounds, on Python floats (8 numbers: faster than NumPy calls)."""
        limits = self.limits  # (v_max, q_min, q_max) per joint
        if self.flip is not None:  # Flipper.height_rate_bound (eq. 5) at the current angle
            h = qs[self.flip]  # (beyond the range's ends, the end's bound)
            h = self.h_lo if h < self.h_lo else (self.h_hi if h > self.h_hi else h)
            x = h / self.l_f
            x = -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
            limits = limits.copy()
            _, a, b = limits[self.flip]
            limits[self.flip] = (self.l_f * math.sin(math.acos(x)) * self.flip_rate, a, b)
        lower, upper = [], []
        for (v, a, b), x in zip(limits, qs, strict=False):  # (lengths checked in load)
            # max(−v, min(0, (q_min − q)/dt)) and min(v, max(0, (q_max − q)/dt))
            p = (a - x) / dt
            if p > 0.0:
                p = 0.0
            if p < -v:
                p = -v
            lower.append(p)
            p = (b - x) / dt
            if p < 0.0:
                p = 0.0
            if p > v:
                p = v
            upper.append(p)
        self.lower, self.upper = lower, upper
        m = self.margin
        self.inner = ([a + m for a in lower], [b - m for b in upper]) if m else (lower, upper)

    def inside(self, qdot: np.ndarray) -> bool:
        """lower + margin ≤ θ̇ ≤ upper − margin."""
        lower, upper = self.inner
        for a, x, b in zip(lower, qdot.tolist(), upper, strict=False):
            if not a <= x <= b:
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

    def factor(self, threshold: float = REGULAR) -> np.ndarray | None:
        """M⁻¹ [[ū; b], [0; I_r], [I_6; 0]] = [θ̇_cj, N, K], or None unless
        1/‖M⁻¹‖_F ≥ 2 threshold (no damping is due, A has full rank with margin)."""
        X, info = lapack.dgesv(self.M, self.B)[2:]
        if info != 0:
            return None
        # 1/‖M⁻¹‖_F bounds σ_min(J_r) = 1/‖K‖₂ and σ_min(A) ≥ σ_min(M) from below; A's
        # full-rank test (σ_min(A) ≥ 1e-9 max(1, σ_max(A))) then holds for any
        # σ_max(A) < 2e6, i.e. any arm smaller than a few km. (BLAS dnrm2 of the F-ordered
        # columns: scaled, so a huge inverse near a singularity does not overflow; NaN fails.)
        if not blas.dnrm2(X[:, 1:].ravel(order="F")) * 2.0 * threshold <= 1.0:
            return None  # damping near or on, or A near singular: the readable path decides
        return X

    # -- the discrete-time form -----------------------------------------------------------
    def newton_matrix(self, T: np.ndarray, o_r: np.ndarray, oMr: pin.SE3) -> np.ndarray:
        """J_c(q⁺) N = H [[I, [d]×], [0, J_log3]] T with T = J_0r^B(q⁺) N and d = −o_r
        (InsertionConstraint.error_jacobian)."""
        if self.rows is not None:
            return (T[:3] - pin.skew(o_r).dot(T[3:]))[self.rows]
        E = np.eye(6)
        E[:3, 3:] = pin.skew(-o_r)
        R = self.constraint.reference_rotation
        if R is not None:
            E[3:, 3:] = pin.Jlog3(R.T.dot(oMr.rotation))
        return self.H.dot(E).dot(T)

    def discrete(
        self,
        qdot: np.ndarray,
        N: np.ndarray,
        advance: Callable[[np.ndarray, np.ndarray], np.ndarray | None],
    ) -> tuple | None:
        """Solver._correct_discrete by Newton steps: (θ̇, predicted residual) or None.

        Each Newton step δ = N y moves the target by y = A δ; ``advance(θ̇, y)`` returns the
        solver's θ̇ for the moved target (for CJ θ̇ + N y), or None to hand the step back.
        """
        s = self.solver
        model, data, dt, fr = self.model, self.data, self.dt, self.fr
        # goal = (1 − min(k dt, 1)) c; with m = −c, the residual c⁺ − goal is −(m⁺ − g)
        g = (1.0 - min(s.drift_gain * dt, 1.0)) * self.minus_error
        for _ in range(s.discrete_iterations):
            pin.computeJointJacobians(model, data, qdot * dt + self.q)
            oMr = pin.updateFramePlacement(model, data, fr)
            m, o_r = self._minus_error(oMr)
            w = (m - g).tolist()  # −residual
            worst = max(map(abs, w))
            if worst <= s.discrete_tol:
                return qdot, worst
            T = pin.getFrameJacobian(model, data, fr, _LOCAL).dot(N)
            y = _solve_small(self.newton_matrix(T, o_r, oMr), [e / dt for e in w])
            if y is None:
                return None
            y = np.array(y)
            self.target += y  # A δ = A N y = y
            qdot = advance(qdot, y)
            if qdot is None:
                return None
        pin.forwardKinematics(model, data, qdot * dt + self.q)
        m = self._minus_error(pin.updateFramePlacement(model, data, fr))[0]
        return qdot, max(map(abs, (m - g).tolist()))

    def finish(
        self,
        qdot: np.ndarray,
        N: np.ndarray,
        advance: Callable[[np.ndarray, np.ndarray], np.ndarray | None],
        times: tuple[float, float, float],
        tol_factor: float = 1.0,
        tracking_tol: float | None = None,
        **fields: object,
    ) -> Solution | None:
        """The discrete-time form (when on), then :meth:`solution`; None hands back."""
        s = self.solver
        discrete_residual = math.nan
        if s.discrete and s.drift_gain > 0.0:
            corrected = self.discrete(qdot, N, advance)
            if corrected is None:
                return None
            qdot, discrete_residual = corrected
        return self.solution(
            qdot, times, tol_factor, tracking_tol, discrete_residual=discrete_residual, **fields
        )

    def solution(
        self,
        qdot: np.ndarray,
        times: tuple[float, float, float],
        tol_factor: float = 1.0,
        tracking_tol: float | None = None,
        **fields: object,
    ) -> Solution | None:
        """A Solution of θ̇ (Solver._solution's fields and the timing split; OK unless
        ``fields`` say otherwise), or None if its constraint residual is not ≤ tol_factor ×
        the solver's tolerance, or (with ``tracking_tol``) |J_e θ̇ − ū| not ≤
        tracking_tol · max(1, |ū|); NaN fails both."""
        achieved = self.M.dot(qdot)  # [J_e θ̇; A θ̇]
        goal = self.rhs.copy()  # [ū; b] (the buffer is reused next step)
        residual = achieved - goal  # checked, not trusted
        worst = max(map(abs, residual[6:].tolist()))
        tol = self.solver.constraint_tol * tol_factor
        if not (worst <= tol or worst <= tol * math.sqrt(float(self.twist.dot(self.twist)))):
            return None
        if tracking_tol is not None:
            miss = residual[:6].dot(residual[:6])
            if not (
                miss <= tracking_tol**2 or miss <= tracking_tol**2 * self.twist.dot(self.twist)
            ):
                return None
        t0, t1, t2 = times
        t3 = time.perf_counter()
        solution = _new(LazySolution)  # its fields set at once (no dataclass __init__)
        state = solution.__dict__
        state.update(
            qdot=qdot,
            status=Status.OK,
            constraint_velocity=achieved[6:],
            constraint_target=goal[6:],
            constraint_residual=worst,
            twist_error=residual[:6],
            bound_violation=0.0,
            active_bounds=(),
            solve_time=t3 - t0,
            timings={"kinematics": t1 - t0, "build": t2 - t1, "solve": t3 - t2},
            message="",
        )
        state.update(fields)  # (the bounded QP path sets status, active_bounds, message)
        return solution


class FastCJ:
    """Fast path of the null-space constrained-Jacobian solver (square case)."""

    def __init__(self, solver) -> None:  # type: ignore[no-untyped-def]
        self.solver = solver
        self.k = Kernel(solver)

    def solve(self, q: object, twist: object, dt: object) -> Solution | None:
        t0 = time.perf_counter()
        k, s = self.k, self.solver
        if not k.load(q, twist, dt):
            return None
        t1 = time.perf_counter()
        X = k.factor(max(s.singular_threshold, REGULAR))
        t2 = time.perf_counter()
        if X is None:
            return None
        r = k.r
        qdot, N = X[:, 0], X[:, 1 : 1 + r]
        if not k.inside(qdot):
            return None  # a bound left: the readable path words it
        return k.finish(
            qdot,
            N,
            partial(_moved, N, k.inside),
            (t0, t1, t2),
            rank=6,
            _sigma_min=partial(_sigma_min_Jr, X[:, 1 + r :]),
        )


class FastQP:
    """Fast path of the QP solver (DAQP called directly, the default backend).

    With no bound active: the closed-form optimum (module docstring), no backend call.
    When the closed form leaves the bounds: DAQP on the kernel's matrices, then the
    readable path's own result check (``QPSolver._enforce``) and status rules
    (``QPSolver._status``); anything but an OK or LIMITED result goes back to the readable
    path.
    """

    def __init__(self, solver) -> None:  # type: ignore[no-untyped-def]
        from cjik.solvers.qp import TRACKING_TOL  # (qp imports this module)

        self.solver = solver
        vmax = max(1.0, *solver.robot.velocity_limits)
        self.k = Kernel(solver, margin=2e-9 * vmax)  # > active_bounds' 1e-9 max(1, |bound|)
        self.tracking_tol = TRACKING_TOL
        self.W = np.diag(solver.weights)
        self.damping, self.W_over_damping = math.nan, self.W  # W/λ, for the λ last seen

    def solve(self, q: object, twist: object, dt: object) -> Solution | None:
        t0 = time.perf_counter()
        k, s = self.k, self.solver
        if not k.load(q, twist, dt):
            return None
        t1 = time.perf_counter()
        X = k.factor()
        if X is None:
            return None
        r = k.r
        qdot, N, K = X[:, 0], X[:, 1 : 1 + r], X[:, 1 + r :]
        if s.damping > 0.0:  # [x, N_qp] = (I − K (KᵀK + W/λ)⁻¹ Kᵀ)[x_cj, N]
            if s.damping != self.damping:
                self.damping, self.W_over_damping = s.damping, self.W / s.damping
            T = X.T.dot(K)  # [x_cj, N, K]ᵀ K: its rows are contiguous, no copies below
            _, Z, info = lapack.dposv(T[1 + r :] + self.W_over_damping, T[: 1 + r].T)
            if info != 0:
                return None
            Y = np.subtract(X[:, : 1 + r], K.dot(Z), order="F")  # (contiguous columns)
            qdot, N_qp = Y[:, 0], Y[:, 1:]
        else:
            N_qp = N
        t2 = time.perf_counter()
        if not k.inside(qdot):
            return self._bounded(N, (t0, t1, t2))  # a bound is reached: DAQP decides
        return k.finish(
            qdot,
            N,
            partial(_moved, N_qp, k.inside),
            (t0, t1, t2),
            1e-3,  # QPSolver._enforce would correct a larger residual
            self.tracking_tol,  # else the readable path's status is SINGULAR
            rank=r,
            _sigma_min=partial(_sigma_min_A, k.A),
        )

    # -- a bound reached -------------------------------------------------------------------
    def _bounded(self, N: np.ndarray, times: tuple[float, float, float]) -> Solution | None:
        """QPSolver._solve (then _correct_discrete) on the kernel's matrices and DAQP.

        The objective (QPSolver._objective) is made once: f = −M_wᵀ g with g = [W^½ ū; b],
        so moving the target by y moves f by −Aᵀ y, and P does not change.
        """
        k, s = self.k, self.solver
        # (the kernel's target is the step's: the Newton steps move it in place)
        step = Step(k.q, k.twist, k.dt, None, k.M[:6], k.A, k.target, np.array(k.lower),
                    np.array(k.upper))  # fmt: skip
        P, f = s._objective(step)
        result = self._qp(step, P, f)
        if result is None:
            return None
        last = [(f, *result[1:])]

        def advance(x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
            moved = last[-1][0] - y.dot(k.A)  # (the kernel's target moved by y already)
            again = self._qp(step, P, moved)
            if again is None:
                return None
            last.append((moved, *again[1:]))
            return again[0]

        solution = k.finish(result[0], N, advance, times, rank=k.r,
                            _sigma_min=partial(_sigma_min_A, k.A))  # fmt: skip
        if solution is not None:  # the last solve's status, message and bounds
            _, solution.status, solution.message, solution.active_bounds = last[-1]
        return solution

    def _qp(
        self, step: Step, P: np.ndarray, f: np.ndarray
    ) -> tuple[np.ndarray, Status, str, tuple[str, ...]] | None:
        """(θ̇, status, message, joints on a bound) of QPSolver._solve when DAQP solves and
        the status is OK or LIMITED; None for anything else (the readable path words it)."""
        s = self.solver
        x, _, _ = s._solve_daqp(step, P, f)
        if x is None:
            return None
        twist_norm = math.sqrt(float(step.twist.dot(step.twist)))
        x, why = s._enforce(step, x, s.constraint_tol * max(1.0, twist_norm))
        if x is None:
            return None
        status, message, active = s._status(step, x, why, twist_norm)
        return (x, status, message, active) if status in _FAST_STATUSES else None
