r"""The insertion constraint as a hard equality in a QP with speed and position bounds.

DESIGN.md, "The QP alternative" (and trap 5: the analytic law ignores limits,
saturating its output breaks the constraint; the QP trades tracking instead):

.. math::
    \min_{\dot\theta}\ \tfrac12 \|W^{1/2}(J_e\dot\theta - \bar u)\|^2
        + \tfrac12 \lambda \|\dot\theta\|^2
        + \tfrac12 \rho \|A\dot\theta - b\|^2

    \text{s.t.}\quad A\dot\theta = b = -k\,c(q)
        \qquad \underline{\dot\theta} \le \dot\theta \le \overline{\dot\theta}

- J_e: world-aligned end-effector Jacobian (6×nv); ū: the commanded twist
  [v; ω] (eq. 21-22); W = diag(weights) per task axis.
- A = H Ad_{g_ra} J_0a^B (r×nv), the constraint Jacobian (eq. 11); b = −k c the
  drift feedback target (DESIGN trap 3), k = ``drift_gain``.
- The bounds are :func:`cjik.limits.step_bounds`: joint speed limits, the flipper's
  45 °/s as a height-speed bound l_f sin α α̇_max at the current α (eq. 5), and the
  joint ranges over the step, (q_min − q)/dt ≤ θ̇ ≤ (q_max − q)/dt.
- λ (``damping``, default 1e-10) only regularises: with 8 joints and r = 2 the
  equality leaves 6 DOF for the 6 task rows, so where J_r is regular and no bound is
  active the QP's θ̇ is the constrained-Jacobian law's (eq. 18, 20), up to a relative
  λ/σ_min(J_r)² (4e-7 at most over cond(J_r) < 100).
- The ρ term (ρ = 1) is zero wherever the equality holds, so it leaves the
  solution unchanged; it makes the Hessian J_eᵀWJ_e + ρAᵀA + λI positive definite
  wherever [J_e; A] has full column rank (so λ = 0 is allowed), which the dual
  active-set backends (DAQP, quadprog) need.

Every backend's result is checked (DESIGN.md: QP tolerances leak into the
constraint): it is clipped to the bounds, then the equality is restored on the joints
not on a bound with a minimum-norm least-squares step if its residual exceeds
1e-3 × the acceptance tolerance, and it is accepted only if |Aθ̇ − b| ≤
``constraint_tol`` · max(1, |ū|). So the returned speeds never leave the bounds.

Status: OK (no bound active, twist tracked); LIMITED (a bound is active: tracking
traded, constraint and bounds kept; the joints are named in ``active_bounds``);
SINGULAR (A rank-deficient: zero output; or, with no bound active, J_r
rank-deficient: the least-squares θ̇, twist not tracked); INFEASIBLE (the equality
and the bounds cannot hold together: zero output); FAILED (the backend failed or its
result could not be corrected: zero output). Zero is always inside the bounds.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping

import daqp
import numpy as np
import numpy.typing as npt
import qpsolvers
from scipy.optimize import linprog

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.limits import active_bounds
from cjik.model.robot import Robot
from cjik.solvers.backends import (
    DEFAULT_BACKEND,
    available_backends,
    backend_settings,
    check_backend,
    is_exact,
)
from cjik.solvers.base import Solution, Solver, Status, Step
from cjik.solvers.fast import FastQP, eligible
from cjik.validation import as_positive, as_vector

SINGULAR_RTOL = 1e-9  #: A is singular when σ_min(A) < SINGULAR_RTOL · max(1, σ_max(A))
TRACKING_TOL = 1e-6  #: twist tracked when |J_e θ̇ − ū| ≤ TRACKING_TOL · max(1, |ū|)
SECONDARY_TRACKING_TOL = 1e-2  #: the same with a weighted secondary objective on
_CORRECTION_ROUNDS = 3

# DAQP exit flags (https://darnstrom.github.io/daqp/parameters)
_DAQP_INFEASIBLE = -1
_DAQP_EQUALITY = 5  # sense flag of an equality row
_DAQP_SETTINGS = frozenset(daqp.Model().settings)


class QPSolver(Solver):
    """Joint speeds from a QP with the insertion constraint as a hard equality.

    Args:
        robot, constraint: as :class:`Solver`; further options (drift_gain,
            constraint_tol, discrete, ...) go to :class:`Solver`. ``constraint_tol``
            is also the acceptance tolerance of a backend's result (equality
            residual, relative to max(1, |ū|)).
        backend: QP backend, one of :func:`cjik.available_backends` (default DAQP).
        weights: per-axis task weights W (6,) for [v; ω], > 0 [1] (default ones).
        damping: λ ≥ 0 of the objective [1] (default 1e-10, see the module docstring).
        settings: backend settings that override cjik's (:mod:`cjik.solvers.backends`).
        secondary_weight: w_s of a secondary objective's cost ½ w_s‖θ̇ − θ̇_0‖² (it
            trades a little tracking, relative size about w_s/σ_min(J_r)²).
        direct: call DAQP directly (a warm-started ``daqp.Model``, no qpsolvers
            conversion) when the backend is ``"daqp"``: the same θ̇, and the backend
            call takes about 16 µs instead of 43 µs on the shipped robot.

    The Solution's ``rank`` and ``sigma_min`` are those of A (the QP forms no J_r);
    ``active_bounds`` names the joints on a bound; ``timings`` has "kinematics",
    "build" (rank check, objective), "solve" (the backend call) and "check".

    Raises:
        BackendNotFound: ``backend`` is unknown or not installed.
        InvalidInputError: bad weights, damping or settings (a backend that
            rejects its settings is found out here, with a one-variable test solve).
    """

    name = "qp"

    def __init__(
        self,
        robot: Robot,
        constraint: InsertionConstraint,
        *,
        backend: str = DEFAULT_BACKEND,
        weights: npt.ArrayLike | None = None,
        damping: float = 1e-10,
        settings: Mapping[str, object] | None = None,
        direct: bool = True,
        secondary_weight: float = 1e-6,
        **options: object,
    ) -> None:
        super().__init__(robot, constraint, **options)  # type: ignore[arg-type]
        self.secondary_weight = as_positive(secondary_weight, "secondary_weight")
        self.backend = check_backend(backend)
        w = np.ones(6) if weights is None else as_vector(weights, 6, "weights").copy()
        if np.any(w <= 0.0):
            raise InvalidInputError(f"weights must be > 0, got {w.tolist()}")
        w.setflags(write=False)
        self.weights = w
        self.damping = as_positive(damping, "damping", allow_zero=True)
        if settings is not None and not isinstance(settings, Mapping):
            raise InvalidInputError(f"settings must be a mapping, got {type(settings).__name__}")
        self.settings = {**backend_settings(self.backend), **dict(settings or {})}
        self.direct = bool(direct) and self.backend == "daqp"
        self._sqrt_w = np.sqrt(self.weights)
        self._daqp: daqp.Model | None = None  # the warm-started workspace of the direct path
        self._check_settings()
        if self.fast and self.direct and eligible(self):
            self._fast = FastQP(self)

    # -- setup -----------------------------------------------------------------------
    def reset(self) -> None:
        """Also drop DAQP's warm-start workspace."""
        super().reset()
        self._daqp = None

    def _check_settings(self) -> None:
        """Raise InvalidInputError if the backend rejects the settings (one-variable solve)."""
        if self.direct:
            unknown = sorted(set(self.settings) - _DAQP_SETTINGS)
            if unknown:
                raise InvalidInputError(
                    f"unknown DAQP settings {unknown}; valid: {', '.join(sorted(_DAQP_SETTINGS))}"
                )
            return
        one = np.ones(1)
        problem = qpsolvers.Problem(np.eye(1), one, None, None, None, None, -one, one)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                qpsolvers.solve_problem(problem, solver=self.backend, **self.settings)
        except Exception as exc:  # every backend has its own error types
            raise InvalidInputError(
                f"QP backend {self.backend!r} rejects the settings {self.settings}: {exc}"
            ) from exc

    # -- the solve ---------------------------------------------------------------------
    def _solve(self, step: Step) -> Solution:
        t0 = time.perf_counter()
        s = np.linalg.svd(step.A, compute_uv=False)
        rank = int(np.sum(s > SINGULAR_RTOL * max(1.0, float(s[0]))))
        fields: dict[str, object] = {"rank": rank, "sigma_min": float(s[-1])}
        if rank < self.constraint.r:
            fields["timings"] = {"build": time.perf_counter() - t0}
            return self._zero(
                step,
                Status.SINGULAR,
                f"constraint Jacobian A is singular (σ_min = {s[-1]:.3g}, rank {rank} < "
                f"r = {self.constraint.r}): the insertion point cannot be held",
                **fields,
            )
        P, f = self._objective(step)
        t1 = time.perf_counter()
        solve = self._solve_daqp if self.direct else self._solve_qpsolvers
        x, why, infeasible = solve(step, P, f)
        t2 = time.perf_counter()
        twist_norm = float(np.linalg.norm(step.twist))
        if x is not None:
            x, why = self._enforce(step, x, self.constraint_tol * max(1.0, twist_norm))
            infeasible = None if x is None else False
        if x is None:
            # the backend's word is not enough (DAQP calls some degenerate feasible problems
            # infeasible, and cannot set up some infeasible ones): an LP decides, and a
            # feasible problem gets a second try with other exact backends
            infeasible = not self._feasible(step)
            if not infeasible:
                x, note = self._fallback(step, P, f, self.constraint_tol * max(1.0, twist_norm))
                why = f"{why}; {note}" if x is not None else f"{why}; {note}"
        if x is None:
            if infeasible:
                why = "the insertion constraint cannot hold within the speed/position bounds"
            fields["timings"] = {
                "build": t1 - t0,
                "solve": t2 - t1,
                "check": time.perf_counter() - t2,
            }
            status = Status.INFEASIBLE if infeasible else Status.FAILED
            return self._zero(step, status, f"{why} ({self.backend}): zero output", **fields)

        status, message, active = self._status(step, x, why, twist_norm)
        fields["timings"] = {"build": t1 - t0, "solve": t2 - t1, "check": time.perf_counter() - t2}
        return self._solution(step, x, status, active_bounds=active, message=message, **fields)

    def _status(
        self, step: Step, x: np.ndarray, why: str, twist_norm: float
    ) -> tuple[Status, str, tuple[str, ...]]:
        """(status, message, joints on a bound) of a checked result x: LIMITED on a bound,
        else OK if the twist is tracked, SINGULAR if not (``why``: the check's note)."""
        active = active_bounds(x, step.lower, step.upper, self.robot.joint_names)
        status, notes = Status.OK, [why] if why else []
        if active:
            status = Status.LIMITED
            notes.insert(0, f"on a bound: {', '.join(active)} (tracking reduced)")
        else:
            error = step.J_task @ x - step.twist_task
            miss = math.sqrt(float(error @ error))  # (np.linalg.norm's value, without its overhead)
            # a weighted secondary objective trades a little tracking on purpose
            tol = TRACKING_TOL if step.qdot0 is None else SECONDARY_TRACKING_TOL
            if miss > tol * max(1.0, twist_norm):
                status = Status.SINGULAR
                notes.insert(0, f"J_r near singular: twist missed by {miss:.3g} (least squares)")
        return status, "; ".join(notes), active

    def _objective(self, step: Step) -> tuple[np.ndarray, np.ndarray]:
        r"""(P, f) of ½ θ̇ᵀPθ̇ + fᵀθ̇ = ½‖Mθ̇ − g‖² + ½λ‖θ̇‖² + const.

        M = [S W^{1/2} J_e; A], g = [S W^{1/2} ū; b] (ρ = 1; S the task selection, I for
        the full task): P = MᵀM + λI, f = −Mᵀg; a secondary objective θ̇_0 adds
        ½ w_s‖θ̇ − θ̇_0‖² (w_s = ``secondary_weight``).
        """
        J, u = self._sqrt_w[:, None] * step.J_e, self._sqrt_w * step.twist
        if step.S is not None:  # a reduced task: ½‖S W^{1/2}(J_e θ̇ − ū)‖²
            J, u = step.S @ J, step.S @ u
        M = np.vstack([J, step.A])
        g = np.concatenate([u, step.target])
        P = M.T @ M  # exactly symmetric (numpy uses syrk for XᵀX)
        f = -(g @ M)
        P.flat[:: P.shape[0] + 1] += self.damping
        if step.qdot0 is not None:  # secondary objective: + ½ w_s ‖θ̇ − θ̇_0‖²
            P.flat[:: P.shape[0] + 1] += self.secondary_weight
            f = f - self.secondary_weight * step.qdot0
        return P, f

    def _solve_daqp(
        self, step: Step, P: np.ndarray, f: np.ndarray
    ) -> tuple[np.ndarray | None, str, bool | None]:
        """DAQP directly: simple bounds first, then the r equality rows (sense 5, both
        bounds b: qpsolvers 4.13 leaves their lower bound at −1e30, with which DAQP 0.11
        called some feasible ill-conditioned problems infeasible).

        The workspace is kept between steps, so each solve starts from the previous
        active set (warm start); it is rebuilt after a failure.
        """
        nv, r = self.robot.nv, self.constraint.r
        bupper = np.concatenate([step.upper, step.target])
        blower = np.concatenate([step.lower, step.target])
        A = np.ascontiguousarray(step.A)
        try:
            if self._daqp is None:
                model = daqp.Model()
                model.settings = dict(self.settings)
                sense = np.zeros(nv + r, dtype=np.intc)
                sense[nv:] = _DAQP_EQUALITY
                flag = model.setup(P, f, A, bupper, blower, sense)[0]
                if flag < 0:
                    return None, f"DAQP setup failed (exit flag {flag})", None
                self._daqp = model
            else:
                flag = self._daqp.update(H=P, f=f, A=A, bupper=bupper, blower=blower)
                if flag < 0:
                    self._daqp = None
                    return None, f"DAQP update failed (exit flag {flag})", None
            x, _, flag, _ = self._daqp.solve()
        except Exception as exc:  # DAQP raises plain Python errors on bad data
            self._daqp = None
            return None, f"DAQP raised {type(exc).__name__}: {exc}", None
        if flag > 0:
            return np.array(x, dtype=float), "", False
        self._daqp = None  # do not warm-start from a failed solve
        if flag == _DAQP_INFEASIBLE:
            return None, "DAQP: infeasible", True
        return None, f"DAQP failed (exit flag {flag})", None

    def _solve_qpsolvers(
        self, step: Step, P: np.ndarray, f: np.ndarray
    ) -> tuple[np.ndarray | None, str, bool | None]:
        """Any backend through ``qpsolvers.solve_problem``."""
        problem = qpsolvers.Problem(P, f, None, None, step.A, step.target, step.lower, step.upper)
        try:
            with warnings.catch_warnings():  # the status says it; keep the control loop quiet
                warnings.simplefilter("ignore")
                result = qpsolvers.solve_problem(problem, solver=self.backend, **self.settings)
        except Exception as exc:  # every backend has its own error types
            return None, f"backend raised {type(exc).__name__}: {exc}", None
        if not result.found or result.x is None:
            return None, "backend found no solution", None
        return np.asarray(result.x, dtype=float), "", False

    # -- checks ----------------------------------------------------------------------
    def _enforce(self, step: Step, x: np.ndarray, tol: float) -> tuple[np.ndarray | None, str]:
        """Clip x to the bounds and restore A x = b on the free joints; (x, note) or (None, why).

        The correction is the minimum-norm δ with A_F δ = b − A x on the joints F strictly
        inside their bounds (a least-squares step), clipped and repeated at most
        ``_CORRECTION_ROUNDS`` times; it runs only if the residual exceeds 1e-3 · tol.
        """
        if x.shape != (self.robot.nv,) or not np.isfinite(x).all():
            return None, "backend returned a non-finite or misshapen result"
        clipped = np.minimum(np.maximum(x, step.lower), step.upper)
        excess = max(map(abs, (clipped - x).tolist()))  # (a few numbers: no NumPy reduction)
        x = clipped
        residual = step.target - step.A @ x
        raw = worst = max(map(abs, residual.tolist()))
        for _ in range(_CORRECTION_ROUNDS):
            if worst <= 1e-3 * tol:
                break
            free = (x > step.lower) & (x < step.upper)
            if not np.any(free):
                break
            x[free] += np.linalg.lstsq(step.A[:, free], residual, rcond=None)[0]
            x = np.minimum(np.maximum(x, step.lower), step.upper)
            residual = step.target - step.A @ x
            worst = float(np.abs(residual).max())
        if worst > tol:
            return None, (
                f"backend result off (bound excess {excess:.3g}, equality residual {raw:.3g}; "
                f"{worst:.3g} left after correction)"
            )
        note = ""
        if max(excess, raw) > 1e-3 * tol:  # more than round-off
            note = (
                f"corrected the backend's result (bound excess {excess:.3g}, "
                f"equality residual {raw:.3g})"
            )
        return x, note

    def _feasible(self, step: Step) -> bool:
        """Whether A θ̇ = b and the bounds can hold together: an LP (HiGHS, tolerance
        1e-10), independent of the QP backend. Undecided counts as feasible (FAILED)."""
        result = linprog(
            np.zeros(self.robot.nv),
            A_eq=step.A,
            b_eq=step.target,
            bounds=np.column_stack([step.lower, step.upper]),
            method="highs",
            options={"primal_feasibility_tolerance": 1e-10},
        )
        return result.status != 2  # 2: infeasible

    def _fallback(
        self, step: Step, P: np.ndarray, f: np.ndarray, tol: float
    ) -> tuple[np.ndarray | None, str]:
        """A feasible problem the backend did not solve: joints with a zero-width bound
        (the flipper at α = 0) substituted out, then the other exact backends in turn."""
        fixed = step.upper - step.lower <= 1e-15 * np.maximum(1.0, np.abs(step.upper))
        free = ~fixed
        x_fixed = step.lower[fixed]
        reduced = qpsolvers.Problem(
            P[np.ix_(free, free)],
            f[free] + P[np.ix_(free, fixed)] @ x_fixed,
            None,
            None,
            step.A[:, free],
            step.target - step.A[:, fixed] @ x_fixed,
            step.lower[free],
            step.upper[free],
        )
        exact = [b for b in available_backends() if is_exact(b)]
        for backend in [b for b in exact if b != self.backend] + [self.backend]:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    result = qpsolvers.solve_problem(
                        reduced, solver=backend, **backend_settings(backend)
                    )
            except Exception:  # every backend has its own error types
                continue
            if not result.found or result.x is None:
                continue
            x = np.empty(self.robot.nv)
            x[fixed], x[free] = x_fixed, result.x
            x, note = self._enforce(step, x, tol)
            if x is not None:
                return x, f"solved by {backend} with {int(fixed.sum())} fixed joint(s) substituted"
        return None, "no exact backend solved the (feasible) problem"

    def __repr__(self) -> str:
        return (
            f"QPSolver(backend={self.backend!r}, direct={self.direct}, "
            f"constraint={self.constraint!r})"
        )
