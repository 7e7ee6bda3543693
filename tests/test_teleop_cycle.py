"""The compiled teleop cycle (cjik.teleop.cycle) against the readable one: two Teleops, one
with ``compiled=False``, driven by the same operators through the same kinematic loop — the
same joint speeds, states, slow-down factors and named limits, step for step, through free
motion, rotation, the tool and insertion frames, range ends, the insertion depth, halts and a
pose goal; on both robots."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.teleop import Teleop, cycle

pytestmark = pytest.mark.skipif(
    cycle.status() != "available", reason=f"the compiled teleop cycle: {cycle.status()}"
)

T = 1 / 250
QDOT_TOL = (
    1e-10  # [rad/s, m/s] round-off of two computations of the same numbers (measured ≤ 6e-12)
)


def _pair(robot, **options):
    out = []
    for compiled in (True, False):
        c = cjik.InsertionConstraint(robot)
        tel = Teleop(robot, c, "qp", period=T, compiled=compiled, **options)
        tel.reset(robot.q_home)
        out.append(tel)
    assert out[0].compiled and not out[1].compiled
    return out


def _compare(robot, operator, steps, **options):
    """Run both; returns how many steps were slowed (scale < 1) so a test knows it reached
    the branch it is about."""
    a, b = _pair(robot, **options)
    q = robot.q_home.copy()
    slowed = 0
    kinds: set[str] = set()
    for k in range(steps):
        t = k * T
        for tel in (a, b):
            for cmd in operator(t):
                if isinstance(cmd[0], pin.SE3):
                    tel.target(*cmd)
                else:
                    tel.command(*cmd)
        sa, sb = a.update(q, t), b.update(q, t)
        assert np.max(np.abs(sa.qdot - sb.qdot)) <= QDOT_TOL, (k, sa.message, sb.message)
        assert sa.state is sb.state and sa.status is sb.status, k
        assert math.isclose(sa.scale, sb.scale, rel_tol=1e-9, abs_tol=1e-9), (k, sa.scale, sb.scale)
        assert [x.kind for x in sa.limits] == [x.kind for x in sb.limits], k
        assert [x.joint for x in sa.limits] == [x.joint for x in sb.limits], k
        assert math.isclose(sa.axis_distance, sb.axis_distance, rel_tol=1e-9, abs_tol=1e-12)
        assert np.allclose(sa.twist, sb.twist, rtol=0, atol=1e-10)
        slowed += sa.scale < 1.0
        kinds |= {x.kind for x in sa.limits}
        q = q + sa.qdot * T
    ra, rb = a.reference, b.reference
    assert np.allclose(ra.homogeneous, rb.homogeneous, atol=1e-10)
    return slowed, kinds


def _constant(twist, frame="world", until=math.inf):
    twist = np.asarray(twist, dtype=float)
    return lambda t: [(twist, t, frame, t < until)]


@pytest.mark.parametrize("frame", ["world", "tool", "insertion"])
def test_free_motion_and_rotation_in_each_frame(robot, frame):
    _compare(robot, _constant([0.01, -0.004, 0.003, 0.02, -0.05, 0.04], frame), 400)


def test_a_long_push_to_a_range_end(robot):
    slowed, kinds = _compare(robot, _constant([0.0, 0.08, 0.0, 0.0, 0.0, 0.0]), 1500)
    assert slowed > 0 and "range_end" in kinds


def test_a_push_along_the_link_meets_the_depth_limit(robot):
    slowed, kinds = _compare(robot, _constant([0.0, 0.0, -0.1, 0.0, 0.0, 0.0]), 1500)
    assert slowed > 0 and kinds & {"insertion_depth", "range_end"}


def test_a_release_halts_alike(robot):
    _, kinds = _compare(robot, _constant([0.02, 0.0, 0.01, 0, 0, 0.1], until=0.5), 300)
    assert "deadman" in kinds


def test_motion_scaling_locks_deadband_and_clipping(robot):
    options = {
        "linear_scale": 0.5, "angular_scale": 2.0, "deadband": 0.1,
        "locks": (False, True, False, False, False, True),
    }  # fmt: skip
    _, kinds = _compare(robot, _constant([0.3, 0.05, 0.005, 0.4, 0.1, 0.2]), 300, **options)
    assert "operator_speed" in kinds


def test_a_pose_goal(robot):
    goal = robot.ee_pose(robot.q_home)
    goal.translation = goal.translation + np.array([0.01, 0.005, -0.004])
    _compare(robot, lambda t: [(goal, t, True)], 400)


def test_the_redundant_platform():
    _compare(
        cjik.load_robot("rosi_gen3_10dof"), _constant([0.02, 0.01, -0.01, 0.05, 0.0, -0.03]), 400
    )


def test_a_moved_opening_is_sent_to_the_kernel(robot):
    a, b = _pair(robot)
    q = robot.q_home.copy()
    for tel in (a, b):
        tel.reset(q, opening=tel.constraint.opening + np.array([0.002, -0.001, 0.0]))
    sa, sb = a.update(q, 0.0), b.update(q, 0.0)
    assert sa.axis_distance > 1e-3
    assert math.isclose(sa.axis_distance, sb.axis_distance, rel_tol=1e-12)


def test_compiled_true_is_refused_where_it_does_not_apply(robot):
    c = cjik.OpeningConstraint(robot)
    with pytest.raises(cjik.InvalidInputError, match="compiled teleop cycle"):
        Teleop(robot, c, "qp", period=T, compiled=True)
    assert not Teleop(robot, c, "qp", period=T).compiled
