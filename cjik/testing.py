"""Helpers for testing code that uses cjik: finite-difference Jacobians."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt


def numerical_jacobian(
    fun: Callable[[np.ndarray], npt.ArrayLike], q: npt.ArrayLike, eps: float = 1e-6
) -> np.ndarray:
    r"""Central finite differences of ``fun`` at q, (m, n):

    .. math::  J_{:,i} = \frac{f(q + \varepsilon e_i) - f(q - \varepsilon e_i)}{2\varepsilon}

    (cjik's robots have 1-DOF joints only, nq = nv, so q + ε e_i is a configuration.)
    The error is O(ε²) plus round-off O(1e-16/ε): about 1e-9 relative at ε = 1e-6.
    """
    q = np.asarray(q, dtype=float)
    columns = [
        (np.asarray(fun(q + e), dtype=float) - np.asarray(fun(q - e), dtype=float)) / (2 * eps)
        for e in np.eye(q.size) * eps
    ]
    return np.array(columns).T
