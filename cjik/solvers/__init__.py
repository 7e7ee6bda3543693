"""Solver registry: ``make_solver(name, robot, constraint, **options)``.

Registered names: ``"cj"`` (constrained Jacobian, null-space variant), ``"cj-paper"``
(the paper's eq. 12 literally) and ``"qp"`` (hard-constraint QP with limits).
Register your own with :func:`register_solver`. :func:`make_solver` checks the option
names against :func:`solver_options` (what the factory's signature accepts) and names the
closest valid one for a misspelt option.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable
from functools import partial

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError, SolverNotFound, did_you_mean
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


def _keywords(func: Callable[..., object], skip: int) -> tuple[set[str], bool] | None:
    """The names ``func`` takes by keyword once ``skip`` positional arguments are given,
    and whether it also takes ``**kwargs``; None when its signature cannot be read."""
    try:
        signature = inspect.signature(func)
    except (TypeError, ValueError):
        return None
    names: set[str] = set()
    var_keyword = False
    for p in signature.parameters.values():
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and skip > 0:
            skip -= 1
        elif p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            names.add(p.name)
        elif p.kind is p.VAR_KEYWORD:
            var_keyword = True
    return names, var_keyword


def _factory_keywords(factory: Callable[..., object], skip: int = 2) -> set[str] | None:
    """The keyword options ``factory(robot, constraint, **options)`` accepts, or None.

    Through :func:`functools.partial` (its bound keywords stay accepted: a call may
    override them) and, for a class, along its MRO: an ``__init__`` that takes
    ``**kwargs`` is taken to pass them on to the next ``__init__`` (as cjik's solvers pass
    theirs to :class:`Solver`). None when the accepted names cannot be determined (a
    function taking ``**kwargs``, a signature that cannot be read)."""
    if isinstance(factory, partial):
        inner = _factory_keywords(factory.func, skip + len(factory.args))
        return None if inner is None else inner | set(factory.keywords)
    if not inspect.isclass(factory):
        found = _keywords(factory, skip)
        return None if found is None or found[1] else found[0]
    names: set[str] = set()
    for cls in factory.__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        if cls is object:
            return None  # **kwargs passed on to object: nothing tells what is accepted
        found = _keywords(init, skip + 1)  # + self
        if found is None:
            return None
        names |= found[0]
        if not found[1]:
            return names
    return None


def solver_options(name: str) -> tuple[str, ...] | None:
    """The keyword options the solver registered as ``name`` accepts (sorted), or None when
    its factory's signature does not tell (a factory taking ``**kwargs``).

    Raises:
        SolverNotFound: ``name`` is not registered.
    """
    try:
        factory = _REGISTRY[name]
    except (KeyError, TypeError):
        raise SolverNotFound("solver", name, _REGISTRY) from None
    names = _factory_keywords(factory)
    return None if names is None else tuple(sorted(names))


def unknown_option(option: str, valid: tuple[str, ...]) -> str:
    """``unknown option 'x' — did you mean 'y'? (valid: a, b)``: the problem of an option
    name the solver does not take (for :func:`make_solver` and the task-file reader)."""
    return f"unknown option {option!r}{did_you_mean(option, valid)} (valid: {', '.join(valid)})"


def check_options(name: str, options: Iterable[str]) -> None:
    """Raise for the first of ``options`` the solver ``name`` does not take.

    Raises:
        SolverNotFound: ``name`` is not registered.
        InvalidInputError: ``solver 'cj': unknown option 'onlimit' — did you mean
            'on_limit'? (valid: ...)``.
    """
    valid = solver_options(name)
    if valid is None:
        return
    for option in options:
        if option not in valid:
            raise InvalidInputError(f"solver {name!r}: {unknown_option(option, valid)}")


def make_solver(
    name: str, robot: Robot, constraint: InsertionConstraint, **options: object
) -> Solver:
    """Build the solver registered as ``name`` with its options.

    Raises:
        SolverNotFound: ``name`` is not registered.
        InvalidInputError: an option the solver does not take (checked against
            :func:`solver_options`; for a factory whose options cannot be read, the
            TypeError of the call), or a bad option value.
    """
    check_options(name, options)
    factory = _REGISTRY[name]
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
    "check_options",
    "make_solver",
    "register_solver",
    "solver_options",
]
