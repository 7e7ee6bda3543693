"""Pose law of eq. 21-22."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.control.pose import quaternion_error, rotation_angle


def test_quaternion_error_shortest_way(rng):
    for _ in range(50):
        R = pin.exp3(rng.normal(size=3))
        Rd = R @ pin.exp3(rng.normal(size=3))
        e = quaternion_error(R, Rd)
        assert e[0] >= 0 and np.linalg.norm(e) == pytest.approx(1.0)
        # e_q is the rotation R^T R_d: axis-angle of e_q equals log3(R^T R_d)
        angle = 2 * np.arctan2(np.linalg.norm(e[1:]), e[0])
        assert angle == pytest.approx(rotation_angle(R, Rd), abs=1e-9)
        assert angle <= np.pi + 1e-12


def test_zero_error_gives_feedforward():
    law = cjik.PoseLaw(kp=3.0, ko=2.0)
    T = pin.SE3(pin.exp3(np.array([0.1, 0.2, 0.3])), np.array([0.5, 0.1, 0.9]))
    u = law(T, T, [0.01, 0.02, 0.03], [0.1, 0.0, -0.1])
    assert np.allclose(u, [0.01, 0.02, 0.03, 0.1, 0.0, -0.1])


def test_pose_law_converges_exponentially():
    """Integrating ẋ = ū for a fixed target: position error decays as e^(-kp t)."""
    kp, ko, dt = 2.0, 2.0, 1e-3
    law = cjik.PoseLaw(kp, ko)
    T = pin.SE3(pin.exp3(np.array([0.3, -0.2, 0.1])), np.array([0.1, 0.0, 0.2]))
    target = pin.SE3.Identity()
    e0 = np.linalg.norm(T.translation)
    theta0 = rotation_angle(T.rotation, target.rotation)
    for _ in range(1000):
        u = law(T, target)
        T = pin.SE3(pin.exp3(u[3:] * dt) @ T.rotation, T.translation + u[:3] * dt)
    assert np.linalg.norm(T.translation) == pytest.approx(e0 * np.exp(-kp * 1.0), rel=1e-2)
    # ω = ko e_qv = ko sin(θ/2) n gives θ̇ = -ko sin(θ/2): tan(θ/4) decays as e^(-ko t / 2)
    theta = rotation_angle(T.rotation, target.rotation)
    assert np.tan(theta / 4) == pytest.approx(np.tan(theta0 / 4) * np.exp(-ko / 2), rel=1e-2)


def test_bad_gains():
    with pytest.raises(cjik.InvalidInputError):
        cjik.PoseLaw(kp=-1.0)
    with pytest.raises(cjik.InvalidInputError):
        cjik.PoseLaw(ko=np.ones((3, 2)))
