r"""The insertion constraint as a hard equality in a QP with speed and position bounds.

The analytic law ignores limits, and saturating its output after the fact breaks the
constraint; the QP keeps the constraint as a hard equality and trades tracking instead:

.. math::
    \min_{\dot\theta}\ \tfrac12 \|W^{1/2}(J_e\dot\theta - \bar u)\|^2
        + \tfrac12 \lambda \|\dot\theta\|^2
        + \tfrac12 \rho \|A\dot\theta - b\|^2

    \text{s.t.}\quad A\dot\theta = b = -k\,c(q)
        \qquad \underline{\dot\theta} \le \dot\theta \le \overline{\dot\theta}

- J_e: world-aligned end-effector Jacobian (6×nv); ū: the commanded twist
  [v; ω] (eq. 21-22); W = diag(weights) per task axis.
- A = H Ad_{g_ra} J_0a^B (r×nv), the constraint Jacobian (eq. 11); b = −k c the
  drift feedback target, k = ``drift_gain``. In the discrete-time form (default,
  :mod:`cjik.solvers.base`) the equality is instead the linearisation of
  c(q + θ̇T) = (1 − min(kT, 1)) c(q) at the predicted q⁺, in the same QP as the bounds,
  iterated (sequential QP).
- The bounds are :func:`cjik.limits.step_bounds`: joint speed limits, the height change
  the flippers can make at 45 °/s over the step, and the joint ranges over the step,
  (q_min − q)/dt ≤ θ̇ ≤ (q_max − q)/dt.
- λ (``damping``, default 1e-10) only regularises: with 8 joints and r = 2 the
  equality leaves 6 DOF for the 6 task rows, so where J_r is regular and no bound is
  active the QP's θ̇ is the constrained-Jacobian law's (eq. 18, 20), up to a relative
  λ/σ_min(J_r)² (4e-7 at most over cond(J_r) < 100).
- The ρ term (ρ = 1) is zero wherever the equality holds, so it leaves the
  solution unchanged; it makes the Hessian J_eᵀWJ_e + ρAᵀA + λI positive definite
  wherever [J_e; A] has full column rank (so λ = 0 is allowed), which the dual
  active-set backends (DAQP, quadprog) need.

Every backend's result is checked (QP tolerances leak into the constraint): it is
clipped to the bounds, then the equality is restored on the joints not on a bound with
a minimum-norm least-squares step if its residual exceeds 1e-3 × the acceptance
tolerance, and it is accepted only if |Aθ̇ − b| ≤ ``constraint_tol`` · max(1, |ū|). So the
returned speeds never leave the bounds.

When the equality cannot hold inside the bounds (the drift correction asks for more than
the joints can give in one step), the QP does the best the bounds allow, in priority
order: DAQP first finds the smallest residual |Aθ̇ − b| inside the bounds (a bounded
least-squares problem; θ̇ = 0 is always feasible), then solves the tracking QP with the
equality moved to that reachable target; status CORRECTION_LIMITED. The statuses follow
the rule of :mod:`cjik.solvers.base`; zero is always inside the bounds.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from dataclasses import replace

import daqp
import numpy as np
import numpy.typing as npt

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.linalg import constrained_singular_values
from cjik.model.robot import Robot
from cjik.optional import require
from cjik.solvers import kernel
from cjik.solvers.backends import DEFAULT_BACKEND, backend_settings, check_backend
from cjik.solvers.base import Attempt, Solver, Status, Step
from cjik.validation import as_positive, as_vector, read_only

SINGULAR_RTOL = 1e-9  #: A is singular when σ_min(A) < SINGULAR_RTOL · max(1, σ_max(A))
_CORRECTION_ROUNDS = 3
LEAST_SQUARES_REGULARISATION = 1e-10  #: ε of the bounded least squares, relative to ‖A‖²

# DAQP exit flags (https://darnstrom.github.io/daqp/parameters)
_DAQP_INFEASIBLE = -1
_DAQP_EQUALITY = 5  # sense flag of an equality row
_DAQP_SETTINGS = frozenset(daqp.Model().settings)


def objective(
    step: Step, sqrt_w: np.ndarray, damping: float, secondary_weight: float
) -> tuple[np.ndarray, np.ndarray]:
    r"""(P, f) of ½ θ̇ᵀPθ̇ + fᵀθ̇ = ½‖Mθ̇ − g‖² + ½λ‖θ̇‖² + const.

    M = [S W^{1/2} J_e; A], g = [S W^{1/2} ū; b] (ρ = 1; S the task selection, I for the
    full task): P = MᵀM + λI, f = −Mᵀg; a secondary objective θ̇_0 adds ½ w_s‖θ̇ − θ̇_0‖²
    (w_s = ``secondary_weight``).
    """
    J, u = sqrt_w[:, None] * step.J_e, sqrt_w * step.twist
    if step.S is not None:  # a reduced task: ½‖S W^{1/2}(J_e θ̇ − ū)‖²
        J, u = step.S @ J, step.S @ u
    M = np.vstack([J, step.A])
    g = np.concatenate([u, step.target])
    P = M.T @ M  # exactly symmetric (numpy uses syrk for XᵀX)
    f = -(g @ M)
    P.flat[:: P.shape[0] + 1] += damping
    if step.qdot0 is not None:  # secondary objective: + ½ w_s ‖θ̇ − θ̇_0‖²
        P.flat[:: P.shape[0] + 1] += secondary_weight
        f = f - secondary_weight * step.qdot0
    return P, f


def enforce(step: Step, x: np.ndarray, tol: float) -> tuple[np.ndarray | None, str]:
    """Clip x to the bounds and restore A x = b on the free joints; (x, note) or (None, why).

    The correction is the minimum-norm δ with A_F δ = b − A x on the joints F strictly
    inside their bounds (a least-squares step), clipped and repeated at most
    ``_CORRECTION_ROUNDS`` times; it runs only if the residual exceeds 1e-3 · tol.
    """
    if x.shape != step.lower.shape or not np.isfinite(x).all():
        return None, "backend returned a non-finite or misshapen result"
    clipped = np.minimum(np.maximum(x, step.lower), step.upper)
    excess = max(map(abs, (clipped - x).tolist()))  # (a few numbers: no NumPy reduction)
    x = clipped
    residual = step.target - step.A @ x
    raw = worst = max(map(abs, residual.tolist())) if residual.size else 0.0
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


def bounded_least_squares(step: Step, settings: Mapping[str, object]) -> np.ndarray | None:
    r"""θ̇ minimising ½‖Aθ̇ − b‖² + ½ε‖θ̇‖² inside the step's bounds (DAQP, bounds only).

    Always feasible (θ̇ = 0 is inside the bounds); ε = ``LEAST_SQUARES_REGULARISATION`` ·
    max(1, ‖A‖²) makes the Hessian positive definite and picks the smallest θ̇ among equal
    residuals. None if DAQP fails.
    """
    A, b = step.A, step.target
    P = A.T @ A
    P.flat[:: P.shape[0] + 1] += LEAST_SQUARES_REGULARISATION * max(1.0, float(np.sum(A * A)))
    n = step.lower.size
    try:
        x, _, flag, _ = daqp.solve(
            P, -(b @ A), np.zeros((0, n)), step.upper, step.lower, np.zeros(n, dtype=np.intc),
            **dict(settings),
        )  # fmt: skip
    except Exception:  # DAQP raises plain Python errors on bad data
        return None
    return np.array(x, dtype=float) if flag > 0 else None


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

    The Solution's ``rank`` and ``sigma_min`` are those of J_r = S J_e N_A (N_A an
    orthonormal basis of null(A): the same singular values as the analytic law's J_r),
    ``constraint_rank`` and ``constraint_sigma_min`` those of A; ``active_bounds`` names
    the joints on a bound; ``timings`` has "kinematics", "build" (rank check, objective),
    "backend" (the backend calls) and "solve".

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
        w = np.ones(6) if weights is None else as_vector(weights, 6, "weights")
        if np.any(w <= 0.0):
            raise InvalidInputError(f"weights must be > 0, got {w.tolist()}")
        self.weights = read_only(w)
        self.damping = as_positive(damping, "damping", allow_zero=True)
        if settings is not None and not isinstance(settings, Mapping):
            raise InvalidInputError(f"settings must be a mapping, got {type(settings).__name__}")
        self.settings = {**backend_settings(self.backend), **dict(settings or {})}
        self.direct = bool(direct) and self.backend == "daqp"
        self._sqrt_w = np.sqrt(self.weights)
        self._daqp: daqp.Model | None = None  # the warm-started workspace of the direct path
        if not self.direct:  # any other backend goes through qpsolvers ([backends] extra)
            self._qpsolvers = require("qpsolvers", "backends", f"QP backend {self.backend!r}")
        self._check_settings()
        if self.fast and self.direct:
            kernel.attach(self, qp=True)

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
        qpsolvers = self._qpsolvers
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
    def _solve(self, step: Step) -> Attempt:
        t0 = time.perf_counter()
        r = self.constraint.r
        # J_r on an orthonormal basis of null(A): the analytic law's singular values
        sj, s, rank = constrained_singular_values(step.J_task, step.A, SINGULAR_RTOL)
        fields: dict[str, object] = {"constraint_rank": rank, "constraint_sigma_min": float(s[-1])}
        if rank < r:
            return self._zero(
                Status.SINGULAR,
                f"constraint Jacobian A is singular (σ_min = {s[-1]:.3g}, rank {rank} < "
                f"r = {r}): the insertion point cannot be held",
                **fields,
            )
        fields["rank"] = int(np.sum(sj > 1e-12 * max(float(sj[0]), 1e-300))) if sj.size else 0
        fields["sigma_min"] = float(sj[-1]) if sj.size else 0.0
        P, f = self.objective(step)
        t1 = time.perf_counter()
        tol = self.constraint_tol * max(1.0, float(np.linalg.norm(step.twist)))
        x, why = self._solve_checked(step, P, f, tol)
        relaxed = False
        if x is None:
            # the equality and the bounds cannot hold together (or the backend failed):
            # the smallest residual the bounds allow, then tracking at that target
            x, why, relaxed = self._best_reachable(step, P, f, tol, why)
        t2 = time.perf_counter()
        timings = {"build": t1 - t0, "backend": t2 - t1}
        if x is None:
            attempt = self._zero(Status.FAILED, f"{why} ({self.backend}): zero output", **fields)
            attempt.timings = timings
            return attempt
        attempt = Attempt(x, relaxed=relaxed, timings=timings, **fields)  # type: ignore[arg-type]
        if fields["sigma_min"] < self.singular_threshold:  # type: ignore[operator]
            attempt.note(Status.SINGULAR, f"J_r near singular (σ_min = {fields['sigma_min']:.3g})")
        if why:
            attempt.info.append(why)
        return attempt

    def objective(self, step: Step) -> tuple[np.ndarray, np.ndarray]:
        """(P, f) of this solver's QP at a step (:func:`objective`)."""
        return objective(step, self._sqrt_w, self.damping, self.secondary_weight)

    def _solve_checked(
        self, step: Step, P: np.ndarray, f: np.ndarray, tol: float
    ) -> tuple[np.ndarray | None, str]:
        """The backend's θ̇ for (P, f, step), checked by :func:`enforce`; (None, why) if none."""
        solve = self._solve_daqp if self.direct else self._solve_qpsolvers
        x, why = solve(step, P, f)
        if x is None:
            return None, why
        return enforce(step, x, tol)

    def _best_reachable(
        self, step: Step, P: np.ndarray, f: np.ndarray, tol: float, why: str
    ) -> tuple[np.ndarray | None, str, bool]:
        """(θ̇, note, relaxed) when the backend found nothing: the bounded least squares of
        the equality (:func:`bounded_least_squares`) gives the target the bounds can reach
        (relaxed when that is not b itself); the QP is solved with the equality moved there,
        by the backend and, if it fails, by DAQP at cjik's settings; failing both, the
        least-squares θ̇ itself (no tracking)."""
        x_ls = bounded_least_squares(step, backend_settings(DEFAULT_BACKEND))
        if x_ls is None:
            return None, f"{why}; the bounded least squares failed too", False
        # its regularisation leaves a little residual: restoring the equality on the joints
        # off their bounds tells a feasible problem from one the bounds really cut
        exact, _ = enforce(step, x_ls.copy(), tol)
        if exact is not None:
            x_ls = exact
        reached = step.A @ x_ls
        relaxed = float(np.max(np.abs(reached - step.target))) > tol
        moved = replace(step, target=reached) if relaxed else step
        self._daqp = None  # no warm start from the failed active set
        x, _ = self._solve_checked(moved, P, f, tol)
        if x is not None:
            return (
                x,
                "" if relaxed else f"{why}; solved again after a bounded least squares",
                relaxed,
            )
        x, _ = self._rescue(moved, P, f, tol)
        if x is not None:
            return x, f"{why}; solved by daqp at cjik's settings", relaxed
        return x_ls, f"{why}; no backend solved the tracking QP: tracking dropped", relaxed

    def _rescue(
        self, step: Step, P: np.ndarray, f: np.ndarray, tol: float
    ) -> tuple[np.ndarray | None, str]:
        """DAQP at cjik's settings, without warm start (a backend that failed, or was
        given settings it cannot solve with)."""
        n, r = step.lower.size, step.target.size
        sense = np.zeros(n + r, dtype=np.intc)
        sense[n:] = _DAQP_EQUALITY
        bupper = np.concatenate([step.upper, step.target])
        blower = np.concatenate([step.lower, step.target])
        try:
            x, _, flag, _ = daqp.solve(
                P, f, np.ascontiguousarray(step.A), bupper, blower, sense,
                **backend_settings(DEFAULT_BACKEND),
            )  # fmt: skip
        except Exception:  # DAQP raises plain Python errors on bad data
            return None, "DAQP raised"
        if flag <= 0:
            return None, f"DAQP failed (exit flag {flag})"
        return enforce(step, np.array(x, dtype=float), tol)

    def _solve_daqp(
        self, step: Step, P: np.ndarray, f: np.ndarray
    ) -> tuple[np.ndarray | None, str]:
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
                    return None, f"DAQP setup failed (exit flag {flag})"
                self._daqp = model
            else:
                flag = self._daqp.update(H=P, f=f, A=A, bupper=bupper, blower=blower)
                if flag < 0:
                    self._daqp = None
                    return None, f"DAQP update failed (exit flag {flag})"
            x, _, flag, _ = self._daqp.solve()
        except Exception as exc:  # DAQP raises plain Python errors on bad data
            self._daqp = None
            return None, f"DAQP raised {type(exc).__name__}: {exc}"
        if flag > 0:
            return np.array(x, dtype=float), ""
        self._daqp = None  # do not warm-start from a failed solve
        if flag == _DAQP_INFEASIBLE:
            return None, "DAQP: infeasible"
        return None, f"DAQP failed (exit flag {flag})"

    def _solve_qpsolvers(
        self, step: Step, P: np.ndarray, f: np.ndarray
    ) -> tuple[np.ndarray | None, str]:
        """Any backend through ``qpsolvers.solve_problem``."""
        qpsolvers = self._qpsolvers
        problem = qpsolvers.Problem(P, f, None, None, step.A, step.target, step.lower, step.upper)
        try:
            with warnings.catch_warnings():  # the status says it; keep the control loop quiet
                warnings.simplefilter("ignore")
                result = qpsolvers.solve_problem(problem, solver=self.backend, **self.settings)
        except Exception as exc:  # every backend has its own error types
            return None, f"backend raised {type(exc).__name__}: {exc}"
        if not result.found or result.x is None:
            return None, "backend found no solution"
        return np.asarray(result.x, dtype=float), ""

    def __repr__(self) -> str:
        return (
            f"QPSolver(backend={self.backend!r}, direct={self.direct}, "
            f"constraint={self.constraint!r})"
        )
