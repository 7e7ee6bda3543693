"""One status rule for every solver: the same inputs give the same status from the analytic law
and the QP, and no condition hides another (a singular step that also hits a bound says both)."""

from __future__ import annotations

import numpy as np
import pytest

import cjik
from cjik.solvers import Status

DT = 0.025
SMALL = np.array([0.01, 0.005, 0.002, 0.01, 0.02, 0.0])  # [m/s, rad/s]


def _solve(robot, name, q, twist, **options):
    c = cjik.InsertionConstraint(robot, **options.pop("constraint", {}))
    return cjik.make_solver(name, robot, c, **options).solve(q, twist, DT)


def test_r4_on_the_wrist_link_is_singular_for_both(robot):
    """No lateral motion and no tilt of spherical_wrist_1_link: J_r has rank 4, the 6-D twist
    cannot be tracked; both solvers say so (the analytic law used to say ok)."""
    axes = {"constraint": {"axes": ("x", "y", "rx", "ry")}}
    a, b = (_solve(robot, n, robot.q_home, SMALL, **dict(axes)) for n in ("cj", "qp"))
    for sol in (a, b):
        assert sol.status is Status.SINGULAR and sol.rank == 4, sol.message
        assert "twist missed" in sol.message
    assert a.sigma_min == pytest.approx(b.sigma_min, rel=1e-9)  # J_r's, for both
    assert a.constraint_rank == b.constraint_rank == 4


@pytest.mark.parametrize("joint_6", [0.0, 1e-3, 1e-2])
def test_near_the_wrist_singularity_both_say_singular(robot, joint_6):
    q = robot.q_home.copy()
    q[robot.joint_index("joint_6")] = joint_6
    small = [_solve(robot, n, q, SMALL) for n in ("cj", "qp")]
    assert [s.status for s in small] == [Status.SINGULAR, Status.SINGULAR]
    assert all(s.sigma_min < 1e-3 for s in small)
    # a large command also reaches a bound: both conditions are reported, singular first
    large = [_solve(robot, n, q, 40 * SMALL) for n in ("cj", "qp")]
    for sol in large:
        assert sol.conditions[:2] == (Status.SINGULAR, Status.LIMITED), sol.message
        assert "near singular" in sol.message and "on a bound" in sol.message


def test_regular_postures_give_the_same_status(robot, rng):
    agree = 0
    for _ in range(40):
        q = robot.q_home + rng.normal(size=robot.nv) * np.r_[0.01, [0.2] * 7]
        q = np.clip(q, *robot.position_limits)
        for scale in (1.0, 40.0):
            a, b = (_solve(robot, n, q, scale * SMALL) for n in ("cj", "qp"))
            if min(a.sigma_min, b.sigma_min) > 2e-3:  # away from singularities
                assert a.status is b.status, (a.message, b.message)
                agree += 1
                if scale == 1.0:
                    assert a.status is Status.OK
    assert agree > 50


def test_the_literal_law_at_a_singularity_reports_both(robot):
    """on_limit="report" near the wrist singularity: the speeds leave the bounds (most severe)
    and J_r is singular; neither overwrites the other."""
    q = robot.q_home.copy()
    q[robot.joint_index("joint_6")] = 1e-2
    sol = _solve(robot, "cj", q, 40 * SMALL, on_limit="report", discrete=False)
    assert sol.conditions == (Status.LIMITS_EXCEEDED, Status.SINGULAR), sol.message
    assert "leaves" in sol.message and "near singular" in sol.message
    assert sol.bound_violation > 0.0
