r"""The constrained-Jacobian law (seed paper §3), analytic, no optimiser.

Two variants of θ̇_1a (the m joints before the insertion point):

``paper`` — literally eq. 12, 17, 18, 20, with drift feedback target b = −k c:

.. math::
    \dot\theta_{1a} = J_{0a}^{B\dagger}(\Lambda^\dagger b + \Lambda^\# \bar v)        \quad (12)

    J_r = [\,J_{e1} J_{0a}^{B\dagger}\Lambda^\#,\; J_{e2}\,]                         \quad (17)

    \nu = [\bar v; \dot\theta_{bn}] = J_r^\dagger (\bar u - J_{e1} J_{0a}^{B\dagger}\Lambda^\dagger b) \quad (18, 20)

Exact only when range(Λ^#) ⊆ range(J_0a^B), i.e. J_0a^B (6×m) has rank 6 (m ≥ 6);
for m < 6 it leaks constraint motion and says so in its status (CONSTRAINT_VIOLATED).
It is the velocity-level law (``discrete=False``): its θ̇ is not parameterised by A, so
the discrete-time form, which re-solves with the linearised position-level equality,
needs the ``nullspace`` variant.

``nullspace`` — θ̇_1a in the joint-space null space N_A of A_1 = H Ad_{g_ra} J_0a^B (r×m),
exact for any split:

.. math::
    \dot\theta_{1a} = A_1^\dagger b + N_A w,\quad J_r = [\,J_{e1} N_A,\; J_{e2}\,],\quad
    [w; \dot\theta_{bn}] = J_r^\dagger(\bar u - J_{e1} A_1^\dagger b)

J_r is 6 × ((m − r) + (n − m)) for ``nullspace`` and 6 × ((6 − r) + (n − m)) for
``paper`` (the paper's "(n−r)×6" is a slip); J_r^† is a damped pseudo-inverse that is
exact where σ_min(J_r) ≥ ``singular_threshold``.

The law knows no limits. ``on_limit`` says what to do when θ̇ leaves the step's
bounds (speed, range and, given the previous speeds, acceleration: :mod:`cjik.limits`):
``"scale"`` (default of ``"cj"``: shrink the homogeneous part — the part with A θ̇ = 0 —
uniformly until every bound holds; the constraint is linear in θ̇, so it still holds, status
LIMITED; when the drift correction alone leaves a bound, all of θ̇ is scaled, A θ̇ = s b,
status CORRECTION_LIMITED), ``"report"`` (default of ``"cj-paper"``: the paper's law, θ̇
unchanged, status LIMITS_EXCEEDED), or ``"clip"`` (clip joint by joint, which breaks the
constraint; for demonstration, status CONSTRAINT_VIOLATED).

``"scale"`` blends from a speed o inside the bounds that keeps A o = b towards the law's θ̇,
θ̇_s = o + s(θ̇ − o) with the largest s ∈ [0, 1] inside the bounds (A θ̇_s = b for every s).
o is the drift part, the least-norm speed that holds the equality,

.. math::  o = A^\dagger b = \arg\min \|\dot\theta\|\ \text{s.t.}\ A\dot\theta = b

when it is inside the bounds (on the paper's task it is, but for the largest drift
corrections). If it is not and zero is inside the bounds, all of θ̇ is scaled,
θ̇_s = sθ̇ (A θ̇_s = s b: the drift is corrected more slowly, CORRECTION_LIMITED). With
acceleration bounds (a previous speed θ̇⁻ given: :mod:`cjik.limits`) zero is outside them
while the arm moves faster than a_max T can stop, and A^† b with it; o is then the same
least-norm speed taken inside the bounds,

.. math::  o = \arg\min_{\underline{\dot\theta} \le \dot\theta \le \overline{\dot\theta}}
           \|A\dot\theta - b\|^2 + \varepsilon\|\dot\theta\|^2

(the bounded least squares of the equality, :func:`cjik.solvers.qp.reachable`: the slowest
speed the bounds allow that holds A o = b, or, where none does, the closest to it: relaxed,
CORRECTION_LIMITED). It is the one step of ``"cj"`` that needs an optimiser (a bounded
least squares in r rows, DAQP; the compiled kernel solves it by its own active set), and
only with acceleration bounds: without them the law is analytic as before. Blending from the
slowest constraint-keeping speed, a step the bounds cut short decelerates (the arm does
not coast on at the previous speed), at the cost of tracking: ``"qp"`` trades it better.
"""

from __future__ import annotations

import numpy as np

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.limits import largest_feasible_scale, slowest
from cjik.linalg import damped_least_squares
from cjik.model.robot import Robot
from cjik.solvers import kernel
from cjik.solvers.base import (
    BOUND_TOL,
    Attempt,
    Solver,
    Status,
    Step,
    note_scaled,
    note_scaled_all,
)
from cjik.solvers.qp import reachable
from cjik.validation import as_positive

VARIANTS = ("nullspace", "paper")
LIMIT_MODES = ("report", "scale", "clip")


class ConstrainedJacobianSolver(Solver):
    """The paper's constrained-Jacobian law (see module docstring).

    Args:
        robot, constraint: as :class:`Solver`; further options (drift_gain,
            constraint_tol, discrete, singular_threshold, ...) go to :class:`Solver`.
        variant: ``"nullspace"`` (exact for any split) or ``"paper"`` (eq. 12 literally).
        on_limit: ``"scale"``, ``"report"`` or ``"clip"`` (module docstring); default
            ``"scale"`` for ``"nullspace"``, ``"report"`` for ``"paper"``.
        max_damping: damping λ reached at σ_min(J_r) = 0.
        discrete: default True for ``"nullspace"``; the ``"paper"`` variant is
            velocity-level only (module docstring).
    """

    def __init__(
        self,
        robot: Robot,
        constraint: InsertionConstraint,
        *,
        variant: str = "nullspace",
        on_limit: str | None = None,
        max_damping: float = 1e-2,
        discrete: bool | None = None,
        **options: object,
    ) -> None:
        if variant not in VARIANTS:
            raise InvalidInputError(f"unknown variant {variant!r}; valid: {', '.join(VARIANTS)}")
        if discrete is None:
            discrete = variant == "nullspace"
        if variant == "paper" and discrete is True:
            raise InvalidInputError(
                "the paper's variant is velocity-level only (discrete=False); the discrete-time "
                "form needs variant='nullspace' (solver 'cj')"
            )
        super().__init__(robot, constraint, discrete=discrete, **options)  # type: ignore[arg-type]
        if on_limit is None:
            on_limit = "scale" if variant == "nullspace" else "report"
        if on_limit not in LIMIT_MODES:
            raise InvalidInputError(
                f"unknown on_limit {on_limit!r}; valid: {', '.join(LIMIT_MODES)}"
            )
        self.variant = variant
        self.on_limit = on_limit
        self.guards_opening = on_limit == "scale"  # "report" leaves bounds, "clip" the constraint
        self.max_damping = as_positive(max_damping, "max_damping", allow_zero=True)
        self.name = "cj" if variant == "nullspace" else "cj-paper"
        if self.fast and variant == "nullspace" and on_limit == "scale":
            kernel.attach(self, qp=False)

    def _split_parameterisation(
        self, step: Step
    ) -> tuple[np.ndarray, np.ndarray, int, float] | str:
        """(particular θ̇_1a with A θ̇ = b, basis of θ̇_1a that keeps A θ̇ = 0, rank and
        σ_min of A), or the reason A cannot be held."""
        c = self.constraint
        ia = c.joints_before
        A1 = step.A[:, ia]
        U, s, Vt = np.linalg.svd(A1)
        rank = int(np.sum(s > 1e-9 * max(1.0, float(s[0])))) if s.size else 0
        sigma = float(s[-1]) if s.size == c.r else 0.0
        if self.variant == "nullspace":
            if rank < c.r:
                return (
                    f"constraint Jacobian A is singular (σ_min = {sigma:.3g}, rank {rank} < "
                    f"r = {c.r}): the insertion point cannot be held"
                )
            particular = Vt[: c.r].T @ ((U.T @ step.target) / s[: c.r])
            return particular, Vt[c.r :].T, rank, sigma
        _, Lambda_null, Lambda_pinv = c.lambda_matrices(step.data)
        Ja_pinv = np.linalg.pinv(c.body_jacobian(data=step.data)[:, ia])
        return Ja_pinv @ (Lambda_pinv @ step.target), Ja_pinv @ Lambda_null, rank, sigma

    @staticmethod
    def _secondary(Jr: np.ndarray, T: np.ndarray, wanted: np.ndarray) -> np.ndarray:
        """The part of ν that moves θ̇ towards the secondary objective inside null(J_r).

        ν_0 = T^† (θ̇_0 − base), projected on the null space of J_r: it changes neither
        the tracked twist (J_r ν unchanged) nor the constraint (T ν keeps A θ̇ = b).
        """
        _, s, Vt = np.linalg.svd(Jr)
        rank = int(np.sum(s > 1e-9 * max(float(s[0]), 1e-300))) if s.size else 0
        null = Vt[rank:]
        if null.shape[0] == 0:
            return np.zeros(Jr.shape[1])
        nu0 = np.linalg.lstsq(T, wanted, rcond=None)[0]
        return null.T @ (null @ nu0)

    def _solve(self, step: Step) -> Attempt:
        c = self.constraint
        ia, ib = c.joints_before, c.joints_after
        parts = self._split_parameterisation(step)
        if isinstance(parts, str):
            return self._zero(Status.SINGULAR, parts)
        particular, basis, a_rank, a_sigma = parts
        J_task = step.J_task  # S J_e: all of J_e unless a reduced task is chosen
        J1 = J_task[:, ia]
        Jr = np.hstack([J1 @ basis, J_task[:, ib]])  # eq. 17
        ls = damped_least_squares(
            Jr, step.twist_task - J1 @ particular, self.singular_threshold, self.max_damping
        )  # eq. 18
        k = basis.shape[1]
        base = np.zeros(self.robot.nv)
        base[ia] = particular
        T = np.zeros((self.robot.nv, Jr.shape[1]))  # θ̇ = base + T ν (eq. 20)
        T[np.ix_(ia, range(k))] = basis
        T[ib, k + np.arange(len(ib))] = 1.0
        nu = ls.x
        if step.qdot0 is not None:
            nu = nu + self._secondary(Jr, T, step.qdot0 - base)
        homogeneous = T @ nu

        attempt = Attempt(
            base + homogeneous,
            rank=ls.rank,
            sigma_min=ls.sigma_min,
            constraint_rank=a_rank,
            constraint_sigma_min=a_sigma,
        )
        if ls.damping > 0.0:
            attempt.note(
                Status.SINGULAR,
                f"J_r near singular (σ_min = {ls.sigma_min:.3g}): damped λ = {ls.damping:.3g}",
            )
        qdot = attempt.qdot
        if np.all(qdot <= step.upper) and np.all(qdot >= step.lower):
            return attempt
        if self.on_limit == "scale":
            # (the drift part a round-off beyond a bound that is zero, at a range end: inside)
            slack = BOUND_TOL * np.maximum(1.0, np.maximum(np.abs(step.lower), np.abs(step.upper)))
            tol = self.constraint_tol * max(1.0, float(np.linalg.norm(step.twist)))

            def inside(x: np.ndarray) -> bool:
                return not (np.any(x > step.upper + slack) or np.any(x < step.lower - slack))

            origin = base if inside(base) else None
            rest = slowest(step.lower, step.upper)
            if origin is None and np.any(rest != 0.0):
                # zero outside the (acceleration) bounds: the slowest speeds inside them that
                # hold A θ̇ = b, or come closest to it (relaxed)
                found = reachable(step, tol)
                if found is not None:
                    origin, attempt.relaxed = found
            if origin is None:
                # the drift correction alone leaves a bound: scale all of θ̇ (A θ̇ = s b
                # then: the drift is corrected more slowly; towards the slowest speeds where
                # zero is outside the bounds and no reachable speed was found)
                s = largest_feasible_scale(rest, qdot - rest, step.lower, step.upper)
                attempt.qdot, attempt.relaxed = rest + s * (qdot - rest), True
                attempt.note(Status.CORRECTION_LIMITED, note_scaled_all(s))
            else:
                direction = qdot - origin
                origin = np.clip(origin, step.lower, step.upper)
                s = largest_feasible_scale(origin, direction, step.lower, step.upper)
                attempt.qdot = origin + s * direction
                attempt.note(Status.LIMITED, note_scaled(s))
        elif self.on_limit == "clip":
            attempt.qdot = np.clip(qdot, step.lower, step.upper)
            attempt.note(Status.LIMITED, "speeds clipped joint by joint")
        # "report": θ̇ unchanged; the status rule reports LIMITS_EXCEEDED
        return attempt
