"""cjik's exception types, all derived from :class:`CjikError`.

cjik re-raises the failures of the libraries it wraps (Pinocchio, MuJoCo, the QP
backends) as its own types, so a caller needs to catch only ``CjikError``.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(word: object, choices: Iterable[str]) -> str:
    """`` — did you mean 'x'?`` for the closest of ``choices`` to a misspelt ``word``
    (:func:`difflib.get_close_matches`), or ``""`` when none is close."""
    if not isinstance(word, str):
        return ""
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" — did you mean {close[0]!r}?" if close else ""


class CjikError(Exception):
    """Root of every error cjik raises on purpose."""


class InvalidInputError(CjikError, ValueError):
    """A number, array shape or option is not acceptable (NaN/inf, wrong shape, dt <= 0...)."""


class UnknownNameError(CjikError, LookupError):
    """A body, frame, joint, robot, solver or backend name that does not exist.

    The message is ``unknown <kind> 'name'; valid names: a, b`` and then the ``hint``:
    after ``"; "`` when it is a clause (``"or give the path of an MJCF file"``), after
    ``". "`` when it is a sentence of its own (it starts with a capital letter).
    """

    def __init__(self, kind: str, name: object, valid: Iterable[str], hint: str = "") -> None:
        self.kind = kind
        self.name = name
        self.valid = sorted(valid)
        message = f"unknown {kind} {name!r}; valid names: {', '.join(self.valid) or '(none)'}"
        if hint:
            message += f"{'. ' if hint[0].isupper() else '; '}{hint}"
        super().__init__(message)

    def __str__(self) -> str:  # LookupError would otherwise quote the message
        return str(self.args[0])


class SolverNotFound(UnknownNameError):
    """``make_solver`` was given a name that is not registered."""


class BackendNotFound(UnknownNameError):
    """A QP backend that qpsolvers does not know or that is not installed."""


class ConstraintDefinitionError(CjikError, ValueError):
    """A constraint that cannot be built: empty or rank-deficient H, bad axes, bad point."""


class FlipperRangeError(CjikError, ValueError):
    """A flipper angle outside [alpha_min, alpha_max], or a height outside [0, l_f]."""


class FlipperSingularityError(FlipperRangeError):
    """sin(alpha) -> 0: the flipper speed that gives a height speed is unbounded (eq. 5)."""


class ModelError(CjikError):
    """A robot model that cannot be loaded or lacks what cjik needs."""


class TaskFileError(CjikError):
    """A task file that is missing, not TOML, or has a missing/bad entry."""


class SolverError(CjikError):
    """A solver failed in a way that is not a status (a backend crashed, say)."""


class MissingExtraError(CjikError, ImportError):
    """A part of cjik was used whose optional dependencies are not installed.

    The message names the package that is missing and the extra that installs it
    (``pip install "cjik[sim]"``).
    """

    def __init__(self, package: str, extra: str, what: str) -> None:
        self.package = package
        self.extra = extra
        super().__init__(
            f"{what} needs the Python package '{package}', which is not installed; "
            f'install it with: pip install "cjik[{extra}]"'
        )
