"""Solver registry: ``make_solver(name, robot, constraint, **options)``.

Registered names: ``"cj"`` (constrained Jacobian, null-space variant), ``"cj-paper"``
(the paper's eq. 12 literally) and ``"qp"`` (hard-constraint QP with limits).
Register your own with :func:`register_solver`.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError, SolverNotFound
from cjik.model.robot import Robot
from cjik.solvers.base import Attempt, Solution, Solver, Status, Step
from cjik.solvers.cj import ConstrainedJacobianSolver
from cjik.solvers.qp import QPSolver

SolverFactory = Callable[..., Solver]
_REGISTRY: dict[str, SolverFactory] = {}


def register_solver(name: str, factory: SolverFactory, *, overwrite: bool = False) -> None:
    """Register ``factory(robot, constraint, **options) -> Solver`` under ``name``."""
    if not isinstance(name, str) or not name:
        raise InvalidInputError("a solver name must be a non-empty string")
    if not callable(factory):
        raise InvalidInputError(f"solver factory for {name!r} is not callable")
    if name in _REGISTRY and not overwrite:
        raise InvalidInputError(f"solver {name!r} is already registered (pass overwrite=True)")
    _REGISTRY[name] = factory


def available_solvers() -> tuple[str, ...]:
    """Names accepted by :func:`make_solver`."""
    return tuple(_REGISTRY)


def make_solver(
    name: str, robot: Robot, constraint: InsertionConstraint, **options: object
) -> Solver:
    """Build the solver registered as ``name`` with its options."""
    try:
        factory = _REGISTRY[name]
    except (KeyError, TypeError):
        raise SolverNotFound("solver", name, _REGISTRY) from None
    try:
        solver = factory(robot, constraint, **options)
    except TypeError as exc:  # an option the solver does not take
        raise InvalidInputError(f"solver {name!r}: {exc}") from exc
    solver.name = name
    return solver


register_solver("cj", partial(ConstrainedJacobianSolver, variant="nullspace"))
register_solver("cj-paper", partial(ConstrainedJacobianSolver, variant="paper"))
register_solver("qp", QPSolver)

__all__ = [
    "Attempt",
    "ConstrainedJacobianSolver",
    "QPSolver",
    "Solution",
    "Solver",
    "Status",
    "Step",
    "available_solvers",
    "make_solver",
    "register_solver",
]
