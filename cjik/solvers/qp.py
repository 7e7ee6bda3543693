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
  (q_min − q)/dt ≤ θ̇ ≤ (q_max − q)/dt; given the previous step's speeds θ̇⁻
  (``solve(..., previous=θ̇⁻)``), also the acceleration limits |θ̇ − θ̇⁻| ≤ a_max T (the
  speed and the range winning where they conflict): simple bounds all, in the same QP.
- λ (``damping``, default 1e-10) only regularises: with 8 joints and r = 2 the
  equality leaves 6 DOF for the 6 task rows, so where J_r is regular and no bound is
  active the QP's θ̇ is the constrained-Jacobian law's (eq. 18, 20), up to a relative
  λ/σ_min(J_r)² (4e-7 at most over cond(J_r) < 100).
- **Redundancy** (self-motions): where null(A) has more dimensions than the task has rows
  (the 10-DOF platform with r = 2: 8 > 6), the task and the constraint leave motions N
  (J_e N = 0, A N = 0) that only λ = 1e-10 would decide: a reduced Hessian of condition
  about 1e10, several active sets passing a float64 KKT test, answers that differ between
  machines and jump between steps. The rule for them: ½μ‖Nᵀ(θ̇ − θ̇_0)‖² with
  μ = ``self_motion_weight`` (1e-6) · max(W) · σ_max(J_r)², θ̇_0 the secondary objective's
  speed or zero — the least-norm self-motion (or the one closest to the secondary
  objective). N is continuous wherever J_r keeps its rank (:func:`cjik.linalg.constrained_svd`);
  with no bound active the term is zero at the optimum (the minimum-norm solution, which
  the compiled kernel computes in closed form), with a bound active it trades at most a
  relative μ/σ_min(J_r)² of tracking and makes the problem's condition about 1/μ.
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
least-squares problem; always feasible: the bounds are never empty), then solves the
tracking QP with the equality moved to that reachable target; status CORRECTION_LIMITED.
(With acceleration bounds that happens where the arm moves faster than a_max lets it turn
to follow the opening.) The statuses follow the rule of :mod:`cjik.solvers.base`; zero is
inside the bounds except where acceleration bounds keep a joint from stopping in one step.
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
from cjik.limits import ACTIVE_TOL
from cjik.linalg import constrained_svd
from cjik.model.robot import Robot
from cjik.optional import require
from cjik.solvers import kernel
from cjik.solvers.backends import DEFAULT_BACKEND, backend_settings, check_backend
from cjik.solvers.base import BOUND_TOL, Attempt, Solver, Status, Step, _max_abs
from cjik.validation import as_positive, as_vector, read_only

SINGULAR_RTOL = 1e-9  #: A is singular when σ_min(A) < SINGULAR_RTOL · max(1, σ_max(A))
_CORRECTION_ROUNDS = 3
LEAST_SQUARES_REGULARISATION = 1e-10  #: ε of the bounded least squares, relative to ‖A‖²
#: a multiplier within this many round-offs of zero is a tie (:func:`polish`)
MULTIPLIER_ROUNDOFF = 1e3 * float(np.finfo(float).eps)

# DAQP exit flags (https://darnstrom.github.io/daqp/parameters)
_DAQP_INFEASIBLE = -1
_DAQP_EQUALITY = 5  # sense flag of an equality row
_DAQP_SETTINGS = frozenset(daqp.Model().settings)


def least_squares(
    step: Step,
    sqrt_w: np.ndarray,
    damping: float,
    secondary_weight: float,
    self_motions: np.ndarray | None = None,
    self_motion_weight: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    r"""(K, h) with the QP's cost ½‖Kθ̇ − h‖² = ½‖Mθ̇ − g‖² + ½λ‖θ̇‖² + ½μ‖Nᵀ(θ̇ − θ̇_0)‖²
    + ½w_s‖θ̇ − θ̇_0‖².

    M = [S W^{1/2} J_e; A], g = [S W^{1/2} ū; b] (ρ = 1; S the task selection, I for the
    full task); N (n × d) the self-motions (``self_motions``,
    :func:`cjik.linalg.constrained_svd`), μ = ``self_motion_weight``; θ̇_0 the secondary
    objective's speed (zero without one), w_s = ``secondary_weight`` (only with one).
    """
    J, u = sqrt_w[:, None] * step.J_e, sqrt_w * step.twist
    if step.S is not None:  # a reduced task: ½‖S W^{1/2}(J_e θ̇ − ū)‖²
        J, u = step.S @ J, step.S @ u
    n = step.J_e.shape[1]
    rows, rhs = [J, step.A], [u, step.target]
    if damping:
        rows.append(np.sqrt(damping) * np.eye(n))
        rhs.append(np.zeros(n))
    if step.qdot0 is not None:
        rows.append(np.sqrt(secondary_weight) * np.eye(n))
        rhs.append(np.sqrt(secondary_weight) * step.qdot0)
    if self_motions is not None and self_motions.shape[1] and self_motion_weight:
        Nt = np.sqrt(self_motion_weight) * self_motions.T
        rows.append(Nt)
        rhs.append(Nt @ step.qdot0 if step.qdot0 is not None else np.zeros(Nt.shape[0]))
    return np.vstack(rows), np.concatenate(rhs)


def _normal(K: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, f) = (KᵀK, −Kᵀh) of the cost ½‖Kθ̇ − h‖² (KᵀK exactly symmetric: syrk)."""
    return K.T @ K, -(h @ K)


def _active_set(
    x: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scale, on the lower bound, on the upper bound) of x: within ACTIVE_TOL · max(1, |bound|)."""
    scale = np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
    at_lo = x <= lo + ACTIVE_TOL * scale
    return scale, at_lo, (x >= hi - ACTIVE_TOL * scale) & ~at_lo


def _inside(
    out: np.ndarray, lo: np.ndarray, hi: np.ndarray, scale: np.ndarray
) -> np.ndarray | None:
    """``out`` clipped to its bounds if it is inside them to round-off (BOUND_TOL), else None."""
    slack = BOUND_TOL * scale
    if np.any(out > hi + slack) or np.any(out < lo - slack):
        return None
    return np.minimum(np.maximum(out, lo), hi)


def _held(
    z: np.ndarray,
    tie: float,
    lo: np.ndarray,
    hi: np.ndarray,
    at_lo: np.ndarray,
    at_hi: np.ndarray,
) -> bool:
    """Every speed fixed on a bound is held there by its multiplier z (the right sign, or
    within the round-off ``tie`` of zero); a pinned speed (lo = hi) holds either way."""
    pinned = lo == hi
    return not (np.any((z < -tie) & at_lo & ~pinned) or np.any((z > tie) & at_hi & ~pinned))


def polish(step: Step, x: np.ndarray, K: np.ndarray, h: np.ndarray) -> np.ndarray | None:
    r"""The exact optimum on x's active set, or None where that set is not the optimum's.

    The speeds within ``ACTIVE_TOL`` of a bound are fixed there; on the free ones F the
    equality-constrained least squares min ½‖K_F θ̇_F − h'‖² s.t. A_F θ̇_F = b' is solved by
    the null-space method on SVDs (θ̇_F = A_F^† b' + Z y, y = (K_F Z)^† (h' − K_F A_F^† b')):
    its error is about ε·cond(K_F Z), not the ε·cond² of a backend's normal equations, and
    it depends on the active set alone, not on how the backend reached it. Accepted if the
    free speeds are inside their bounds (to round-off, then clipped) and every fixed one is
    held by its bound: a multiplier z = Kᵀ(Kθ̇ − h) + Aᵀν of the right sign, or within the
    round-off it carries (``MULTIPLIER_ROUNDOFF`` (1 + ‖A‖/σ_min(A_F)) ‖K‖(‖K‖‖θ̇‖ + ‖h‖))
    of zero — a tie, whose speed is the same either way.
    """
    lo, hi, A, b = step.lower, step.upper, step.A, step.target
    scale, at_lo, at_hi = _active_set(x, lo, hi)
    fixed = at_lo | at_hi
    free = ~fixed
    r = b.size
    if int(free.sum()) < r:
        return None
    out = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
    AF, KF = A[:, free], K[:, free]
    U, s, Vt = np.linalg.svd(AF)
    if s.size < r or s[-1] <= SINGULAR_RTOL * max(1.0, float(s[0])):
        return None
    xp = Vt[:r].T @ ((U.T @ (b - A @ out)) / s)
    Z = Vt[r:].T
    y = np.linalg.lstsq(KF @ Z, h - K @ out - KF @ xp, rcond=None)[0]
    out[free] = xp + Z @ y
    out = _inside(out, lo, hi, scale)
    if out is None:
        return None
    g = (K @ out - h) @ K
    nu = -np.linalg.lstsq(AF.T, g[free], rcond=None)[0]
    z = g + nu @ A
    norm_k = float(np.linalg.norm(K))
    tie = (
        MULTIPLIER_ROUNDOFF
        * (1.0 + float(np.linalg.norm(A)) / float(s[-1]))
        * norm_k
        * (norm_k * float(np.linalg.norm(out)) + float(np.linalg.norm(h)))
    )
    return out if _held(z, tie, lo, hi, at_lo, at_hi) else None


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

    Always feasible (the bounds are never empty); ε = ``LEAST_SQUARES_REGULARISATION`` ·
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


def polish_least_squares(step: Step, x: np.ndarray) -> np.ndarray | None:
    r"""The exact bounded least squares of the equality on x's active set (the compiled
    kernel's own solve of it), or None where that set is not the optimum's.

    The speeds within ``ACTIVE_TOL`` of a bound are fixed there; on the free ones F,
    x_F = A_Fᵀ(A_F A_Fᵀ + εI)⁻¹ b' (b' = b − A x_fixed, ε as :func:`bounded_least_squares`).
    Accepted if the free speeds are inside their bounds (to round-off, then clipped) and the
    gradient z = Aᵀ(Ax − b) + εx holds every fixed one against its bound (or is within its
    round-off ``MULTIPLIER_ROUNDOFF`` ‖A‖(‖A‖‖x‖ + ‖b‖) of zero).
    """
    lo, hi, A, b = step.lower, step.upper, step.A, step.target
    scale, at_lo, at_hi = _active_set(x, lo, hi)
    free = ~(at_lo | at_hi)
    out = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
    eps = LEAST_SQUARES_REGULARISATION * max(1.0, float(np.sum(A * A)))
    AF = A[:, free]
    G = AF @ AF.T + eps * np.eye(A.shape[0])
    try:
        out[free] = AF.T @ np.linalg.solve(G, b - A @ out)
    except np.linalg.LinAlgError:
        return None
    out = _inside(out, lo, hi, scale)
    if out is None:
        return None
    z = (A @ out - b) @ A + eps * out
    norm_a = float(np.linalg.norm(A))
    tie = (
        MULTIPLIER_ROUNDOFF
        * norm_a
        * (norm_a * float(np.linalg.norm(out)) + float(np.linalg.norm(b)))
    )
    return out if _held(z, tie, lo, hi, at_lo, at_hi) else None


def polish_min_norm(step: Step, x: np.ndarray) -> np.ndarray | None:
    r"""The least-norm speed holding A θ̇ = b on x's active set, or None where that set is not
    the optimum's of min ½‖θ̇‖² s.t. A θ̇ = b and the bounds.

    The speeds within ``ACTIVE_TOL`` of a bound are fixed there; the free ones are
    x_F = A_F^† (b − A x_fixed) (an SVD). Accepted if they are inside their bounds (to
    round-off, then clipped) and the gradient z = x + Aᵀν (ν from the free rows) holds
    every fixed one against its bound, or is within its round-off ``MULTIPLIER_ROUNDOFF``
    (1 + ‖A‖/σ_min(A_F)) ‖x‖ of zero.
    """
    lo, hi, A, b = step.lower, step.upper, step.A, step.target
    scale, at_lo, at_hi = _active_set(x, lo, hi)
    free = ~(at_lo | at_hi)
    r = b.size
    if int(free.sum()) < r:
        return None
    out = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
    AF = A[:, free]
    U, s, Vt = np.linalg.svd(AF)
    if s.size < r or s[-1] <= SINGULAR_RTOL * max(1.0, float(s[0])):
        return None
    out[free] = Vt[:r].T @ ((U.T @ (b - A @ out)) / s)
    out = _inside(out, lo, hi, scale)
    if out is None:
        return None
    nu = -np.linalg.lstsq(AF.T, out[free], rcond=None)[0]
    z = out + nu @ A
    tie = (
        MULTIPLIER_ROUNDOFF
        * (1.0 + float(np.linalg.norm(A)) / float(s[-1]))
        * float(np.linalg.norm(out))
    )
    return out if _held(z, tie, lo, hi, at_lo, at_hi) else None


def reachable(step: Step, tol: float) -> tuple[np.ndarray, bool] | None:
    r"""The slowest speeds inside the bounds that hold A θ̇ = b, or, where none does, come
    closest to it; and whether the equality is relaxed (missed by more than ``tol``). None
    if DAQP fails.

    First the target the bounds reach: the bounded least squares of the equality
    (:func:`bounded_least_squares`, made exact on its active set by
    :func:`polish_least_squares`, the equality restored on the free joints where it can
    hold: :func:`enforce`), t = A θ̇_ls (b itself where it is reachable). Then

    .. math::  \min \tfrac12\|\dot\theta\|^2 \ \text{s.t.}\ A\dot\theta = t,\quad
               \underline{\dot\theta} \le \dot\theta \le \overline{\dot\theta}

    by DAQP, made exact on its active set (:func:`polish_min_norm`): without bounds A^† t.
    (The bounded least squares alone decides the speeds along null(A) by its regularisation
    ε only — a problem of condition about ‖A‖²/ε — so they are not repeatable to round-off;
    this problem's condition is 1.)
    """
    x = bounded_least_squares(step, backend_settings(DEFAULT_BACKEND))
    if x is None:
        return None
    x = np.minimum(np.maximum(x, step.lower), step.upper)
    exact = polish_least_squares(step, x)
    if exact is not None:
        x = exact
    kept, _ = enforce(step, x.copy(), tol)
    if kept is not None:
        x = kept
    relaxed = _max_abs(step.A @ x - step.target) > tol
    moved = replace(step, target=step.A @ x) if relaxed else step
    n, r = step.lower.size, step.target.size
    sense = np.zeros(n + r, dtype=np.intc)
    sense[n:] = _DAQP_EQUALITY
    try:
        y, _, flag, _ = daqp.solve(
            np.eye(n), np.zeros(n), np.ascontiguousarray(moved.A),
            np.concatenate([moved.upper, moved.target]),
            np.concatenate([moved.lower, moved.target]), sense,
            **backend_settings(DEFAULT_BACKEND),
        )  # fmt: skip
    except Exception:  # DAQP raises plain Python errors on bad data
        flag = 0
    if flag > 0:
        y = np.minimum(np.maximum(np.array(y, dtype=float), moved.lower), moved.upper)
        exact = polish_min_norm(moved, y)
        y = y if exact is None else exact
        kept, _ = enforce(moved, y.copy(), tol)
        if kept is not None:
            x = kept
    return x, relaxed


def _polished(
    step: Step,
    x: np.ndarray | None,
    note: str,
    ls: tuple[np.ndarray, np.ndarray],
    tol: float,
) -> tuple[np.ndarray | None, str]:
    """:func:`polish` of an enforced x where it is verified and meets the equality (else x)."""
    if x is None:
        return x, note
    exact = polish(step, x, *ls)
    if exact is not None and _max_abs(step.A @ exact - step.target) <= tol:
        return exact, note
    return x, note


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
        self_motion_weight: μ of the self-motions' rule, relative to max(W) σ_max(J_r)²
            (module docstring: "Redundancy"); > 0.
        direct: call DAQP directly (no qpsolvers conversion) when the backend is
            ``"daqp"``: the same θ̇, and the backend call takes about 16 µs instead of
            43 µs on the shipped robot. Every solve starts cold, so the same step gives the
            same θ̇ whatever came before.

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
        self_motion_weight: float = 1e-6,
        **options: object,
    ) -> None:
        super().__init__(robot, constraint, **options)  # type: ignore[arg-type]
        self.secondary_weight = as_positive(secondary_weight, "secondary_weight")
        self.self_motion_weight = as_positive(self_motion_weight, "self_motion_weight")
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
        if not self.direct:  # any other backend goes through qpsolvers ([backends] extra)
            self._qpsolvers = require("qpsolvers", "backends", f"QP backend {self.backend!r}")
        self._check_settings()
        if self.fast and self.direct:
            kernel.attach(self, qp=True)

    # -- setup -----------------------------------------------------------------------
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
        sj, s, rank, self_motions = constrained_svd(step.J_task, step.A, SINGULAR_RTOL)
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
        K, h = self.least_squares(step, self_motions, float(sj[0]) if sj.size else 0.0)
        P, f = _normal(K, h)
        t1 = time.perf_counter()
        tol = self.constraint_tol * max(1.0, float(np.linalg.norm(step.twist)))
        ls = (K, h)
        x, why = self._solve_checked(step, P, f, tol, ls)
        relaxed = False
        if x is None:
            # the equality and the bounds cannot hold together (or the backend failed):
            # the smallest residual the bounds allow, then tracking at that target
            x, why, relaxed = self._best_reachable(step, P, f, tol, why, ls)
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

    def least_squares(
        self, step: Step, self_motions: np.ndarray | None = None, sigma_max: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(K, h) of this solver's QP at a step (:func:`least_squares`); the self-motions'
        weight is μ = ``self_motion_weight`` · max(W) · σ_max(J_r)² (relative to the task's
        curvature)."""
        mu = self.self_motion_weight * float(np.max(self.weights)) * max(sigma_max**2, 1e-12)
        return least_squares(
            step, self._sqrt_w, self.damping, self.secondary_weight, self_motions, mu
        )

    def objective(
        self, step: Step, self_motions: np.ndarray | None = None, sigma_max: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(P, f) of this solver's QP at a step: P = KᵀK, f = −Kᵀh of :meth:`least_squares`."""
        return _normal(*self.least_squares(step, self_motions, sigma_max))

    def _solve_checked(
        self,
        step: Step,
        P: np.ndarray,
        f: np.ndarray,
        tol: float,
        ls: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray | None, str]:
        """The backend's θ̇ for (P, f, step), checked by :func:`enforce` and made exact on its
        active set by :func:`polish` (``ls``: the cost's (K, h)); (None, why) if none."""
        solve = self._solve_daqp if self.direct else self._solve_qpsolvers
        x, why = solve(step, P, f)
        if x is None:
            return None, why
        return _polished(step, *enforce(step, x, tol), ls, tol)

    def _best_reachable(
        self,
        step: Step,
        P: np.ndarray,
        f: np.ndarray,
        tol: float,
        why: str,
        ls: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray | None, str, bool]:
        """(θ̇, note, relaxed) when the backend found nothing: the bounded least squares of
        the equality (:func:`bounded_least_squares`) gives the target the bounds can reach
        (relaxed when that is not b itself); the QP is solved with the equality moved there,
        by the backend and, if it fails, by DAQP at cjik's settings; failing both, the
        least-squares θ̇ itself (no tracking)."""
        x_ls = bounded_least_squares(step, backend_settings(DEFAULT_BACKEND))
        if x_ls is None:
            return None, f"{why}; the bounded least squares failed too", False
        # (DAQP meets bounds to its primal tolerance: the round-off beyond them is clipped)
        x_ls = np.minimum(np.maximum(x_ls, step.lower), step.upper)
        # its regularisation leaves a little residual: restoring the equality on the joints
        # off their bounds tells a feasible problem from one the bounds really cut
        exact, _ = enforce(step, x_ls.copy(), tol)
        if exact is not None:
            x_ls = exact
        reached = step.A @ x_ls
        relaxed = float(np.max(np.abs(reached - step.target))) > tol
        moved = replace(step, target=reached) if relaxed else step
        x, _ = self._solve_checked(moved, P, f, tol, ls)
        if x is not None:
            return (
                x,
                "" if relaxed else f"{why}; solved again after a bounded least squares",
                relaxed,
            )
        x, _ = self._rescue(moved, P, f, tol, ls)
        if x is not None:
            return x, f"{why}; solved by daqp at cjik's settings", relaxed
        return x_ls, f"{why}; no backend solved the tracking QP: tracking dropped", relaxed

    def _rescue(
        self,
        step: Step,
        P: np.ndarray,
        f: np.ndarray,
        tol: float,
        ls: tuple[np.ndarray, np.ndarray],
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
        return _polished(step, *enforce(step, np.array(x, dtype=float), tol), ls, tol)

    def _solve_daqp(
        self, step: Step, P: np.ndarray, f: np.ndarray
    ) -> tuple[np.ndarray | None, str]:
        """DAQP directly: simple bounds first, then the r equality rows (sense 5, both
        bounds b: qpsolvers 4.13 leaves their lower bound at −1e30, with which DAQP 0.11
        called some feasible ill-conditioned problems infeasible).

        Cold every time (no workspace kept): an answer must not depend on the steps before
        it, and a warm start from another active set can end on another of several sets
        that pass DAQP's tolerances where the problem is nearly degenerate.
        """
        n, r = step.lower.size, step.target.size
        sense = np.zeros(n + r, dtype=np.intc)
        sense[n:] = _DAQP_EQUALITY
        bupper = np.concatenate([step.upper, step.target])
        blower = np.concatenate([step.lower, step.target])
        try:
            x, _, flag, _ = daqp.solve(
                P, f, np.ascontiguousarray(step.A), bupper, blower, sense, **self.settings
            )
        except Exception as exc:  # DAQP raises plain Python errors on bad data
            return None, f"DAQP raised {type(exc).__name__}: {exc}"
        if flag > 0:
            return np.array(x, dtype=float), ""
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
