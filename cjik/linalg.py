"""Small dense linear-algebra helpers (SVD-based, with damping near singularities)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class LeastSquares(NamedTuple):
    """x minimising |J x − u|² (+ λ²|x|² near singularities), with J's conditioning."""

    x: np.ndarray
    rank: int
    sigma_min: float
    damping: float


def damped_least_squares(
    J: np.ndarray, u: np.ndarray, threshold: float, max_damping: float, rtol: float = 1e-12
) -> LeastSquares:
    r"""Damped pseudo-inverse solution x = J^† u (Nakamura-Hanafusa / Maciejewski).

    .. math::  x = \sum_i \frac{\sigma_i}{\sigma_i^2 + \lambda^2} v_i u_i^\top u,\qquad
               \lambda^2 = \lambda_{max}^2 \big(1 - (\sigma_{min}/\varepsilon)^2\big)
               \text{ if } \sigma_{min} < \varepsilon \text{ else } 0

    so x is the exact (minimum-norm least-squares) J^† u wherever J is well
    conditioned and stays bounded at a singularity. ``sigma_min`` is the smallest of
    the min(rows, cols) singular values; rank counts those above rtol·σ_max.
    """
    if J.shape[1] == 0:
        return LeastSquares(np.zeros(0), 0, 0.0, 0.0)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    sigma_min = float(s[-1])
    rank = int(np.sum(s > rtol * max(float(s[0]), 1e-300)))
    lam2 = 0.0
    if sigma_min < threshold:
        lam2 = max_damping**2 * (1.0 - (sigma_min / threshold) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        gains = np.where(s > rtol * s[0], s / (s**2 + lam2), 0.0)
    x = Vt.T @ (gains * (U.T @ u))
    return LeastSquares(x, rank, sigma_min, float(np.sqrt(lam2)))


class ConstrainedSVD(NamedTuple):
    """J on null(A): its singular values, A's, A's rank, and the self-motions."""

    sigma: np.ndarray  #: singular values of J Z (Z an orthonormal basis of null(A))
    sigma_A: np.ndarray  #: singular values of A
    rank_A: int  #: A's rank
    self_motions: np.ndarray  #: (n, d) orthonormal basis N of the motions neither sees


def constrained_svd(J: np.ndarray, A: np.ndarray, rtol: float = 1e-9) -> ConstrainedSVD:
    r"""J restricted to null(A), and the self-motions that neither J nor A sees.

    Z: an orthonormal basis of null(A) (A's right singular vectors past its rank, the rank
    counting singular values above rtol · max(1, σ_max(A))). J Z = U Σ Vᵀ has the singular
    values of the constrained Jacobian of eq. 17 (null-space form) whatever the basis. When
    null(A) has more dimensions than J has rows (k), the structural self-motions are
    N = Z V_{:, k:} (n × (dim null(A) − k)): J N = 0 and A N = 0. They are the last right
    singular vectors, so N is continuous in J and A wherever J Z keeps its rank k.
    """
    _, s, Vt = np.linalg.svd(A)
    rank = int(np.sum(s > rtol * max(1.0, float(s[0])))) if s.size else 0
    Z = Vt[rank:].T
    k = J.shape[0]
    if Z.shape[1] <= k:
        sj = np.linalg.svd(J @ Z, compute_uv=False)
        return ConstrainedSVD(sj, s, rank, np.zeros((A.shape[1], 0)))
    _, sj, Vbt = np.linalg.svd(J @ Z)
    return ConstrainedSVD(sj, s, rank, Z @ Vbt[k:].T)


def constrained_singular_values(
    J: np.ndarray, A: np.ndarray, rtol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray, int]:
    r"""(singular values of J on null(A), singular values of A, rank of A):
    :func:`constrained_svd` without the self-motions."""
    sj, s, rank, _ = constrained_svd(J, A, rtol)
    return sj, s, rank
