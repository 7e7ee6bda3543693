"""cjik: constrained differential inverse kinematics with an insertion constraint.

The end effector follows a full 6-D command while a point of the arm that sits in an
opening (the insertion point, a remote centre of motion) does not move sideways:
the constrained-Jacobian law of Novais, Coutinho & Lizarralde (analytic) and the
same constraint as a hard equality in a QP with limits, behind one interface.

The names below are loaded on first use (PEP 562), so ``import cjik`` costs about what
``import pinocchio`` costs, and the core (model, constraints, control, limits, solvers,
analysis) runs with NumPy, Pinocchio and DAQP alone. The simulator (``cjik.sim``), the
experiments (``cjik.experiments``) and the mink adapter (``cjik.integrations``) need
their extras; using one without it raises :class:`cjik.MissingExtraError`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from cjik.exceptions import (
    BackendNotFound,
    CjikError,
    ConstraintDefinitionError,
    FlipperRangeError,
    FlipperSingularityError,
    InvalidInputError,
    MissingExtraError,
    ModelError,
    SolverError,
    SolverNotFound,
    TaskFileError,
    UnknownNameError,
)

__version__ = "0.1.0"

#: public name -> module that defines it (imported on first access)
_LAZY: dict[str, str] = {
    # core
    "Robot": "cjik.model.robot",
    "load_robot": "cjik.model.robot",
    "Flipper": "cjik.model.flippers",
    "JointLimits": "cjik.model.limits",
    "limit_profiles": "cjik.model.limits",
    "InsertionConstraint": "cjik.constraints.insertion",
    "selection_matrix": "cjik.constraints.insertion",
    "OpeningConstraint": "cjik.constraints.opening",
    "Clearance": "cjik.constraints.clearance",
    "OpeningGeometry": "cjik.constraints.clearance",
    "PoseLaw": "cjik.control.pose",
    "quaternion_error": "cjik.control.pose",
    "ConstrainedJacobianSolver": "cjik.solvers",
    "QPSolver": "cjik.solvers",
    "Solution": "cjik.solvers",
    "Solver": "cjik.solvers",
    "Status": "cjik.solvers",
    "available_solvers": "cjik.solvers",
    "make_solver": "cjik.solvers",
    "register_solver": "cjik.solvers",
    "available_backends": "cjik.solvers.backends",
    # safety
    "Supervisor": "cjik.safety.supervisor",
    "SupervisorOptions": "cjik.safety.supervisor",
    # teleoperation
    "Teleop": "cjik.teleop.controller",
    "TeleopOptions": "cjik.teleop.controller",
    # simulation ([sim] extra)
    "ConveyorSpec": "cjik.sim.scene",
    "Scene": "cjik.sim.scene",
    "build_scene": "cjik.sim.scene",
    "ClosedLoop": "cjik.sim.loop",
    "SimOptions": "cjik.sim.options",
    "Disturbance": "cjik.sim.disturbances",
    "RunLog": "cjik.sim.log",
    "Faults": "cjik.sim.faults",
    "Stall": "cjik.sim.faults",
    # experiments ([sim] extra)
    "Task": "cjik.experiments.taskfile",
    "load_task": "cjik.experiments.taskfile",
    "build_loop": "cjik.experiments.build",
}

__all__ = [
    "BackendNotFound",
    "CjikError",
    "Clearance",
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
    "JointLimits",
    "MissingExtraError",
    "ModelError",
    "OpeningConstraint",
    "OpeningGeometry",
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
    "Teleop",
    "TeleopOptions",
    "UnknownNameError",
    "available_backends",
    "available_solvers",
    "build_loop",
    "build_scene",
    "limit_profiles",
    "load_robot",
    "load_task",
    "make_solver",
    "quaternion_error",
    "register_solver",
    "selection_matrix",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cjik' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later reads skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


if TYPE_CHECKING:  # what type checkers and IDEs see
    from cjik.constraints.insertion import InsertionConstraint, selection_matrix
    from cjik.constraints.opening import OpeningConstraint
    from cjik.control.pose import PoseLaw, quaternion_error
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import Task, load_task
    from cjik.model.flippers import Flipper
    from cjik.model.limits import JointLimits, limit_profiles
    from cjik.model.robot import Robot, load_robot
    from cjik.safety.supervisor import Supervisor, SupervisorOptions
    from cjik.sim.disturbances import Disturbance
    from cjik.sim.faults import Faults, Stall
    from cjik.sim.log import RunLog
    from cjik.sim.loop import ClosedLoop
    from cjik.sim.options import SimOptions
    from cjik.sim.scene import ConveyorSpec, Scene, build_scene
    from cjik.solvers import (
        ConstrainedJacobianSolver,
        QPSolver,
        Solution,
        Solver,
        Status,
        available_solvers,
        make_solver,
        register_solver,
    )
    from cjik.solvers.backends import available_backends
    from cjik.teleop.controller import Teleop, TeleopOptions
