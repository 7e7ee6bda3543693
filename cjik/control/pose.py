r"""Cartesian pose law of the seed paper (eq. 21-22).

.. math::

    \bar u_p = \dot p_d + K_p (p_d - p)                         \qquad (21)

    \bar u_o = \omega_d + R\,K_o\,e_{qv}, \quad e_q = q^{-1} \otimes q_d    \qquad (22)

:math:`e_q = [e_{qs}, e_{qv}]` is the unit quaternion of :math:`R_q = R^\top R_d`, the
orientation error in the end-effector frame, taken the shortest way
(:math:`e_{qs} \ge 0`). The command :math:`\bar u = [\bar u_p; \bar u_o]` is the end
effector's point velocity and angular velocity in world axes, so the body-frame
error vector is rotated by :math:`R` into the world (eq. 22 leaves the frame implicit;
for scalar :math:`K_o` this is the same law).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.exceptions import InvalidInputError
from cjik.validation import as_vector


def quaternion_error(R: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """e_q = q^{-1} ⊗ q_d as [w, x, y, z] (the rotation R^T R_d), with w >= 0."""
    quat = pin.Quaternion(R.T @ R_d)
    quat.normalize()
    e = np.array([quat.w, quat.x, quat.y, quat.z])
    return -e if e[0] < 0 else e


def rotation_angle(R: np.ndarray, R_d: np.ndarray) -> float:
    """Angle of the rotation R^T R_d [rad], in [0, pi]."""
    return float(np.linalg.norm(pin.log3(R.T @ R_d)))


def _gain(value: float | npt.ArrayLike, name: str) -> np.ndarray:
    K = np.asarray(value, dtype=float)
    if K.ndim == 0:
        K = K * np.eye(3)
    elif K.shape == (3,):
        K = np.diag(K)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InvalidInputError(f"{name} must be a scalar, a 3-vector or a 3×3 matrix")
    if not np.allclose(K, K.T) or np.min(np.linalg.eigvalsh(K)) < 0:
        raise InvalidInputError(f"{name} must be symmetric positive semi-definite (eq. 21-22)")
    return K


class PoseLaw:
    """Proportional pose law with velocity feed-forward (eq. 21-22).

    Args:
        kp: position gain K_p [1/s] (scalar, diagonal 3-vector or 3×3 SPD).
        ko: orientation gain K_o [1/s] (same forms).
    """

    def __init__(self, kp: float | npt.ArrayLike = 2.0, ko: float | npt.ArrayLike = 2.0) -> None:
        self.Kp = _gain(kp, "kp")
        self.Ko = _gain(ko, "ko")

    def __call__(
        self,
        pose: pin.SE3,
        target: pin.SE3,
        linear_velocity: npt.ArrayLike = (0.0, 0.0, 0.0),
        angular_velocity: npt.ArrayLike = (0.0, 0.0, 0.0),
    ) -> np.ndarray:
        """Return ū = [ū_p; ū_o] (6,), world axes, for the pose and the desired pose/twist."""
        v_d = as_vector(linear_velocity, 3, "desired linear velocity")
        w_d = as_vector(angular_velocity, 3, "desired angular velocity")
        e_p = target.translation - pose.translation
        e_q = quaternion_error(pose.rotation, target.rotation)
        u_p = v_d + self.Kp @ e_p
        u_o = w_d + pose.rotation @ (self.Ko @ e_q[1:])
        return np.concatenate([u_p, u_o])
