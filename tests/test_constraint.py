"""InsertionConstraint: Λ, Λ^# (eq. 14-15), the joint split, A(q) and c(q) against finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

import cjik
from cjik.constraints.insertion import null_space
from cjik.testing import numerical_jacobian


def test_paper_lambda_and_null_basis(robot):
    la = 0.05
    c = cjik.InsertionConstraint(robot, "spherical_wrist_1_link", [0, 0, -la], "xy")
    eq14 = np.array([[1, 0, 0, 0, -la, 0], [0, 1, 0, la, 0, 0]])
    eq15 = np.array(
        [
            [1, 0, 0, 0],
            [0, 1, 0, 0],
            [0, 0, 1, 0],
            [0, -1 / la, 0, 0],
            [1 / la, 0, 0, 0],
            [0, 0, 0, 1],
        ]
    )
    assert np.allclose(c.H, [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]])  # eq. 13
    assert np.allclose(c.Lambda, eq14, atol=1e-15)
    assert c.closed_form
    assert np.allclose(c.Lambda_null, eq15, atol=1e-15)
    assert np.allclose(c.Lambda @ c.Lambda_null, 0, atol=1e-15)


def test_lambda_null_basis_in_general(robot, rng):
    axes_choices = ["xy", "x", "xyz", ("x", "y", "rx", "ry"), ("rz",), ("y", "rx")]
    for axes in axes_choices:
        for _ in range(5):
            point = rng.normal(scale=0.1, size=3)
            R = pin.exp3(rng.normal(size=3))
            c = cjik.InsertionConstraint(robot, "forearm_link", point, axes, rotation=R)
            assert c.Lambda_null.shape == (6, 6 - c.r)
            assert np.allclose(c.Lambda @ c.Lambda_null, 0, atol=1e-12)
            assert np.linalg.matrix_rank(c.Lambda_null) == 6 - c.r
            assert not c.closed_form


def test_joint_split_from_tree(robot):
    c = cjik.InsertionConstraint(robot)  # paper default: spherical_wrist_1_link
    assert c.joint_names_before == (
        "flipper_height",
        "joint_1",
        "joint_2",
        "joint_3",
        "joint_4",
        "joint_5",
    )
    assert c.m == 6 and list(c.joints_after) == [6, 7]
    f = cjik.InsertionConstraint(robot, "forearm_link", [0, -0.1, 0])
    assert f.m == 5 and f.joint_names_before[-1] == "joint_4"


def test_A_matches_finite_differences_of_the_insertion_point(robot, rng):
    """Rows of A = lateral velocity of F_r in F_r axes = R_rᵀ ∂p_r/∂q (selected by H)."""
    for body, point in [
        ("spherical_wrist_1_link", [0, 0, -0.05]),
        ("forearm_link", [0.01, -0.1, 0.02]),
    ]:
        c = cjik.InsertionConstraint(robot, body, point, "xyz")
        for q in random_configurations(robot, rng, 20):
            R = c.pose(q).rotation
            fd = R.T @ numerical_jacobian(lambda x, c=c: c.pose(x).translation, q)
            assert np.allclose(c.jacobian(q), fd, atol=1e-8)


def test_rotational_rows_match_finite_differences(robot, rng):
    c = cjik.InsertionConstraint(robot, axes=("rx", "ry", "rz"))
    for q in random_configurations(robot, rng, 10):
        R0 = c.pose(q).rotation
        fd = numerical_jacobian(lambda x, R0=R0: pin.log3(R0.T @ c.pose(x).rotation), q)
        assert np.allclose(c.jacobian(q), fd, atol=1e-8)


def test_error_jacobian_matches_finite_differences(robot, rng):
    """ċ is the lateral velocity of the material point at o (DESIGN trap 4), not of F_r."""
    c = cjik.InsertionConstraint(robot, axes=("x", "y", "rx", "ry"))
    for q in random_configurations(robot, rng, 10):
        c.reset()
        # an opening a few cm off F_r and a reference orientation away from F_r's
        c.engage(q, opening=c.pose(q).translation + rng.normal(scale=0.03, size=3))
        c.reference_rotation = c.reference_rotation @ pin.exp3(rng.normal(scale=0.2, size=3))
        fd = numerical_jacobian(lambda x: c.error(x), q)
        assert np.allclose(c.error_jacobian(q), fd, atol=1e-7)
        assert not np.allclose(c.jacobian(q), fd, atol=1e-4)  # A is not the error's Jacobian off o


def test_error_is_lateral_offset_from_link_axis(robot):
    c = cjik.InsertionConstraint(robot)
    q = robot.q_home
    oMr = c.pose(q)
    shift = np.array([0.002, -0.001, 0.03])  # in F_r axes; the axial part does not count
    c.engage(q, opening=oMr.translation - oMr.rotation @ shift)
    assert np.allclose(c.error(q), shift[:2], atol=1e-15)
    assert c.axis_distance(q) == pytest.approx(np.hypot(0.002, 0.001))


def _body_twistnumerical_jacobian(c, q, qdot, eps=1e-6):
    """F_r's body-frame twist V_0r^B = [v; ω] for θ̇ from central differences of its pose:
    log6(oMr(q − εθ̇)⁻¹ oMr(q + εθ̇)) / 2ε (error O(ε²) plus rounding ~1e-16/ε)."""
    return pin.log6(c.pose(q - eps * qdot).inverse() * c.pose(q + eps * qdot)).vector / (2 * eps)


@pytest.mark.parametrize(
    "kind",
    ["xy", "x+rz", "all-rotated"],
)
def test_velocity_matches_finite_differences_of_the_pose(robot, rng, kind):
    """H V_0r^B (``velocity``, i.e. A θ̇ = H Ad_{g_ra} J_0a^B θ̇) against F_r's pose moved
    along q ± εθ̇: the paper's hole, a rotation row, and all six rows of an F_r rotated
    and off the link axis (which tells Ad_{g_ra} from Ad_{g_ar}, [v; ω] from [ω; v]).

    Measured (these 20 configurations, θ̇ ~ N(0, 1), ε = 1e-6): worst |error| / max(1, |V|)
    1.3e-10 ("xy"), 6.2e-10 ("x", "rz"), 8.6e-10 (all rows); the bar is 1e-8. Mutants
    (Ad_{g_ar} for Ad_{g_ra}, [ω; v] order, the world-aligned Jacobian) miss by ≥ 3e-3.
    """
    if kind == "xy":
        c = cjik.InsertionConstraint(robot)
    elif kind == "x+rz":
        c = cjik.InsertionConstraint(robot, axes=("x", "rz"))
    else:
        c = cjik.InsertionConstraint(
            robot,
            point=(0.01, -0.02, -0.03),
            axes=("x", "y", "z", "rx", "ry", "rz"),
            rotation=pin.exp3(np.array([0.3, -0.5, 0.7])),
        )
    eps = 1e-6
    for q in random_configurations(robot, rng, 20):
        qdot = rng.normal(size=robot.nv)
        V = _body_twistnumerical_jacobian(c, q, qdot, eps)
        got = c.velocity(q, qdot)
        assert got.shape == (c.r,)
        tol = 1e-8 * max(1.0, np.max(np.abs(V)))
        assert np.max(np.abs(got - c.H @ V)) <= tol
        if kind == "xy":
            # the same lateral speed from F_r's translation alone, in F_r's axes at q
            oMr = c.pose(q)
            dp = c.pose(q + eps * qdot).translation - c.pose(q - eps * qdot).translation
            v = oMr.rotation.T @ dp / (2 * eps)
            assert np.max(np.abs(got - v[:2])) <= tol


def test_null_space_helper():
    M = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0]])
    N = null_space(M)
    assert N.shape == (3, 2) and np.allclose(M @ N, 0)
