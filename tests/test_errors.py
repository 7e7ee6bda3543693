"""Bad input raises cjik's own exceptions (all CjikError) with a message naming the problem."""

from __future__ import annotations

import numpy as np
import pytest

import cjik
from cjik import (
    CjikError,
    ConstraintDefinitionError,
    FlipperRangeError,
    InvalidInputError,
    SolverNotFound,
    UnknownNameError,
)


@pytest.fixture
def solver(robot, constraint):
    return cjik.make_solver("cj", robot, constraint)


@pytest.mark.parametrize(
    "q, match",
    [
        (np.full(8, np.nan), "non-finite"),
        (np.r_[np.zeros(7), np.inf], "non-finite"),
        (np.zeros(7), r"shape \(8,\)"),
        (np.zeros((8, 1)), r"shape \(8,\)"),
        ("abc", "numeric"),
    ],
)
def test_bad_configuration(solver, q, match):
    with pytest.raises(InvalidInputError, match=match):
        solver.solve(q, np.zeros(6), 0.025)


@pytest.mark.parametrize("twist", [np.full(6, np.nan), np.zeros(5), [0, 0, 0, 0, 0, np.inf]])
def test_bad_twist(solver, robot, twist):
    with pytest.raises(InvalidInputError, match="twist"):
        solver.solve(robot.q_home, twist, 0.025)


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf, "x"])
def test_bad_dt(solver, robot, dt):
    with pytest.raises(InvalidInputError, match="dt"):
        solver.solve(robot.q_home, np.zeros(6), dt)


def test_unknown_names(robot):
    with pytest.raises(UnknownNameError, match="unknown body 'no_such_link'.*forearm_link"):
        cjik.InsertionConstraint(robot, "no_such_link")
    with pytest.raises(UnknownNameError, match="unknown joint 'joint_9'"):
        robot.joint_index("joint_9")
    with pytest.raises(SolverNotFound, match="unknown solver 'magic'.*cj"):
        cjik.make_solver("magic", robot, cjik.InsertionConstraint(robot))
    with pytest.raises(UnknownNameError, match="unknown robot"):
        cjik.load_robot("no_robot")
    with pytest.raises(InvalidInputError, match="solver 'cj'.*no_such_option"):
        cjik.make_solver("cj", robot, cjik.InsertionConstraint(robot), no_such_option=1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"axes": ""}, "at least one axis"),
        ({"axes": "xq"}, "unknown constraint axis"),
        ({"axes": ("x", "x")}, "repeated"),
        ({"H": np.zeros((0, 6))}, "empty"),
        ({"H": [[1, 0, 0, 0, 0, 0], [2, 0, 0, 0, 0, 0]]}, "full row rank"),
        ({"H": np.eye(7, 6)}, "full row rank"),
        ({"H": [[1, 0, 0]]}, "shape"),
        ({"point": [0, 0, np.nan]}, "non-finite"),
        ({"rotation": np.ones((3, 3))}, "rotation"),
    ],
)
def test_bad_constraint(robot, kwargs, match):
    with pytest.raises((ConstraintDefinitionError, InvalidInputError), match=match):
        cjik.InsertionConstraint(robot, **kwargs)


TWO_LINK = """
<mujoco>
  <custom><numeric name="velocity_limit:hinge" data="1.0"/></custom>
  <worldbody>
    <body name="mount">
      <geom type="box" size="0.1 0.1 0.1"/>
      <body name="link" pos="0 0 0.2">
        <joint name="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
        <site name="end_effector" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_fixed_body_rejected(tmp_path):
    path = tmp_path / "two_link.xml"
    path.write_text(TWO_LINK)
    robot = cjik.Robot(path, "end_effector")
    assert robot.flipper is None and robot.nv == 1
    with pytest.raises(ConstraintDefinitionError, match="fixed to the world"):
        cjik.InsertionConstraint(robot, "mount")


def test_missing_speed_limit_is_a_model_error(tmp_path):
    path = tmp_path / "no_limit.xml"
    path.write_text(
        TWO_LINK.replace('<custom><numeric name="velocity_limit:hinge" data="1.0"/></custom>', "")
    )
    with pytest.raises(cjik.ModelError, match="speed limit for joint 'hinge'"):
        cjik.Robot(path, "end_effector")


def test_unknown_site(tmp_path):
    path = tmp_path / "two_link.xml"
    path.write_text(TWO_LINK)
    with pytest.raises(UnknownNameError, match="end-effector site 'tool'"):
        cjik.Robot(path, "tool")


def test_bad_options(robot, constraint):
    with pytest.raises(InvalidInputError, match="drift_gain"):
        cjik.make_solver("cj", robot, constraint, drift_gain=-1)
    with pytest.raises(InvalidInputError, match="variant"):
        cjik.ConstrainedJacobianSolver(robot, constraint, variant="magic")
    with pytest.raises(InvalidInputError, match="on_limit"):
        cjik.make_solver("cj", robot, constraint, on_limit="ignore")


def test_flipper_angle_out_of_range(robot):
    with pytest.raises(FlipperRangeError):
        robot.flipper.height(np.radians(95))


def test_every_error_is_a_cjik_error():
    for exc in (
        InvalidInputError,
        UnknownNameError,
        SolverNotFound,
        ConstraintDefinitionError,
        FlipperRangeError,
    ):
        assert issubclass(exc, CjikError)


def test_no_nan_from_engage_errors(robot):
    c = cjik.InsertionConstraint(robot)
    with pytest.raises(InvalidInputError, match="not engaged"):
        c.error(robot.q_home)
