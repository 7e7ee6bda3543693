r"""Contact detection on the observer's residual: per-joint thresholds with hysteresis.

Joint i is *active* once |r_i − o_i| > on_i and stays active until |r_i − o_i| < off_i
(off_i < on_i: a residual hovering at the threshold does not chatter); a contact is
detected while any joint is active. o is the residual's offset in free motion (a sensor
offset, a model error that does not average out), removed before the comparison.

**Calibration** (:func:`calibrate`) from the residuals of a free-motion run of the task
(no contact): o_i = the run's mean of r_i, on_i = margin × max_t |r_i − o_i|,
off_i = release × on_i. Why the peak and not mean + k σ: the free-motion residual is not
white Gaussian noise. It is the sensor noise low-passed by the observer (its samples are
correlated over 1/K_O) plus model error that follows the motion (friction, inertial
parameters, the integration rule), deterministic and largest where the task is fastest;
k σ says nothing about its largest excursion, and on white noise a 3 σ threshold is
still crossed ~0.3 % of the samples (dozens of times in a 40 s run at 1 kHz). The
peak bounds the whole calibration run by construction, and the margin covers what
another run adds (the peak of Gaussian noise grows only like σ √(2 ln N)). The
calibration run must be at least as fast as the task it guards.

**Offset tracking** (optional, ``offset_time`` T [s]): while no joint is active the
offset follows the residual through a first-order filter of time constant T,
o ← o + (Δt / T)(r − o), and it is frozen during a contact; that takes up a slow drift
of the sensors (temperature) but also a contact force that builds up over much more
than T, so T must be long against any contact's rise (tens of seconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from cjik.exceptions import InvalidInputError
from cjik.validation import as_matrix, as_period, as_positive, as_vector


@dataclass(frozen=True)
class Thresholds:
    """Per-joint detection thresholds [N·m] and the free-motion offset [N·m].

    Attributes:
        on: a joint becomes active above it (> 0).
        off: and inactive below it (0 ≤ off < on).
        offset: the residual's free-motion offset o, removed before the comparison.
        peak: the calibration run's largest |r − o| per joint (NaN if not calibrated).
    """

    on: np.ndarray
    off: np.ndarray
    offset: np.ndarray
    peak: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        on = np.atleast_1d(np.asarray(self.on, dtype=float))
        n = on.size
        on = as_vector(on, n, "thresholds on")
        off = as_vector(np.atleast_1d(np.asarray(self.off, dtype=float)), n, "thresholds off")
        offset = as_vector(
            np.atleast_1d(np.asarray(self.offset, dtype=float)), n, "thresholds offset"
        )
        peak = np.atleast_1d(np.asarray(self.peak, dtype=float))
        peak = np.full(n, np.nan) if peak.size == 0 else as_vector(peak, n, "thresholds peak")
        if n == 0 or not np.all(on > 0):
            raise InvalidInputError(f"thresholds on must be > 0 per joint, got {on.tolist()}")
        if not np.all((off >= 0) & (off < on)):
            raise InvalidInputError(
                f"thresholds off must be in [0, on) per joint, got off {off.tolist()}, "
                f"on {on.tolist()}"
            )
        for name, value in (("on", on), ("off", off), ("offset", offset), ("peak", peak)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def size(self) -> int:
        return int(self.on.size)


def calibrate(
    residuals: npt.ArrayLike,
    margin: float = 1.5,
    *,
    release: float = 0.5,
    skip: int = 0,
    floor: float | npt.ArrayLike = 0.0,
) -> Thresholds:
    """Thresholds from the residuals of a free-motion run (module docstring).

    Args:
        residuals: r over the run, (N, n) [N·m] (one column per measured joint).
        margin: on = margin × the run's peak |r − o| (≥ 1: the calibration run itself
            never triggers).
        release: off = release × on, in [0, 1).
        skip: leading samples left out (the observer's start transient, a few 1/K_O).
        floor: a lower bound of ``on`` per joint [N·m] (a joint whose residual is ~0).

    Raises:
        InvalidInputError: NaN, a wrong shape, fewer than 2 samples left, margin < 1,
            release outside [0, 1), or a joint whose threshold would be 0 (give ``floor``).
    """
    r = as_matrix(residuals, (None, None), "residuals")
    margin = as_positive(margin, "margin")
    if margin < 1.0:
        raise InvalidInputError(
            f"margin must be >= 1 (the calibration run would trigger), got {margin}"
        )
    release = as_positive(release, "release", allow_zero=True)
    if release >= 1.0:
        raise InvalidInputError(f"release must be in [0, 1), got {release}")
    if isinstance(skip, bool) or not isinstance(skip, (int, np.integer)) or skip < 0:
        raise InvalidInputError(f"skip must be an int >= 0, got {skip!r}")
    r = r[int(skip) :]
    if r.shape[0] < 2 or r.shape[1] < 1:
        raise InvalidInputError(
            f"calibration needs at least 2 samples of at least 1 joint, got {r.shape}"
        )
    floor_values = np.broadcast_to(np.asarray(floor, dtype=float), (r.shape[1],))
    floor_values = as_vector(floor_values, r.shape[1], "floor")
    if np.any(floor_values < 0):
        raise InvalidInputError("floor must be >= 0")
    offset = r.mean(axis=0)
    peak = np.abs(r - offset).max(axis=0)
    on = np.maximum(margin * peak, floor_values)
    if not np.all(on > 0):
        zero = np.flatnonzero(on <= 0).tolist()
        raise InvalidInputError(f"the residual of joints {zero} is 0 over the run: give a floor")
    return Thresholds(on=on, off=release * on, offset=offset, peak=peak)


class ContactDetector:
    """Hysteresis detector on |r − o| per joint (module docstring).

    Args:
        thresholds: from :func:`calibrate`, or a :class:`Thresholds` of your own.
        offset_time: T [s] of the offset tracking (None: the offset stays the calibrated one).
        dt: the sample period [s] (needed with ``offset_time``).

    Attributes:
        active: which joints are above their threshold (hysteresis state), (n,) bool.
        contact: any joint active.
        offset: the offset in use (n,).
        first_detection: the sample index (since :meth:`reset`) of the first detection, or None.
    """

    def __init__(
        self, thresholds: Thresholds, *, offset_time: float | None = None, dt: float | None = None
    ) -> None:
        if not isinstance(thresholds, Thresholds):
            raise InvalidInputError("thresholds must be a cjik.sensing.Thresholds (calibrate())")
        self.thresholds = thresholds
        self.offset_time = None if offset_time is None else as_positive(offset_time, "offset_time")
        self.dt = None if dt is None else as_period(dt, "detector dt")
        if self.offset_time is not None and self.dt is None:
            raise InvalidInputError("offset tracking (offset_time) needs the sample period dt")
        self.reset()

    def reset(self) -> None:
        """Back to no contact, the calibrated offset."""
        n = self.thresholds.size
        self.active = np.zeros(n, dtype=bool)
        self.offset = np.array(self.thresholds.offset)
        self.samples = 0
        self.first_detection: int | None = None

    @property
    def contact(self) -> bool:
        return bool(self.active.any())

    def level(self, residual: npt.ArrayLike) -> np.ndarray:
        """|r − o| / on per joint: > 1 triggers."""
        r = as_vector(residual, self.thresholds.size, "residual")
        return np.abs(r - self.offset) / self.thresholds.on

    def update(self, residual: npt.ArrayLike) -> bool:
        """Take one residual sample (n,) [N·m]; True while a contact is detected."""
        r = as_vector(residual, self.thresholds.size, "residual")
        excess = np.abs(r - self.offset)
        th = self.thresholds
        self.active = np.where(self.active, excess >= th.off, excess > th.on)
        contact = bool(self.active.any())
        if contact and self.first_detection is None:
            self.first_detection = self.samples
        if not contact and self.offset_time is not None:
            assert self.dt is not None
            self.offset = self.offset + min(self.dt / self.offset_time, 1.0) * (r - self.offset)
        self.samples += 1
        return contact
