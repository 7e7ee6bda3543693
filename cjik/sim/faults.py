r"""Faults a real ROSI + Gen3 sees, injected into the closed loop (:mod:`cjik.sim.loop`).

Each fault is a :class:`cjik.sim.loop.Disturbance` (it acts on what the controller reads,
on what reaches the drives, or on what the drives execute) or a setting of the loop;
:class:`Faults` gathers them as one validated record (the task file's ``[faults]``
table) and :meth:`Faults.apply` turns it into the loop's pieces. The faults that
already live in :class:`cjik.sim.options.SimOptions` (the ``[sim]`` table) are encoder noise σ
per joint, command delay in whole control periods and a first-order tracking lag
(per joint allowed).

- **Dropped control cycles** (:class:`DroppedCycles`): each period, with probability p,
  the command never reaches the drives, which hold the last one they got (sample and
  hold).
- **Stalled joint** (:class:`StalledJoint`): from t_s on, joint j executes a fraction
  f of its command, θ̇_exec,j = f θ̇_cmd,j (f = 0: a seized drive; its position servo
  then holds the joint where it stopped).
- **Flipper track slip** (:class:`FlipperSlip`): the tracks slip on the ground, so the
  chassis height changes by (1 − s) of what l_f cos α predicts, ḣ_true = (1 − s) ḣ_cmd.
  The controller reads α from the flipper encoders and computes h = l_f cos α, so by
  default it does not see the slip: h_meas = h_true + s ∫ḣ_cmd dt (``observed=True``: a
  height sensor, h_meas = h_true).
- **Model error** (:func:`perturbed_robot`): the controller's robot is built from a
  perturbed MJCF (the arm's link offsets scaled by ``link_scale``, l_f by
  ``flipper_scale``) while the scene keeps the true robot. An error in l_f also changes
  the flipper mapping (:class:`FlipperLengthError`): with l_f' = σ l_f the controller
  reads h_meas = l_f' cos α = σ h_true and, commanding ḣ, turns the flippers at
  α̇ = −ḣ/(l_f' sin α), so the chassis moves at ḣ_true = ḣ_cmd / σ. The controller
  registers the opening where its own model puts the link at t = 0
  (:class:`RegisterOpening`: the arm was inserted, then the constraint engaged).
- **Opening off its position** (:class:`OpeningError`): the controller believes the
  opening's centre is at o + δ; the scene's plate stays at o.
- **Control rate lower than planned** (``rate``): the loop runs at ``rate`` while the
  solver is still told dt = 1/planned_rate (:class:`cjik.sim.loop.ClosedLoop`'s
  ``planned_rate``).

Every fault that draws random numbers is seeded (``seed``), so a run is repeatable.
"""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from cjik.exceptions import InvalidInputError, ModelError
from cjik.model.limits import PROFILES
from cjik.model.robot import Robot
from cjik.sim.disturbances import Disturbance, Loop
from cjik.validation import as_positive, as_vector

#: Frames an opening error can be given in: world axes, or the plate's (u, v, n).
OPENING_FRAMES = ("world", "plate")
ARM_ROOT = "base_link"  #: the arm's mount: the bodies below it are the arm's links


# -- disturbances ----------------------------------------------------------------------
class DroppedCycles(Disturbance):
    """With probability p per control period, the drives keep their last command.

    Args:
        probability: p ∈ [0, 1).
        seed: seed of the generator (one draw per period, so runs are repeatable).
    """

    def __init__(self, probability: float, seed: int = 0) -> None:
        p = as_positive(probability, "drop probability", allow_zero=True)
        if p >= 1.0:
            raise InvalidInputError(f"drop probability must be in [0, 1), got {probability!r}")
        self.probability = p
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.held: np.ndarray | None = None
        self.dropped: list[int] = []  # the control steps whose command was lost

    def reset(self, loop: Loop) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.held = np.zeros(loop.robot.nv)  # the drives start at rest
        self.dropped = []

    def command(self, k: int, qdot: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        assert self.held is not None
        if self.rng.random() < self.probability:
            self.dropped.append(k)
            return self.held
        self.held = qdot
        return qdot


class StalledJoint(Disturbance):
    """From t_s on, one joint executes a fraction f of its command (f = 0: stalled).

    Args:
        index: velocity index of the joint.
        time: t_s [s], measured from the first control step.
        fraction: f ∈ [0, 1].
    """

    def __init__(self, index: int, time: float = 0.0, fraction: float = 0.0) -> None:
        self.index = int(index)
        self.time = as_positive(time, "stall time", allow_zero=True)
        self.fraction = as_positive(fraction, "stall fraction", allow_zero=True)
        if self.fraction > 1.0:
            raise InvalidInputError(f"stall fraction must be in [0, 1], got {fraction!r}")
        self.clock = 0.0

    def reset(self, loop: Loop) -> None:
        if not 0 <= self.index < loop.robot.nv:
            raise InvalidInputError(f"stalled joint index {self.index} is not a joint")
        self.clock = 0.0

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        stalled = self.clock >= self.time - 1e-12  # the step that starts at or after t_s
        self.clock += dt
        if not stalled:
            return qdot
        out = qdot.copy()
        out[self.index] *= self.fraction
        return out


class FlipperSlip(Disturbance):
    """Track slip: ḣ_true = (1 − s) ḣ_cmd; unobserved by default (module docstring).

    Args:
        slip: s ∈ [0, 1).
        observed: the controller measures the true height (True) or l_f cos α (False).
    """

    def __init__(self, slip: float, observed: bool = False) -> None:
        self.slip = as_positive(slip, "slip", allow_zero=True)
        if self.slip >= 1.0:
            raise InvalidInputError(f"slip must be in [0, 1), got {slip!r}")
        self.observed = bool(observed)
        self.index = -1
        self.lost = 0.0  # [m] s ∫ḣ_cmd dt: height the encoders report but the chassis lacks

    def reset(self, loop: Loop) -> None:
        if loop.robot.flipper_index is None:
            raise InvalidInputError("flipper slip needs a robot with the flipper_height joint")
        self.index = int(loop.robot.flipper_index)
        self.lost = 0.0

    def measure(self, k: int, q: np.ndarray) -> np.ndarray:
        if self.observed or self.lost == 0.0:
            return q
        out = q.copy()
        out[self.index] += self.lost
        return out

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        out = qdot.copy()
        out[self.index] *= 1.0 - self.slip
        self.lost += self.slip * qdot[self.index] * dt
        return out


class FlipperLengthError(Disturbance):
    """The controller's l_f' = σ l_f: it reads σ h and its ḣ moves the chassis at ḣ / σ."""

    def __init__(self, ratio: float) -> None:
        self.ratio = as_positive(ratio, "flipper scale")
        self.index = -1

    def reset(self, loop: Loop) -> None:
        if loop.robot.flipper_index is None:
            raise InvalidInputError("a flipper length error needs the flipper_height joint")
        self.index = int(loop.robot.flipper_index)

    def measure(self, k: int, q: np.ndarray) -> np.ndarray:
        out = q.copy()
        out[self.index] *= self.ratio
        return out

    def actuate(self, dt: float, qdot: np.ndarray) -> np.ndarray:
        out = qdot.copy()
        out[self.index] /= self.ratio
        return out


class OpeningError(Disturbance):
    """The controller believes the opening's centre is at o + δ (world axes [m])."""

    def __init__(self, offset: npt.ArrayLike) -> None:
        self.offset = as_vector(offset, 3, "opening error")

    def opening(self, centre: np.ndarray, q: np.ndarray) -> np.ndarray:
        return centre + self.offset


class RegisterOpening(Disturbance):
    r"""The controller registers the opening on its own model's link axis at t = 0.

    With o the true centre and F_r (p_r, R_r) the insertion frame of the controller's
    model at the first measurement, the believed centre is o's projection on the
    model's link axis, o' = o + R_r [e_x e_y] [e_x e_y]ᵀ R_rᵀ (p_r − o): the controller
    starts with zero lateral error, as it would after inserting the arm and then
    engaging. Put it before :class:`OpeningError` to add a δ to the registration.
    """

    def __init__(self) -> None:
        self.loop: Loop | None = None

    def reset(self, loop: Loop) -> None:
        self.loop = loop

    def opening(self, centre: np.ndarray, q: np.ndarray) -> np.ndarray:
        assert self.loop is not None
        c = self.loop.constraint
        c.engage(q, opening=centre)
        d = c.offset(q)[:3]  # R_rᵀ (p_r − o); a sliding F_r moves to its closest point first
        return centre + c.pose(q).rotation[:, :2] @ d[:2]


# -- model error -----------------------------------------------------------------------
def perturbed_mjcf(
    source: str | Path, link_scale: float = 1.0, flipper_scale: float = 1.0, root: str = ARM_ROOT
) -> str:
    """MJCF text of ``source`` with the arm's link offsets and l_f scaled.

    Every body and site strictly below ``root`` gets ``pos`` × link_scale (the link
    lengths of a serial chain are its bodies' offsets); the ``flipper_length`` numeric
    and the flipper_height range [0, l_f] get × flipper_scale. Edited as XML text
    (ElementTree), so Pinocchio and MuJoCo both read exactly the file they always do.

    Raises:
        ModelError: the file cannot be read or has no body ``root``.
    """
    link_scale = as_positive(link_scale, "link_scale")
    flipper_scale = as_positive(flipper_scale, "flipper_scale")
    try:
        tree = ET.parse(source)
    except (OSError, ET.ParseError) as exc:
        raise ModelError(f"cannot read MJCF {source}: {exc}") from exc
    top = tree.getroot()
    base = top.find(f".//body[@name='{root}']")
    if base is None:
        raise ModelError(f"{Path(source).name}: no body {root!r} to scale the links below")
    for element in base.iter():
        if element is not base and element.tag in ("body", "site") and "pos" in element.attrib:
            pos = np.array(element.get("pos", "0 0 0").split(), dtype=float)
            element.set("pos", " ".join(repr(float(x)) for x in link_scale * pos))
    if flipper_scale != 1.0:
        numeric = top.find(".//custom/numeric[@name='flipper_length']")
        joint = top.find(".//joint[@name='flipper_height']")
        if numeric is None or joint is None:
            raise ModelError(f"{Path(source).name}: no flipper to change l_f of")
        length = float(numeric.get("data", "nan")) * flipper_scale
        numeric.set("data", repr(length))
        lo, hi = (float(x) for x in joint.get("range", "0 0").split())
        joint.set("range", f"{lo * flipper_scale!r} {hi * flipper_scale!r}")
    return ET.tostring(top, encoding="unicode")


def perturbed_robot(robot: Robot, link_scale: float = 1.0, flipper_scale: float = 1.0) -> Robot:
    """The controller's robot: ``robot``'s MJCF with scaled links and l_f (:func:`perturbed_mjcf`).

    The text goes to a temporary file (both libraries load from a path; the shipped
    MJCF uses no asset files), removed once both have read it.
    """
    text = perturbed_mjcf(robot.mjcf_path, link_scale, flipper_scale)
    fd, name = tempfile.mkstemp(prefix=f"{robot.mjcf_path.stem}_perturbed_", suffix=".xml")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        named = robot.limits.profile in PROFILES  # (a hand-made record: the model's may differ)
        limits = robot.limits.profile if named else robot.limits
        return Robot(name, robot.ee_site, name=f"{robot.name} (perturbed)", limits=limits)
    finally:
        Path(name).unlink(missing_ok=True)


# -- the record of a task's faults -------------------------------------------------------
@dataclass(frozen=True)
class Stall:
    """A joint whose drive stops following: from ``time`` [s] it executes ``fraction``."""

    joint: str
    time: float = 0.0
    fraction: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.joint, str) or not self.joint:
            raise InvalidInputError(f"stall joint must be a joint name, got {self.joint!r}")
        as_positive(self.time, "stall time", allow_zero=True)
        if not 0.0 <= as_positive(self.fraction, "stall fraction", allow_zero=True) <= 1.0:
            raise InvalidInputError(f"stall fraction must be in [0, 1], got {self.fraction!r}")


@dataclass(frozen=True)
class Faults:
    """The faults of one run beyond :class:`cjik.sim.options.SimOptions` (module docstring).

    Attributes:
        drop: probability p ∈ [0, 1) that a control cycle's command is lost.
        stall: a stalled joint, or None.
        slip: flipper track slip s ∈ [0, 1); slip_observed: a height sensor sees it.
        link_scale, flipper_scale: model error of the controller's robot (1 = none).
        opening_error: δ [m] of the believed opening centre, in ``opening_frame`` axes
            ("world", or "plate": the plate's in-plane u, v and normal n).
        rate: the control rate the loop really runs at [Hz] (None: as planned).
        seed: seed of the random faults (drops).
        extra: more :class:`cjik.sim.loop.Disturbance` objects, appended (not compared).
    """

    drop: float = 0.0
    stall: Stall | None = None
    slip: float = 0.0
    slip_observed: bool = False
    link_scale: float = 1.0
    flipper_scale: float = 1.0
    opening_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    opening_frame: str = "world"
    rate: float | None = None
    seed: int = 0
    extra: tuple[Disturbance, ...] = field(default=(), compare=False, repr=False)

    def __post_init__(self) -> None:
        drop = as_positive(self.drop, "drop", allow_zero=True)
        if drop >= 1.0:
            raise InvalidInputError(f"drop must be a probability in [0, 1), got {self.drop!r}")
        slip = as_positive(self.slip, "slip", allow_zero=True)
        if slip >= 1.0:
            raise InvalidInputError(f"slip must be in [0, 1), got {self.slip!r}")
        for name in ("link_scale", "flipper_scale"):
            value = as_positive(getattr(self, name), name)
            if not 0.5 <= value <= 2.0:  # beyond that it is another robot, not an error
                raise InvalidInputError(f"{name} must be in [0.5, 2], got {value!r}")
        as_vector(self.opening_error, 3, "opening_error")
        if self.opening_frame not in OPENING_FRAMES:
            raise InvalidInputError(
                f"opening_frame must be one of {', '.join(OPENING_FRAMES)}, "
                f"got {self.opening_frame!r}"
            )
        if self.rate is not None:
            as_positive(self.rate, "rate")
        if self.stall is not None and not isinstance(self.stall, Stall):
            raise InvalidInputError("stall must be a cjik.sim.faults.Stall")

    @property
    def model_error(self) -> bool:
        return self.link_scale != 1.0 or self.flipper_scale != 1.0

    @property
    def any(self) -> bool:
        return self != Faults(seed=self.seed) or bool(self.extra)

    def controller_robot(self, robot: Robot) -> Robot:
        """The robot the controller uses: ``robot`` or its perturbed copy (model error)."""
        if not self.model_error:
            return robot
        return perturbed_robot(robot, self.link_scale, self.flipper_scale)

    def disturbances(self, controller: Robot, plate_axes: np.ndarray) -> list[Disturbance]:
        """The loop's disturbances for these faults (after SimOptions' built-in ones).

        Args:
            controller: the controller's robot (joint names, flipper).
            plate_axes: columns u, v, n of the scene's plate (for ``opening_frame="plate"``).

        Raises:
            InvalidInputError: the stalled joint or the flipper does not exist.
        """
        out: list[Disturbance] = []
        if self.model_error:
            out.append(RegisterOpening())
            if self.flipper_scale != 1.0:
                out.append(FlipperLengthError(self.flipper_scale))
        delta = np.asarray(self.opening_error, dtype=float)
        if np.any(delta != 0.0):
            out.append(OpeningError(plate_axes @ delta if self.opening_frame == "plate" else delta))
        if self.drop > 0.0:
            out.append(DroppedCycles(self.drop, self.seed))
        if self.stall is not None:
            if self.stall.joint not in controller.joint_names:
                raise InvalidInputError(
                    f"stall joint {self.stall.joint!r} is not a joint; valid names: "
                    f"{', '.join(controller.joint_names)}"
                )
            index = controller.joint_names.index(self.stall.joint)
            out.append(StalledJoint(index, self.stall.time, self.stall.fraction))
        if self.slip > 0.0:
            out.append(FlipperSlip(self.slip, self.slip_observed))
        out.extend(self.extra)
        return out

    def describe(self) -> str:
        """A short human-readable list of the faults ("" for none)."""
        parts = []
        if self.drop:
            parts.append(f"drop {100 * self.drop:g} %")
        if self.stall is not None:
            s = self.stall
            what = "stalled" if s.fraction == 0.0 else f"at {100 * s.fraction:g} %"
            parts.append(f"{s.joint} {what} from {s.time:g} s")
        if self.slip:
            parts.append(
                f"slip {100 * self.slip:g} %" + (" (observed)" if self.slip_observed else "")
            )
        if self.link_scale != 1.0:
            parts.append(f"links ×{self.link_scale:g}")
        if self.flipper_scale != 1.0:
            parts.append(f"l_f ×{self.flipper_scale:g}")
        if any(self.opening_error):
            mm = ", ".join(f"{1e3 * x:g}" for x in self.opening_error)
            parts.append(f"opening off [{mm}] mm ({self.opening_frame})")
        if self.rate is not None:
            parts.append(f"rate {self.rate:g} Hz")
        return ", ".join(parts)


def describe_sim(noise: object, delay: int, lag: object) -> str:
    """The SimOptions faults in the words of :meth:`Faults.describe`."""
    parts = []
    noise_arr = np.atleast_1d(np.asarray(noise, dtype=float))
    if np.any(noise_arr > 0):
        parts.append(f"noise σ {_mrad(noise_arr)} mrad")
    if delay:
        parts.append(f"delay {delay} period{'s' if delay > 1 else ''}")
    lag_arr = np.atleast_1d(np.asarray(lag, dtype=float))
    if np.any(lag_arr > 0):
        parts.append(f"lag τ {_ms(lag_arr)} ms")
    return ", ".join(parts)


def _mrad(values: np.ndarray) -> str:
    if values.size == 1 or np.ptp(values) == 0:
        return f"{1e3 * float(values[0]):g}"
    return "[" + ", ".join(f"{1e3 * v:g}" for v in values) + "]"


def _ms(values: np.ndarray) -> str:
    return _mrad(values)


__all__ = [
    "ARM_ROOT",
    "DroppedCycles",
    "Faults",
    "FlipperLengthError",
    "FlipperSlip",
    "OPENING_FRAMES",
    "OpeningError",
    "RegisterOpening",
    "Stall",
    "StalledJoint",
    "describe_sim",
    "perturbed_mjcf",
    "perturbed_robot",
]
