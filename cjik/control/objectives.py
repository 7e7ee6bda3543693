r"""Secondary objectives for the redundancy the constraint and the task leave.

With more joints than the 6-D task and the r constraint rows need (the 10-DOF
platform: n − r − 6 = 2), the solvers can pursue a secondary objective without
disturbing the end effector or the opening. Each objective gives a desired joint
velocity θ̇_0(q) (a gradient step on a cost); the analytic solver projects it into the
null space of J_r (exactly: the end-effector twist and the constraint are unchanged),
the QP adds it as a weighted cost ½ w ‖θ̇ − θ̇_0‖².

- :class:`JointLimitAvoidance`: :math:`\dot\theta_0 = -k\,\nabla \tfrac12 \sum_i ((q_i - \bar q_i)/\Delta_i)^2`
  over joints with finite ranges (:math:`\bar q_i` the range centre, :math:`\Delta_i` the half range).
- :class:`PreferredPosture`: :math:`\dot\theta_0 = k\,(q_{ref} - q)`.
- :class:`Manipulability`: :math:`\dot\theta_0 = k\,\nabla_q \log\det(J_r J_r^\top)` by central
  differences (Yoshikawa's measure of the constrained Jacobian; costly, 2·nv J_r evaluations).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from cjik.model.robot import Robot
from cjik.validation import as_positive, as_vector


class Objective(ABC):
    """A secondary objective: a desired joint velocity θ̇_0(q)."""

    def __init__(self, gain: float = 1.0) -> None:
        self.gain = as_positive(gain, "objective gain")

    @abstractmethod
    def velocity(self, robot: Robot, q: np.ndarray) -> np.ndarray:
        """θ̇_0(q), (nv,)."""


class JointLimitAvoidance(Objective):
    """Pull every ranged joint towards the centre of its range."""

    def velocity(self, robot: Robot, q: np.ndarray) -> np.ndarray:
        lo, hi = robot.position_limits
        ranged = np.isfinite(lo) & np.isfinite(hi)
        out = np.zeros(robot.nv)
        centre = 0.5 * (lo[ranged] + hi[ranged])
        half = 0.5 * (hi[ranged] - lo[ranged])
        out[ranged] = -self.gain * (q[ranged] - centre) / half**2
        return out


class PreferredPosture(Objective):
    """Pull the joints towards a reference posture."""

    def __init__(self, q_ref: npt.ArrayLike, gain: float = 1.0) -> None:
        super().__init__(gain)
        self.q_ref = np.asarray(q_ref, dtype=float)

    def velocity(self, robot: Robot, q: np.ndarray) -> np.ndarray:
        ref = as_vector(self.q_ref, robot.nv, "preferred posture")
        return self.gain * (ref - q)


class Manipulability(Objective):
    """Climb log det(J_r J_rᵀ), the manipulability of the constrained Jacobian."""

    def __init__(
        self, jacobian: Callable[[np.ndarray], np.ndarray], gain: float = 1.0, eps: float = 1e-6
    ) -> None:
        super().__init__(gain)
        self.jacobian = jacobian
        self.eps = eps

    def measure(self, q: np.ndarray) -> float:
        J = self.jacobian(q)
        sign, logdet = np.linalg.slogdet(J @ J.T)
        return float(logdet) if sign > 0 else -np.inf

    def velocity(self, robot: Robot, q: np.ndarray) -> np.ndarray:
        grad = np.zeros(robot.nv)
        for i in range(robot.nv):
            dq = np.zeros(robot.nv)
            dq[i] = self.eps
            up, down = self.measure(q + dq), self.measure(q - dq)
            if np.isfinite(up) and np.isfinite(down):
                grad[i] = (up - down) / (2 * self.eps)
        return self.gain * grad
