"""OpeningConstraint: the sliding insertion point (DESIGN trap 4)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

import cjik
from cjik.constraints.opening import OpeningConstraint, default_segment
from cjik.solvers import Status
from cjik.testing import numerical_jacobian


def test_default_segment_covers_forearm_and_wrist(robot):
    """joint_5 rolls about the line forearm → spherical_wrist_1: the segment spans both."""
    start, end = default_segment(robot, "spherical_wrist_1_link")
    assert np.allclose(start, [0, 0, 0.20843]) and np.allclose(end, [0, 0, -0.10593])
    start, end = default_segment(robot, "forearm_link")  # joint_4 is not a roll joint
    assert np.allclose(start, 0) and np.allclose(end, [0, -0.20843, -0.006375])


def test_jacobian_is_derivative_of_the_lateral_offset(robot, rng):
    for q in random_configurations(robot, rng, 10):
        c = OpeningConstraint(robot)
        oMr = c.pose(q)
        # an opening near the link, at a depth different from F_r's default point
        c.engage(q, opening=oMr.translation + oMr.rotation @ np.array([0.003, -0.002, 0.04]))
        assert c.problem(q) is None
        assert np.allclose(c.jacobian(q), numerical_jacobian(c.error, q), atol=1e-7)


def test_point_slides_to_the_closest_point(robot):
    q = robot.q_home
    c = OpeningConstraint(robot)
    data = robot.forward(q)
    oMa = data.oMf[c.frame_id]
    o = oMa.act(np.array([0.001, 0.0, -0.03]))
    c.engage(q, opening=o)
    assert c.depth(q) == pytest.approx(0.20843 + 0.03)
    assert np.allclose(c.error(q), [-0.001, 0.0], atol=1e-12)  # R_rᵀ(p* − o), at the closest point
    assert np.allclose(c.point, [0, 0, -0.03], atol=1e-12)


def test_opening_beyond_segment_stops_the_arm(robot):
    q = robot.q_home
    c = OpeningConstraint(robot)
    o = robot.forward(q).oMf[c.frame_id].act(np.array([0.0, 0.0, -0.2]))  # past joint_6
    c.engage(q, opening=o)
    assert "beyond the end" in c.problem(q)
    sol = cjik.make_solver("cj", robot, c).solve(q, [0.01, 0, 0, 0, 0, 0], 0.025)
    assert sol.status is Status.INFEASIBLE and np.all(sol.qdot == 0) and "next link" in sol.message


def test_only_lateral_axes(robot):
    with pytest.raises(cjik.ConstraintDefinitionError, match="lateral"):
        OpeningConstraint(robot, axes="xyz")


def _deeper_and_pivot(robot, constraint, name, dt=1 / 40, duration=20.0, **options):
    """EE 5 cm deeper along the link and back, while swinging 2 cm sideways: max axis distance."""
    q = robot.q_home.copy()
    solver = cjik.make_solver(name, robot, constraint, **options)
    law = cjik.PoseLaw(2.0, 2.0)
    T0 = robot.ee_pose(q)
    frame = cjik.InsertionConstraint(robot).pose(q).rotation
    axis, side = frame[:, 2], frame[:, 0]
    worst = 0.0
    for k in range(int(duration / dt)):
        t = k * dt
        w = 2 * np.pi / duration
        depth, ddepth = 0.025 * (1 - np.cos(w * t)), 0.025 * w * np.sin(w * t)
        lat, dlat = 0.02 * np.sin(w * t), 0.02 * w * np.cos(w * t)
        target = pin.SE3(T0.rotation, T0.translation - axis * depth + side * lat)
        sol = solver.solve(q, law(robot.ee_pose(q), target, -axis * ddepth + side * dlat), dt)
        assert sol.status in (Status.OK, Status.SINGULAR), sol.message
        q = q + sol.qdot * dt
        worst = max(worst, OpeningConstraint(robot, centre=constraint.opening).axis_distance(q))
    return worst


@pytest.mark.parametrize("name", ["cj", "qp"])
def test_sliding_point_holds_the_opening_where_the_material_point_drifts(robot, name):
    """At the velocity level the sliding point's exact rows hold the opening; the material
    point's rows (the velocity of F_r, 5 cm from the opening once deeper) let it drift."""
    o = cjik.InsertionConstraint(robot).pose(robot.q_home).translation
    velocity = {"discrete": False}
    sliding = _deeper_and_pivot(robot, OpeningConstraint(robot, centre=o), name, **velocity)
    material = _deeper_and_pivot(
        robot, cjik.InsertionConstraint(robot, opening=o), name, **velocity
    )
    assert sliding < 0.01e-3
    assert material > 100 * sliding
    # the default discrete-time form holds it with either
    assert _deeper_and_pivot(robot, OpeningConstraint(robot, centre=o), name) < 0.01e-3
