r"""Fast per-step paths: the readable solvers' numbers with far fewer calls (issue 5).

Most of a readable step is Python and NumPy call overhead, not arithmetic (an 8×8
``numpy.linalg.solve`` costs 6 µs, the same solve through LAPACK's ``dgesv`` 1.7 µs).
A :class:`Kernel` computes what one step needs with one Pinocchio update into
preallocated buffers and calls LAPACK directly. It covers the common case — a
material insertion point (:class:`~cjik.InsertionConstraint`), the full 6-D task, no
secondary objective, n = 6 + r joints — and returns ``None`` whenever anything falls
outside it (bad or non-finite input, the first solve, a singular or nearly singular
configuration, a bound the law leaves, a backend result that needs care), so the
readable path computes, reports or raises exactly as it always does. Tests check
that both paths give the same θ̇, status and residuals.

CJ: with n = 6 + r the law is the square system

.. math::  M \dot\theta = \begin{bmatrix} J_e \\ A \end{bmatrix} \dot\theta
           = \begin{bmatrix} \bar u \\ b \end{bmatrix}

(J_r regular ⇔ M regular, and then its solution is eq. 18-20's). M's LU factors also
give σ_min(J_r) exactly: M⁻¹[u; 0] is the x ∈ null(A) with J_e x = u, so with
J_r = J_e Z (Z an orthonormal basis of null(A)), σ_min(J_r) = 1/‖M⁻¹[:, :6]‖₂.

The discrete-time correction (:mod:`cjik.solvers.base`) takes the Newton step
δ = [J_e; J_c(q⁺)]⁻¹ [0; −r/dt]; for the square CJ system, re-solving with the target
moved by A δ gives exactly θ̇ + δ (J_e δ = 0), so it needs no second solve.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from ..constraint import InsertionConstraint
from .base import LazySolution, Solution, Status, Step

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL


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


def regular(S: np.ndarray) -> bool:
    """S = A Aᵀ: A has full row rank with margin (σ_min(A) ≥ 1e-8 max(1, σ_max(A)), ten
    times the readable path's test); False (NaN included) leaves the step to it."""
    low, high = spd_extremes(S)
    return low > 1e-16 * max(1.0, high)


def _sigma_min(K: np.ndarray) -> float:
    """σ_min(J_r) = 1 / σ_max(K), K = M⁻¹[:, :6] (module docstring)."""
    return 1.0 / math.sqrt(max(float(lapack.dsyevd(K.T @ K, compute_v=0)[0][-1]), 1e-300))


def eligible(solver) -> bool:  # type: ignore[no-untyped-def]
    """Whether a fast path covers this solver's configuration."""
    return (
        type(solver.constraint) is InsertionConstraint
        and solver.task == "full"
        and not solver.secondary
        and solver.robot.nv == 6 + solver.constraint.r
    )


class Kernel:
    """Buffers and the per-step kinematics of the fast paths.

    After :meth:`load` returns True: ``M`` = [J_e; A] (n×n, Fortran order), ``rhs`` =
    [ū; b] with b = −k c, ``A``, ``error`` c, ``lower``/``upper`` — the values
    ``Solver.prepare`` computes. ``J_e``, ``target`` are views into the buffers.
    """

    def __init__(self, solver) -> None:  # type: ignore[no-untyped-def]
        robot, c = solver.robot, solver.constraint
        self.solver = solver
        self.constraint = c
        self.model = robot.model
        self.data = robot.model.createData()
        self.next_data = robot.model.createData()
        self.nv, self.r = robot.nv, c.r
        self.ee, self.fa = robot.ee_frame_id, c.frame_id
        self.Lambda = np.array(c.Lambda)
        self.H_lin = np.array(c.H[:, :3])
        self.H_rot = np.array(c.H[:, 3:]) if np.any(c.H[:, 3:]) else None
        self.HR = self.H_lin @ c.rotation.T  # R_rᵀ(p_r − o) = R_arᵀ(p − R_aᵀ(o − p_a))
        # the paper's case (H = eq. 13 or "x", no rotation): c is a slice of that vector
        self.lateral = self.H_rot is None and np.array_equal(self.HR, np.eye(3)[: self.r])
        self.Ad = np.array(c.Ad_ra)
        self.placement = c.placement
        self.point = np.array(c.point)
        qmin, qmax = robot.position_limits
        self.q_range = np.vstack([qmin, qmax])  # (2, nv)
        vmax = np.array(robot.velocity_limits)
        zeros = np.zeros(self.nv)
        self.clip_lo = np.vstack([-vmax, zeros])  # lower ∈ [−v, 0], upper ∈ [0, v]
        self.clip_hi = np.vstack([zeros, vmax])
        self.flip = robot.flipper_index
        if robot.flipper is not None:
            self.h_lo, self.h_hi = robot.flipper.height_range
            self.l_f, self.flip_rate = robot.flipper.length, robot.flipper.speed_limit
        n = self.nv
        self.M = np.empty((n, n), order="F")
        self.rhs = np.empty(n)
        self.J_e = self.M[:6]
        self.A = self.M[6:]  # written in place by load
        self.target = self.rhs[6:]
        self.E = np.hstack([self.H_lin, np.zeros((self.r, 3))])  # error Jacobian's H E factor
        self.newton_M = np.empty((n, n), order="F")  # [J_e; J_c(q⁺)]
        self.newton_rhs = np.zeros(n)
        self.q = self.twist = self.error = self.lower = self.upper = None
        self.dt = 0.0

    def load(self, q: object, twist: object, dt: object) -> bool:
        """Compute the step; False hands it to the readable path (which validates).

        A non-finite ū is not checked here: it makes the residual NaN, and every fast path
        accepts a result only if its residual compares ≤ its tolerance.
        """
        try:
            q = np.asarray(q, dtype=float)
            twist = np.asarray(twist, dtype=float)
            dt = float(dt)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return False
        if q.shape != (self.nv,) or twist.shape != (6,) or not (0.0 < dt < math.inf):
            return False
        if not math.isfinite(float(q @ q)):
            return False  # (ū's finiteness shows in the residual)
        c = self.constraint
        if not c.engaged:
            return False  # the first solve engages the constraint on validated input
        model, data, M, rhs = self.model, self.data, self.M, self.rhs
        pin.computeJointJacobians(model, data, q)
        M[:6] = pin.getFrameJacobian(model, data, self.ee, _LWA)
        np.matmul(self.Lambda, pin.getFrameJacobian(model, data, self.fa, _LOCAL), out=self.A)
        self.error = error = self._error(pin.updateFramePlacement(model, data, self.fa))
        rhs[:6] = twist
        np.multiply(error, -self.solver.drift_gain, out=self.target)
        clip_lo, clip_hi = self.clip_lo, self.clip_hi
        if self.flip is not None:  # eq. 5 at the current angle: l_f sin α α̇_max
            x = min(max(float(q[self.flip]), self.h_lo), self.h_hi) / self.l_f
            v = self.l_f * math.sqrt(max(0.0, 1.0 - x * x)) * self.flip_rate
            clip_lo[0, self.flip], clip_hi[1, self.flip] = -v, v
        # limits.step_bounds: (q_range − q)/dt clamped into [−v, 0] and [0, v]
        self.lower, self.upper = np.minimum(
            np.maximum((self.q_range - q) * (1.0 / dt), clip_lo), clip_hi
        )
        self.q, self.twist, self.dt = q, twist, dt
        return True

    @property
    def twist_norm(self) -> float:
        """|ū| (the residual tolerances scale with max(1, |ū|))."""
        return math.sqrt(float(self.twist @ self.twist))

    def tolerance(self, residual: float, tol: float) -> bool:
        """residual ≤ tol · max(1, |ū|), False for NaN (|ū| computed only when needed)."""
        return residual <= tol or residual <= tol * self.twist_norm

    def _error(self, oMa: pin.SE3) -> np.ndarray:
        """c = H [R_rᵀ (p_r − o); log(R_refᵀ R_r)] (InsertionConstraint.offset)."""
        c = self.constraint
        d = self.point - oMa.actInv(c.opening)
        error = d[: self.r] if self.lateral else self.HR @ d
        if self.H_rot is not None:
            R = oMa.rotation @ self.placement.rotation
            error = error + self.H_rot @ pin.log3(c.reference_rotation.T @ R)
        return error

    def inside(self, qdot: np.ndarray) -> bool:
        """lower ≤ θ̇ ≤ upper."""
        return not ((qdot > self.upper) | (qdot < self.lower)).any()

    def strictly_inside(self, qdot: np.ndarray) -> bool:
        """lower < θ̇ < upper (no bound active)."""
        return not ((qdot >= self.upper) | (qdot <= self.lower)).any()

    # -- the discrete-time form ---------------------------------------------------------
    def newton_step(self, qdot: np.ndarray, goal: np.ndarray) -> tuple[float, np.ndarray | None]:
        """(predicted residual, Newton δ with J_e δ = 0 and J_c(q⁺) δ dt = −r, or None)."""
        model, data = self.model, self.next_data
        q_next = self.q + qdot * self.dt
        pin.forwardKinematics(model, data, q_next)
        oMa = pin.updateFramePlacement(model, data, self.fa)
        residual = self._error(oMa) - goal
        worst = max(map(abs, residual.tolist()))
        if worst <= self.solver.discrete_tol:
            return worst, None
        pin.computeJointJacobians(model, data, q_next)
        # the exact Jacobian of c at q⁺: H [[I, [d]×], [0, J_log3]] Ad_ra J_a (error_jacobian)
        oMr = oMa * self.placement
        d = oMr.rotation.T @ (oMr.translation - self.constraint.opening)
        E = self.E  # [H_lin, H_lin [d]× + H_rot J_log3]
        E[:, 3:] = self.H_lin @ pin.skew(d)
        if self.H_rot is not None:
            log = pin.log3(self.constraint.reference_rotation.T @ oMr.rotation)
            E[:, 3:] += self.H_rot @ pin.Jlog3(pin.exp3(log))
        M, rhs = self.newton_M, self.newton_rhs
        M[:6] = self.J_e
        M[6:] = (E @ self.Ad) @ pin.getFrameJacobian(model, data, self.fa, _LOCAL)
        rhs[6:] = residual * (-1.0 / self.dt)
        _, _, delta, info = lapack.dgesv(M, rhs)
        return worst, (delta if info == 0 else None)

    def discrete(
        self, qdot: np.ndarray, resolve: Callable[[np.ndarray, np.ndarray], np.ndarray | None]
    ) -> tuple[np.ndarray, float] | None:
        """Solver._correct_discrete by Newton steps: (θ̇, predicted residual) or None.

        ``resolve(θ̇, δ)`` re-solves with the target already moved by A δ and returns the
        new θ̇, or None to hand the step back.
        """
        s = self.solver
        goal = (1.0 - min(s.drift_gain * self.dt, 1.0)) * self.error
        for _ in range(s.discrete_iterations):
            worst, delta = self.newton_step(qdot, goal)
            if delta is None:
                return (qdot, worst) if worst <= s.discrete_tol else None
            self.target += self.A @ delta
            qdot = resolve(qdot, delta)
            if qdot is None:
                return None
        data = self.next_data
        pin.forwardKinematics(self.model, data, self.q + qdot * self.dt)
        oMa = pin.updateFramePlacement(self.model, data, self.fa)
        return qdot, max(map(abs, (self._error(oMa) - goal).tolist()))

    def solution(
        self, qdot: np.ndarray, times: tuple[float, float, float], **fields: object
    ) -> Solution | None:
        """An OK Solution of θ̇ (Solver._solution's fields and the timing split), or None if
        its constraint residual is not ≤ the solver's tolerance (NaN included)."""
        residual = self.M @ qdot - self.rhs  # [J_e θ̇ − ū; A θ̇ − b]
        worst = max(map(abs, residual[6:].tolist()))
        if not self.tolerance(worst, self.solver.constraint_tol):
            return None
        t0, t1, t2 = times
        t3 = time.perf_counter()
        target = self.target.copy()
        return LazySolution(
            qdot=qdot,
            status=Status.OK,
            constraint_velocity=residual[6:] + target,
            constraint_target=target,
            constraint_residual=worst,
            twist_error=residual[:6],
            solve_time=t3 - t0,
            timings={"kinematics": t1 - t0, "build": t2 - t1, "solve": t3 - t2},
            **fields,  # type: ignore[arg-type]
        )


class FastCJ:
    """Fast path of the null-space constrained-Jacobian solver (square case)."""

    def __init__(self, solver) -> None:  # type: ignore[no-untyped-def]
        self.solver = solver
        self.k = Kernel(solver)
        n = solver.robot.nv
        self.B = np.asfortranarray(np.hstack([np.zeros((n, 1)), np.eye(n)]))  # [[ū; b], I]

    def solve(self, q: object, twist: object, dt: object) -> Solution | None:
        t0 = time.perf_counter()
        k, s = self.k, self.solver
        if not k.load(q, twist, dt):
            return None
        t1 = time.perf_counter()
        B = self.B  # [[ū; b], I]: θ̇ and M⁻¹ from one factorisation
        B[:, 0] = k.rhs
        X, info = lapack.dgesv(k.M, B)[2:]
        if info != 0:
            return None
        qdot, inverse = X[:, 0], X[:, 1:]
        # 1/‖M⁻¹‖_F bounds both σ_min(J_r) = 1/‖M⁻¹[:, :6]‖₂ and σ_min(A) ≥ 1/‖M⁻¹[:, 6:]‖₂
        # from below: no damping is due and A has full rank (the readable path's test,
        # σ_min(A) ≥ 1e-9 max(1, σ_max(A)), holds for any σ_max(A) < 2e5, i.e. any robot
        # smaller than a few km); the exact σ_min(J_r) is computed if the Solution's is read
        frobenius = lapack.dlange("F", inverse)  # scaled in LAPACK: no overflow near singular
        t2 = time.perf_counter()
        if not frobenius * 2.0 * s.singular_threshold <= 1.0:
            return None  # damping near or on, or A near singular: the readable path decides
        if not k.inside(qdot):
            return None  # a bound left: the readable path words it
        discrete_residual = math.nan
        if s.discrete and s.drift_gain > 0.0:
            corrected = k.discrete(qdot, self._resolve)
            if corrected is None:
                return None
            qdot, discrete_residual = corrected
        return k.solution(
            qdot,
            (t0, t1, t2),
            rank=6,
            sigma_min=partial(_sigma_min, inverse[:, :6].copy()),
            discrete_residual=discrete_residual,
        )

    def _resolve(self, qdot: np.ndarray, delta: np.ndarray) -> np.ndarray | None:
        """The square system with the target moved by A δ: θ̇ + δ exactly (J_e δ = 0)."""
        qdot = qdot + delta
        return qdot if self.k.inside(qdot) else None


class FastQP:
    """Fast path of the QP solver with DAQP called directly (warm-started), when no
    bound is active (then the QP's optimum is clean and needs no correction)."""

    def __init__(self, solver) -> None:  # type: ignore[no-untyped-def]
        from .qp import TRACKING_TOL  # (qp imports this module)

        self.solver = solver
        self.k = Kernel(solver)
        self.tracking_tol = TRACKING_TOL
        self.W = np.concatenate([solver._sqrt_w, np.ones(solver.constraint.r)])[:, None]
        self.P: np.ndarray | None = None
        self.Mw: np.ndarray | None = None

    def solve(self, q: object, twist: object, dt: object) -> Solution | None:
        t0 = time.perf_counter()
        k, s = self.k, self.solver
        if not k.load(q, twist, dt):
            return None
        S = k.A @ k.A.T
        if not regular(S):
            return None
        t1 = time.perf_counter()
        self.Mw = Mw = self.W * k.M  # [W^½ J_e; A]
        P = Mw.T @ Mw
        P.flat[:: P.shape[0] + 1] += s.damping
        self.P = P
        x = self._qp()
        t2 = time.perf_counter()
        if x is None:
            return None
        discrete_residual = math.nan
        if s.discrete and s.drift_gain > 0.0:
            corrected = k.discrete(x, lambda qdot, delta: self._qp())
            if corrected is None:
                return None
            x, discrete_residual = corrected
        return k.solution(
            x,
            (t0, t1, t2),
            rank=k.r,
            sigma_min=math.sqrt(spd_extremes(S)[0]),
            discrete_residual=discrete_residual,
        )

    def _qp(self) -> np.ndarray | None:
        """DAQP on the current target; None unless its optimum is clean, strictly inside
        the bounds and tracks the twist (QPSolver._solve's OK case, no correction)."""
        k, s = self.k, self.solver
        f = -((self.W[:, 0] * k.rhs) @ self.Mw)
        step = Step(k.q, k.twist, k.dt, None, k.J_e, k.A, k.target.copy(), k.lower, k.upper)  # type: ignore[arg-type]
        x = s._solve_daqp(step, self.P, f)[0]
        if x is None or not k.strictly_inside(x):
            return None
        residual = k.M @ x - k.rhs
        tol = s.constraint_tol * max(1.0, k.twist_norm)
        if not max(map(abs, residual[6:].tolist())) <= 1e-3 * tol:  # _enforce would correct
            return None
        twist_error = residual[:6]
        if not math.sqrt(float(twist_error @ twist_error)) <= self.tracking_tol * max(
            1.0, k.twist_norm
        ):
            return None
        return x
