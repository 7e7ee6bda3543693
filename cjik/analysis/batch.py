r"""The constrained Jacobian for many configurations at once (workspace and feasibility maps).

With the compiled kernel (:mod:`cjik.solvers.kernel`) the whole evaluation runs in C++,
the configurations split over threads with the GIL released: per configuration the
kinematics, A = H J_r^B, A^⊤ = QR, Z = Q_2 (an orthonormal basis of null(A)), the singular
values of J_r = J_e Z (eq. 17, null-space form) and, with twists, the minimum-norm θ̇ =
Z J_r^† ū. Without it (or with ``compiled=False``), one tight loop calls Pinocchio (the
only per-configuration Python work) and everything else is stacked NumPy on (N, ·, ·)
arrays:

.. math::
    A = \Lambda J_{0a}^B,\qquad
    G = J_e J_e^\top - (J_e A^\top)(A A^\top)^{-1}(A J_e^\top) = J_r J_r^\top

(J_r = J_e Z for an orthonormal basis Z of null(A), the null-space variant of eq. 17),
so σ_i(J_r)² are the eigenvalues of G — no per-configuration SVD. With twists, the
constrained law's θ̇ (drift target b = 0, the minimum-norm solution of
[J_e; A] θ̇ = [ū; 0], which is eq. 18-20's) comes from one stacked solve.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from weakref import WeakKeyDictionary

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.model.robot import Robot
from cjik.solvers import kernel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL


@dataclass
class BatchResult:
    """J_r's conditioning (and θ̇) for N configurations.

    Attributes:
        sigma: (N, 6) singular values of J_r, descending (zeros where its rank is lower).
        condition: (N,) σ_1 / σ_6 (inf where J_r is rank-deficient).
        rank: (N,) singular values above 1e-9 σ_1.
        constraint_rank: (N,) rank of A (r where the insertion point can be held).
        qdot: (N, nv) joint speeds for the given twists (None without twists); zero
            where ``solved`` is False.
        solved: (N,) True where A has rank r and J_r rank 6 (θ̇ exact there).
    """

    sigma: np.ndarray
    condition: np.ndarray
    rank: np.ndarray
    constraint_rank: np.ndarray
    qdot: np.ndarray | None
    solved: np.ndarray


def jacobians(
    robot: Robot, constraint: InsertionConstraint, qs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(J_e (N, 6, nv) world-aligned, A (N, r, nv)) for the configurations qs (N, nv)."""
    model, data = robot.model, robot.model.createData()
    ee, fa = robot.ee_frame_id, constraint.frame_id
    update, frame_jacobian = pin.computeJointJacobians, pin.getFrameJacobian
    ees: list[np.ndarray] = []
    fas: list[np.ndarray] = []
    keep_ee, keep_fa = ees.append, fas.append
    for q in qs:  # the one Python loop: Pinocchio per configuration
        update(model, data, q)
        keep_ee(frame_jacobian(model, data, ee, _LWA))
        keep_fa(frame_jacobian(model, data, fa, _LOCAL))
    n, shape = qs.shape[0], (qs.shape[0], 6, robot.nv)
    J_e = np.concatenate(ees).reshape(shape) if n else np.zeros(shape)
    J_a = np.concatenate(fas).reshape(shape) if n else np.zeros(shape)
    return J_e, constraint.Lambda @ J_a


def _small_spd(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eigenvalues ascending (N, r), inverse (N, r, r)) of stacked SPD S; closed form for r ≤ 2."""
    r = S.shape[1]
    if r == 1:
        return S[:, 0], 1.0 / S
    if r == 2:
        a, b, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        half_trace, det = 0.5 * (a + d), a * d - b * b
        root = np.sqrt(np.maximum(half_trace * half_trace - det, 0.0))
        eig = np.stack([half_trace - root, half_trace + root], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = np.stack([np.stack([d, -b], 1), np.stack([-b, a], 1)], 1) / det[:, None, None]
        return eig, inverse
    return np.linalg.eigvalsh(S), None  # type: ignore[return-value]


_KERNELS: WeakKeyDictionary[InsertionConstraint, object] = WeakKeyDictionary()


def _compiled(
    robot: Robot, constraint: InsertionConstraint, qs: np.ndarray, u: np.ndarray | None,
    threads: int | None,
) -> BatchResult:  # fmt: skip
    """The evaluation in the compiled kernel (module docstring)."""
    k = _KERNELS.get(constraint)
    if k is None:
        k = _KERNELS[constraint] = kernel.make_kernel(robot, constraint)
    n = qs.shape[0]
    sigma = np.zeros((n, 6))
    rank = np.zeros(n, dtype=np.intc)
    constraint_rank = np.zeros(n, dtype=np.intc)
    qdot = np.zeros((n, robot.nv)) if u is not None else np.zeros((0, robot.nv))
    k.evaluate(  # type: ignore[attr-defined]
        np.ascontiguousarray(qs), np.zeros((0, 6)) if u is None else np.ascontiguousarray(u),
        u is not None, sigma, rank, constraint_rank, qdot, threads or os.cpu_count() or 1,
    )  # fmt: skip
    with np.errstate(divide="ignore", invalid="ignore"):
        condition = np.where(rank == 6, sigma[:, 0] / sigma[:, 5], np.inf)
    solved = (constraint_rank == constraint.r) & (rank == 6)
    return BatchResult(
        sigma, condition, rank.astype(int), constraint_rank.astype(int),
        qdot if u is not None else None, solved,
    )  # fmt: skip


def evaluate(
    robot: Robot,
    constraint: InsertionConstraint,
    qs: npt.ArrayLike,
    twists: npt.ArrayLike | None = None,
    *,
    compiled: bool = True,
    threads: int | None = None,
) -> BatchResult:
    """J_r's singular values, condition and rank — and θ̇ for ``twists`` (N, 6) — at qs.

    The constraint must be a material insertion point (its Λ is constant). ``compiled``
    uses the compiled kernel where it is installed and covers the robot (nv ≤ 16), on
    ``threads`` threads (default: every core); False runs the NumPy path.
    """
    qs = np.asarray(qs, dtype=float)
    if qs.ndim != 2 or qs.shape[1] != robot.nv or not np.all(np.isfinite(qs)):
        raise InvalidInputError(f"qs must be a finite (N, {robot.nv}) array, got shape {qs.shape}")
    if type(constraint) is not InsertionConstraint:
        raise InvalidInputError("batch evaluation needs an InsertionConstraint (constant Λ)")
    u = None
    if twists is not None:
        u = np.asarray(twists, dtype=float)
        if u.shape != (qs.shape[0], 6) or not np.all(np.isfinite(u)):
            raise InvalidInputError(
                f"twists must be a finite ({qs.shape[0]}, 6) array, got {u.shape}"
            )
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise InvalidInputError(f"threads must be an int >= 1, got {threads!r}")
    if compiled and kernel.available() and robot.model.nq == robot.nv <= 16:
        return _compiled(robot, constraint, qs, u, threads)
    J_e, A = jacobians(robot, constraint, qs)
    At = A.transpose(0, 2, 1)
    S = A @ At  # (N, r, r)
    s_A, S_inv = _small_spd(S)
    constraint_rank = np.sum(s_A > 1e-18 * np.maximum(1.0, s_A[:, -1:]), axis=1)
    regular = constraint_rank == constraint.r
    if S_inv is None:
        S[~regular] = np.eye(constraint.r)  # keep the stacked inverse finite; masked below
        S_inv = np.linalg.inv(S)
    else:
        S_inv[~regular] = 0.0
    X = J_e @ At  # (N, 6, r)
    G = J_e @ J_e.transpose(0, 2, 1) - X @ S_inv @ X.transpose(0, 2, 1)
    sigma = np.sqrt(np.clip(np.linalg.eigvalsh(G), 0.0, None))[:, ::-1]
    sigma[~regular] = 0.0
    rank = np.sum(sigma > 1e-9 * np.maximum(sigma[:, :1], 1e-300), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        condition = np.where(rank == 6, sigma[:, 0] / sigma[:, 5], np.inf)
    qdot = None
    ok = regular & (rank == 6)
    if u is not None:
        M = np.concatenate([J_e, A], axis=1)  # (N, 6 + r, nv)
        rhs = np.concatenate([u, np.zeros((u.shape[0], constraint.r))], axis=1)[..., None]
        qdot = np.zeros((qs.shape[0], robot.nv))
        if M.shape[1] == M.shape[2] and ok.all():  # no masked copies in the common case
            qdot = np.linalg.solve(M, rhs)[..., 0]
        elif M.shape[1] == M.shape[2]:
            qdot[ok] = np.linalg.solve(M[ok], rhs[ok])[..., 0]
        else:  # minimum norm: Mᵀ (M Mᵀ)⁻¹ rhs
            Mt = M[ok].transpose(0, 2, 1)
            qdot[ok] = (Mt @ np.linalg.solve(M[ok] @ Mt, rhs[ok]))[..., 0]
    return BatchResult(sigma, condition, rank, constraint_rank, qdot, ok)
