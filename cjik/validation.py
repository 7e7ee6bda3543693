"""Input checks shared by every public entry point: finite numbers, shapes, positive dt."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from cjik.exceptions import InvalidInputError

#: the largest twist component a solver takes [m/s, rad/s]: far beyond any arm, and small
#: enough that no product inside a step overflows (a command of 1e300 is a bug, not a motion)
MAX_TWIST = 1e6
#: the control periods a solver takes [s] (a microsecond to a quarter of an hour)
MIN_DT, MAX_DT = 1e-6, 1e3


def _number(value: object, name: str) -> float:
    """``value`` as a float if it is a real number (not a bool, a string or an array)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise InvalidInputError(f"{name} must be a real number, got {value!r}")
    if isinstance(value, np.complexfloating):
        raise InvalidInputError(f"{name} must be a real number, got {value!r}")
    return float(value)


def all_finite(x: np.ndarray) -> bool:
    """``np.all(np.isfinite(x))`` for a float vector, from the sum of its values first (a
    finite sum means every value is finite; a sum that overflows is settled exactly): a
    control cycle's check of a handful of numbers without NumPy's reduction overhead."""
    return math.isfinite(sum(x.tolist())) or bool(np.all(np.isfinite(x)))


def _real_array(value: npt.ArrayLike, name: str) -> np.ndarray:
    """``value`` as a float array if its entries are real numbers (not bools or strings)."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric: {exc}") from exc
    if raw.dtype.kind == "O":  # mixed Python objects: each must be a real number
        for item in raw.flat:
            _number(item, f"an entry of {name}")
    elif raw.dtype.kind not in "iuf":
        raise InvalidInputError(f"{name} must be numeric (real numbers), got dtype {raw.dtype}")
    try:
        return np.asarray(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric: {exc}") from exc


def as_vector(value: npt.ArrayLike, size: int, name: str) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size`` or raise InvalidInputError
    (booleans, strings and complex numbers are not accepted)."""
    array = _real_array(value, name)
    if array.shape != (size,):
        raise InvalidInputError(f"{name} must have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = np.flatnonzero(~np.isfinite(array)).tolist()
        raise InvalidInputError(f"{name} has non-finite entries at indices {bad}")
    return array


def as_direction(value: npt.ArrayLike, name: str, tol: float = 1e-12) -> np.ndarray:
    """``value`` as a unit 3-vector (a finite 3-vector of norm above ``tol``, normalised) or
    InvalidInputError."""
    vector = as_vector(value, 3, name)
    norm = float(np.linalg.norm(vector))
    if norm < tol:
        raise InvalidInputError(f"{name} must be a nonzero 3-vector, got {vector.tolist()}")
    return vector / norm


def as_matrix(value: npt.ArrayLike, shape: tuple[int | None, int | None], name: str) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array whose shape matches ``shape`` (None: any)."""
    array = _real_array(value, name)
    if array.ndim != 2 or any(
        s is not None and s != a for s, a in zip(shape, array.shape, strict=True)
    ):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise InvalidInputError(f"{name} must have shape {want}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{name} has non-finite entries")
    return array


def as_positive(value: object, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float > 0 (>= 0 with ``allow_zero``) or raise (a bool or
    a string is no number)."""
    number = _number(value, name)
    if not np.isfinite(number) or number < 0 or (number == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidInputError(f"{name} must be finite and {bound}, got {value!r}")
    return number


def as_finite(value: object, name: str) -> float:
    """Return ``value`` as a finite float or raise InvalidInputError."""
    number = _number(value, name)
    if not np.isfinite(number):
        raise InvalidInputError(f"{name} must be finite, got {value!r}")
    return number


def as_twist(value: npt.ArrayLike, name: str = "twist") -> np.ndarray:
    """A finite (6,) twist [v; ω] whose components are within ±``MAX_TWIST``, or raise."""
    twist = as_vector(value, 6, name)
    if not np.all(np.abs(twist) <= MAX_TWIST):
        raise InvalidInputError(
            f"{name} {twist.tolist()} is beyond ±{MAX_TWIST:g} m/s, rad/s: not a physical command"
        )
    return twist


def as_period(value: object, name: str = "dt") -> float:
    """A control period [s] in [``MIN_DT``, ``MAX_DT``], or raise."""
    dt = as_positive(value, name)
    if not MIN_DT <= dt <= MAX_DT:
        raise InvalidInputError(f"{name} must be in [{MIN_DT:g}, {MAX_DT:g}] s, got {value!r}")
    return dt


def read_only(value: npt.ArrayLike) -> np.ndarray:
    """A read-only float copy of ``value`` (state that changes only by being replaced)."""
    array = np.array(value, dtype=float)
    array.setflags(write=False)
    return array
