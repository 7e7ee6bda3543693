"""cjik: constrained differential inverse kinematics with an insertion constraint.

The end effector follows a full 6-D command while a point of the arm that sits in an
opening (the insertion point, a remote centre of motion) does not move sideways:
the constrained-Jacobian law of Novais, Coutinho & Lizarralde (analytic) and the
same constraint as a hard equality in a QP with limits, behind one interface.
"""

from .backends import available_backends
from .constraint import InsertionConstraint, selection_matrix
from .control import PoseLaw, quaternion_error
from .exceptions import (
    BackendNotFound,
    CjikError,
    ConstraintDefinitionError,
    FlipperRangeError,
    FlipperSingularityError,
    InvalidInputError,
    ModelError,
    SolverError,
    SolverNotFound,
    TaskFileError,
    UnknownNameError,
)
from .faults import Faults, Stall
from .flippers import Flipper
from .opening import OpeningConstraint
from .robot import Robot, load_robot
from .scene import ConveyorSpec, Scene, build_scene
from .sim import ClosedLoop, Disturbance, RunLog, SimOptions
from .solvers import (
    ConstrainedJacobianSolver,
    QPSolver,
    Solution,
    Solver,
    Status,
    available_solvers,
    make_solver,
    register_solver,
)
from .supervisor import Supervisor, SupervisorOptions
from .taskfile import Task, load_task

__version__ = "0.1.0"

__all__ = [
    "BackendNotFound",
    "CjikError",
    "ClosedLoop",
    "ConstrainedJacobianSolver",
    "ConstraintDefinitionError",
    "ConveyorSpec",
    "Disturbance",
    "Faults",
    "Flipper",
    "FlipperRangeError",
    "FlipperSingularityError",
    "InsertionConstraint",
    "InvalidInputError",
    "ModelError",
    "OpeningConstraint",
    "PoseLaw",
    "QPSolver",
    "Robot",
    "RunLog",
    "Scene",
    "SimOptions",
    "Solution",
    "Solver",
    "SolverError",
    "SolverNotFound",
    "Stall",
    "Status",
    "Supervisor",
    "SupervisorOptions",
    "Task",
    "TaskFileError",
    "UnknownNameError",
    "available_backends",
    "available_solvers",
    "build_scene",
    "load_robot",
    "load_task",
    "make_solver",
    "quaternion_error",
    "register_solver",
    "selection_matrix",
]
