"""Input checks shared by every public entry point: finite numbers, shapes, positive dt."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cjik.exceptions import InvalidInputError


def as_vector(value: npt.ArrayLike, size: int, name: str) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size`` or raise InvalidInputError."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a numeric vector of length {size}: {exc}") from exc
    if array.shape != (size,):
        raise InvalidInputError(f"{name} must have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = np.flatnonzero(~np.isfinite(array)).tolist()
        raise InvalidInputError(f"{name} has non-finite entries at indices {bad}")
    return array


def as_matrix(value: npt.ArrayLike, shape: tuple[int | None, int | None], name: str) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array whose shape matches ``shape`` (None: any)."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a numeric matrix: {exc}") from exc
    if array.ndim != 2 or any(
        s is not None and s != a for s, a in zip(shape, array.shape, strict=True)
    ):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise InvalidInputError(f"{name} must have shape {want}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{name} has non-finite entries")
    return array


def as_positive(value: object, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float > 0 (>= 0 with ``allow_zero``) or raise."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(number) or number < 0 or (number == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidInputError(f"{name} must be finite and {bound}, got {value!r}")
    return number


def as_finite(value: object, name: str) -> float:
    """Return ``value`` as a finite float or raise InvalidInputError."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(number):
        raise InvalidInputError(f"{name} must be finite, got {value!r}")
    return number


def read_only(value: npt.ArrayLike) -> np.ndarray:
    """A read-only float copy of ``value`` (state that changes only by being replaced)."""
    array = np.array(value, dtype=float)
    array.setflags(write=False)
    return array
