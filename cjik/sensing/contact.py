r"""Contact sensing at the sensor's rate: the observer, the detector and the force at the
opening as one object, and the thresholds' file.

Every torque sample (q_k, q̇_k, τ_k) — the Gen3 reports at 1 kHz — :meth:`ContactSensing.update`

1. runs the momentum observer, r_k → τ_ext (:class:`cjik.sensing.MomentumObserver`);
2. runs the hysteresis detector on |r_k − o| (:class:`cjik.sensing.ContactDetector`), and
   notes the sample where a detection begins (a *rising* edge);

and :meth:`ContactSensing.estimate` maps r through the link's point in the plate
(:class:`cjik.sensing.LateralForceEstimator`, f = (J_{p,S}ᵀ P)^† r): the lateral force the
rim puts on the link, which points *away* from the rim, and its direction in the plate.

The plate is the controller's: its centre is the insertion constraint's opening o (the one
the controller believes), its normal n the link axis at the engagement (F_r's z axis at
t = 0, R_ref e_z; the scene builds its plate the same way), u world x projected on it
(:func:`cjik.sensing.plate_frame`). The link's point in the plate is where F_r's z axis
(through F_r's origin on the inserted body) crosses that plane — it slides along the
link as the arm moves through the opening.

Thresholds come from a free-motion run (:func:`cjik.sensing.calibrate`); they are kept in a
small JSON file (:func:`save_thresholds`, :func:`load_thresholds`) that ``cjik
calibrate-contact TASK`` writes and a task file's ``[sensing] thresholds`` names.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cjik.constraints.clearance import Clearance
from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.model.robot import Robot
from cjik.sensing.detector import ContactDetector, Thresholds
from cjik.sensing.force import LateralForce, LateralForceEstimator, plate_frame
from cjik.sensing.observer import RULES, MomentumObserver
from cjik.validation import as_period, as_positive

#: the thresholds file's format tag
THRESHOLDS_FORMAT = "cjik-contact-thresholds/1"


@dataclass(frozen=True)
class SensingOptions:
    """How contact sensing runs (a task file's ``[sensing]`` table, its sensing part).

    Attributes:
        enabled: sensing on.
        gain: the observer's K_O [1/s] (the residual's bandwidth; its lag is 1/K_O).
        margin: on = margin × the calibration run's peak |r − o| (≥ 1).
        release: off = release × on, in [0, 1) (the hysteresis).
        floor: the smallest threshold per joint [N·m]: without sensor noise (an ideal
            simulation) the calibrated peaks are round-off, 1e-4 N·m, and any model error
            would trigger.
        offset_time: T [s] of the detector's offset tracking (None: the calibrated offset
            stays; tens of seconds take up a sensor's drift).
        rule: the observer's integration rule ("trapezoid", or "euler").
        estimate_gain: K_E [1/s] of the residual the force estimate uses (the observer's
            faster low-pass: :mod:`cjik.sensing.observer`, **Two bandwidths**).
        thresholds: a thresholds file (``cjik calibrate-contact``), relative to the task
            file; None: calibrate on the task's own contact-free run before the run.
    """

    enabled: bool = False
    gain: float = 50.0
    margin: float = 1.5
    release: float = 0.5
    floor: float = 0.05
    offset_time: float | None = 30.0
    rule: str = "trapezoid"
    estimate_gain: float = 800.0
    thresholds: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise InvalidInputError(f"sensing enabled must be true or false, got {self.enabled!r}")
        as_positive(self.gain, "sensing gain")
        margin = as_positive(self.margin, "sensing margin")
        if margin < 1.0:
            raise InvalidInputError(f"sensing margin must be >= 1, got {margin}")
        release = as_positive(self.release, "sensing release", allow_zero=True)
        if release >= 1.0:
            raise InvalidInputError(f"sensing release must be in [0, 1), got {release}")
        as_positive(self.floor, "sensing floor", allow_zero=True)
        as_positive(self.estimate_gain, "sensing estimate_gain")
        if self.offset_time is not None:
            as_positive(self.offset_time, "sensing offset_time")
        if self.rule not in RULES:
            raise InvalidInputError(
                f"sensing rule must be one of {', '.join(RULES)}, got {self.rule!r}"
            )


class ContactSensing:
    """The observer, the detector and the lateral force at the opening (module docstring).

    Args:
        robot: the controller's robot model.
        constraint: the insertion constraint (its opening and engagement give the plate).
        thresholds: the detector's thresholds (one per measured joint).
        dt: the sensor's sample period [s].
        gain: K_O [1/s]; rule: the observer's rule; joints: the measured joints (default:
            the arm's ``joint_<k>``); estimate_gain: K_E [1/s] of the estimate's residual.
        offset_time: the detector's offset tracking [s] (None: off).
        radius: the link's radius at the opening [m] (the force is taken on its surface).
        clearance: the controller's clearance model
            (:class:`cjik.constraints.clearance.Clearance`): its capsules, where each comes
            nearest the rim, are the candidate places of a contact (:meth:`estimate`; None:
            the inserted link's axis in the plate).

    Attributes:
        observer, detector: the parts; contact: a contact is detected now; rising: the last
        update began a detection; detections: the times [s] where detections began.
    """

    def __init__(
        self,
        robot: Robot,
        constraint: InsertionConstraint,
        thresholds: Thresholds,
        dt: float,
        *,
        gain: float = 50.0,
        rule: str = "trapezoid",
        joints: list[str] | tuple[str, ...] | None = None,
        offset_time: float | None = None,
        radius: float = 0.0,
        clearance: Clearance | None = None,
        estimate_gain: float = 800.0,
    ) -> None:
        self.robot = robot
        self.constraint = constraint
        self.dt = as_period(dt, "sensing dt")
        self.observer = MomentumObserver(
            robot, gain, self.dt, joints, rule=rule, estimate_gain=estimate_gain
        )
        if not isinstance(thresholds, Thresholds) or thresholds.size != len(self.observer.joints):
            raise InvalidInputError(
                f"contact thresholds must be a cjik.sensing.Thresholds for the "
                f"{len(self.observer.joints)} measured joints"
            )
        self.detector = ContactDetector(
            thresholds, offset_time=offset_time, dt=None if offset_time is None else self.dt
        )
        self.radius = as_positive(radius, "link radius", allow_zero=True)
        #: samples after a reset that the detector leaves out: 5 / K_O (the observer's start
        #: transient; the calibration leaves the same out)
        self.settle = settle_samples(float(np.min(self.observer.gain)), self.dt)
        self.clearance = clearance
        self.capsules = () if clearance is None else tuple(clearance.capsules)
        self._estimators: list[LateralForceEstimator] | None = None
        self._by_body: dict[str, LateralForceEstimator] = {}  # (place_error)
        self._data = robot.model.createData()
        self._near: tuple = ()
        #: how much farther from the rim than the nearest capsule (in the controller's
        #: clearance model) a capsule may be and still be a candidate place [m] (estimate)
        self.candidate_margin = 0.005
        #: after :meth:`estimate` with a clearance model: the direction in the plate that
        #: opens the gap at the chosen place (world, unit), or None
        self.away: np.ndarray | None = None
        self._version = -1
        self.contact = False
        self.rising = False
        self.detections: list[float] = []
        self._started = False

    @classmethod
    def from_options(
        cls,
        robot: Robot,
        constraint: InsertionConstraint,
        thresholds: Thresholds,
        dt: float,
        options: SensingOptions,
        radius: float = 0.0,
        clearance: Clearance | None = None,
    ) -> ContactSensing:
        return cls(
            robot, constraint, thresholds, dt, gain=options.gain, rule=options.rule,
            offset_time=options.offset_time, radius=radius, clearance=clearance,
            estimate_gain=options.estimate_gain,
        )  # fmt: skip

    @property
    def joints(self) -> tuple[str, ...]:
        return self.observer.joints

    @property
    def residual(self) -> np.ndarray:
        return self.observer.residual

    @property
    def external(self) -> np.ndarray:
        """The external torque on the measured joints as the residual sees it [N·m]: r less
        the detector's free-motion offset (a sensor bias is in r)."""
        return self.observer.residual - self.detector.offset

    def reset(self) -> None:
        """Back to no contact; the observer restarts at the next :meth:`update`."""
        self.detector.reset()
        self.contact = self.rising = False
        self.detections = []
        self._started = False

    def update(self, q: npt.ArrayLike, qdot: npt.ArrayLike, tau: npt.ArrayLike, t: float) -> bool:
        """One torque sample: τ (the measured joints', N·m) held over the interval that
        ends at (q, q̇) at time t [s]; True while a contact is detected.

        The first sample after :meth:`reset` starts the observer (at the calibrated
        offset) and the next :attr:`settle` samples (5 / K_O) detect nothing. Raises InvalidInputError for non-finite or wrongly shaped inputs."""
        if not self._started:
            # from the free-motion offset, not from 0: an offset of a few tenths of N·m
            # would otherwise be a detection while r settles
            self.observer.reset(q, qdot, residual=self.detector.offset)
            self._started = True
            self.rising = False
            return self.contact
        r = self.observer.update(q, qdot, tau)
        if self.observer.samples < self.settle:  # the start transient of the observer
            return self.contact
        before = self.contact
        self.contact = self.detector.update(r)
        self.rising = self.contact and not before
        if self.rising:
            self.detections.append(float(t))
        return self.contact

    def place_error(
        self, q: npt.ArrayLike, body: str, point: npt.ArrayLike, residual: npt.ArrayLike
    ) -> float:
        """How badly a force at ``point`` (world [m]) on ``body`` explains ``residual`` (the
        measured joints', N·m) at q: ‖r − A a‖ / ‖r‖ of the least-squares force a there
        (:class:`LateralForceEstimator`); 0 explains all of it, 1 none (a force on the
        forearm, say, has no moment about the wrist's joints)."""
        q = self.robot.check_q(q)
        r = np.asarray(residual, dtype=float)
        size = float(np.linalg.norm(r))
        if size == 0.0:
            return 0.0
        estimator = self._by_body.get(body)
        if estimator is None:
            axes = self.plate()
            estimator = LateralForceEstimator(
                self.robot, body, np.zeros(3), axes[:, 2], self.joints, u=axes[:, 0]
            )
            self._by_body[body] = estimator
        pose = self.robot.placements(q, self._data).oMf[estimator.frame_id]
        local = np.asarray(pose.rotation).T @ (np.asarray(point, dtype=float) - pose.translation)
        return estimator.estimate(q, r, point=local).fit_error / size

    def level(self) -> float:
        """max_i |r_i − o_i| / on_i: above 1 a joint triggers."""
        return float(self.detector.level(self.observer.residual).max())

    def plate(self) -> np.ndarray:
        """The controller's plate axes (columns u, v, n; InvalidInputError before engagement)."""
        rotation = self.constraint.reference_rotation
        if self.constraint.opening is None or rotation is None:
            raise InvalidInputError("contact sensing needs the constraint engaged (the plate)")
        return plate_frame(np.asarray(rotation)[:, 2])

    def estimate(self, q: npt.ArrayLike) -> LateralForce:
        """The lateral force on the arm at the plate from the last residual, at q: the
        observer's faster one, r_E (K_E, default 800/s), less the detector's offset.

        Where the force acts is not measured. With ``capsules`` (the controller's clearance
        model's), each capsule's surface point nearest the rim
        (:meth:`cjik.constraints.clearance.Clearance.closest_each`) is a candidate place;
        the rim touches first where the model puts the arm nearest it, give or take the
        model's error, so the candidates are the capsules whose model clearance is within
        :attr:`candidate_margin` of the smallest, and of those the fit that explains the
        residual r best (the least ‖r − A a‖) is the place, and the estimate is r_E's there.
        (By the fit alone, a residual
        barely above the noise — the first sample of a detection — can be explained as well
        at a place far from the rim: on the paper's task the inserted link, 13 mm from the
        rim in the model, against the forearm's 3.4 mm.) A place outside that margin is
        taken where it explains r better by more than the detection thresholds' norm
        ‖r_on‖ (the unexplained residuals ‖r − A a‖ compared): the model's plate is then off
        by more than the margin (l_f 5 % long: the forearm on the rim while the model puts
        the wrist nearer; the in-margin place left 12.7 N·m unexplained, the forearm
        0.3 N·m), and a residual that strong is not noise. Without capsules: the inserted
        link's axis point in the plate, on a link of radius ``radius``."""
        q = self.robot.check_q(q)
        # both residuals less the detector's offset (a sensor bias is in them): the place is
        # chosen on r (quiet), the force is r_E's there (it follows a short touch)
        offset = self.detector.offset
        r, fast = self.observer.residual - offset, self.observer.fast_residual - offset
        self.away = None
        candidates = self._candidates(q)
        nearest = min((near.distance for near in self._near), default=math.inf)
        near = [
            k
            for k in range(len(candidates))
            if not self._near or self._near[k].distance <= nearest + self.candidate_margin
        ]
        fit = {k: candidates[k][0].estimate(q, r, point=candidates[k][1]) for k in near}
        pick = min(near, key=lambda k: fit[k].fit_error)
        # a place the model puts farther from the rim, where it explains the residual
        # better by more than the detection threshold itself: the model's plate is off (a
        # registration or a kinematic error), and the residual says where the rim is (only
        # sought where the nearest places leave more than that unexplained)
        scale = float(np.linalg.norm(self.detector.thresholds.on))
        if fit[pick].fit_error > scale:
            for k in range(len(candidates)):
                if k not in fit:
                    fit[k] = candidates[k][0].estimate(q, r, point=candidates[k][1])
            anywhere = min(fit, key=lambda k: fit[k].fit_error)
            if fit[anywhere].fit_error < fit[pick].fit_error - scale:
                pick = anywhere
        if self._near:
            self.away = self._in_plate(self._near[pick].direction)
        estimator, point = candidates[pick]
        return estimator.estimate(q, fast, point=point)

    def _in_plate(self, w: np.ndarray) -> np.ndarray | None:
        n = self.plate()[:, 2]
        lateral = np.asarray(w) - (np.asarray(w) @ n) * n
        norm = float(np.linalg.norm(lateral))
        return None if norm < 1e-6 else lateral / norm

    def _candidates(self, q: np.ndarray) -> list[tuple[LateralForceEstimator, np.ndarray]]:
        """(estimator, body-frame point) per candidate contact place (:meth:`estimate`)."""
        c = self.constraint
        if self._estimators is None or self._version != c.version:
            axes = self.plate()
            n, u = axes[:, 2], axes[:, 0]
            if not self.capsules:
                self._estimators = [
                    LateralForceEstimator(
                        self.robot,
                        c.body,
                        c.point,
                        n,
                        self.joints,
                        u=u,
                        radius=self.radius,
                        axis=np.asarray(c.rotation)[:, 2],
                    )  # fmt: skip
                ]
            else:
                self._estimators = [
                    LateralForceEstimator(self.robot, cap.body, cap.start, n, self.joints, u=u)
                    for cap in self.capsules
                ]
            self._version = c.version
        if not self.capsules:
            return [(self._estimators[0], self.point(q))]
        assert self.clearance is not None
        data = self.robot.placements(q, self._data)
        out = []
        self._near = self.clearance.closest_each(q)
        for estimator, near in zip(self._estimators, self._near, strict=True):
            pose = data.oMf[estimator.frame_id]
            local = np.asarray(pose.rotation).T @ (
                near.surface_point - np.asarray(pose.translation)
            )
            out.append((estimator, local))
        return out

    def point(self, q: np.ndarray) -> np.ndarray:
        """The inserted link's point in the plate (its body's frame [m]): where F_r's z
        axis crosses the plane through the believed opening normal to n."""
        c = self.constraint
        assert c.opening is not None
        n = self.plate()[:, 2]
        pose = c.pose(q)
        axis = np.asarray(pose.rotation)[:, 2]
        along = float(n @ axis)
        if abs(along) < 1e-6:
            raise InvalidInputError("the link axis is parallel to the plate: no crossing")
        s = float(n @ (np.asarray(c.opening) - np.asarray(pose.translation))) / along
        return np.asarray(c.point) + s * np.asarray(c.rotation)[:, 2]


def settle_samples(gain: float, dt: float) -> int:
    """The samples of the observer's start transient, 5 / K_O (r reaches 99.3 % of a step
    of τ_ext): what a detector and a calibration leave out after a reset."""
    return int(math.ceil(5.0 / (gain * dt)))


def save_thresholds(path: str | Path, thresholds: Thresholds, **about: Any) -> Path:
    """Write ``thresholds`` (and ``about``: what they were calibrated on) as JSON."""
    path = Path(path)
    record = {
        "format": THRESHOLDS_FORMAT,
        **{k: v for k, v in about.items()},
        "on": thresholds.on.tolist(),
        "off": thresholds.off.tolist(),
        "offset": thresholds.offset.tolist(),
        "peak": [None if math.isnan(x) else x for x in thresholds.peak.tolist()],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def load_thresholds(path: str | Path) -> tuple[Thresholds, dict[str, Any]]:
    """(thresholds, the rest of the record) from a file of :func:`save_thresholds`.

    Raises:
        InvalidInputError: no such file, not JSON, not a thresholds file, bad values.
    """
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except OSError as exc:
        raise InvalidInputError(f"cannot read contact thresholds {path}: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"{path}: not JSON ({exc.msg}, line {exc.lineno})") from exc
    if not isinstance(record, dict) or record.get("format") != THRESHOLDS_FORMAT:
        raise InvalidInputError(f"{path}: not a cjik contact thresholds file ({THRESHOLDS_FORMAT})")
    try:
        peak = [math.nan if x is None else x for x in record.get("peak", [])]
        thresholds = Thresholds(
            on=record["on"], off=record["off"], offset=record["offset"], peak=peak
        )
    except KeyError as exc:
        raise InvalidInputError(f"{path}: contact thresholds without {exc.args[0]!r}") from exc
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{path}: bad contact thresholds ({exc})") from exc
    rest = {k: v for k, v in record.items() if k not in ("format", "on", "off", "offset", "peak")}
    return thresholds, rest
