r"""What the constraint leaves of the end-effector's task space.

With the insertion constraint, the end effector moves with J_r ν, where
J_r = [J_e1 N_A, J_e2] (the null-space variant of eq. 17, N_A an orthonormal basis of
null(H Ad_{g_ra} J_0a^B)). Its singular values say how well each end-effector
direction can still be commanded; the left singular vectors of the zero ones are the
directions lost to the constraint (for r = 4 on the Gen3's wrist link: the two
lateral translations, since that link may only slide and roll).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from cjik.constraints.insertion import InsertionConstraint, null_space
from cjik.model.robot import Robot


class TaskSpace(NamedTuple):
    """Singular structure of J_r at one configuration.

    Attributes:
        singular_values: σ_1 ≥ … ≥ σ_min(6, cols) of J_r.
        rank: how many exceed rtol·σ_1.
        condition: σ_1 / σ_6 (inf when the rank is below 6).
        lost_directions: (6, 6 − rank) world twists [v; ω] the end effector cannot make.
    """

    singular_values: np.ndarray
    rank: int
    condition: float
    lost_directions: np.ndarray


def constrained_jacobian(
    robot: Robot, constraint: InsertionConstraint, q: npt.ArrayLike
) -> np.ndarray:
    """J_r = [J_e1 N_A, J_e2] at q (6 × ((m − r) + (n − m)))."""
    data = robot.forward(q)
    J_e = robot.ee_jacobian(q)
    A1 = constraint.jacobian(data=data)[:, constraint.joints_before]
    N = null_space(A1)
    return np.hstack([J_e[:, constraint.joints_before] @ N, J_e[:, constraint.joints_after]])


def task_space(
    robot: Robot, constraint: InsertionConstraint, q: npt.ArrayLike, rtol: float = 1e-8
) -> TaskSpace:
    """Singular values, rank, condition number and lost directions of J_r at q."""
    U, s, _ = np.linalg.svd(constrained_jacobian(robot, constraint, q))
    full = np.zeros(6)
    full[: s.size] = s
    rank = int(np.sum(full > rtol * max(full[0], 1e-300)))
    condition = float(full[0] / full[5]) if rank == 6 else float("inf")
    return TaskSpace(full, rank, condition, U[:, rank:])
