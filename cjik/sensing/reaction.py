r"""The reaction to a detected contact: stop following, back the link off the rim, hold —
or re-register the opening where the rim says it is.

The estimated force f (:meth:`cjik.sensing.ContactSensing.estimate`) is what the rim does
to the link: it lies in the plate and points *away from the rim*, towards the free side
of the hole. Moving the link along f̂ = f / |f| takes it off the rim. The controller moves
the link by moving the opening's centre it holds the link axis to: the insertion
constraint's o (the drift-free discrete-time form drives c = H R_rᵀ (p_r − o) to zero, so
the axis follows o), along the plate, at ``speed`` [m/s] — a ramp, not a jump, so the
joint speeds stay small — while the end effector holds the pose the reference had when
the contact was detected (the operator's command is not followed).

Modes (``mode``):

- ``"stop"``: o moves along f̂ until it has moved ``backoff`` [m] and the detector has
  released (|r − o| below the release thresholds), at most ``max_backoff`` [m]; then the
  arm holds (state ``holding``) until :meth:`ContactReaction.resume` (the operator's reset).
- ``"reregister"``: the believed opening is off its true place by an unknown shift e of
  the plate (in its plane). A touch at q_1, with the believed centre o_1, says the true
  clearance there is zero while the controller's model says δ(q_1; o_1) = d_1: to first
  order a_1ᵀ e = d_1, with a_1 the model's gap-opening direction at the touch — one
  equation for the two components of e. So the re-registration runs in three legs:

  1. o moves along a_1 by x_1, the shift of the model's plate along a_1 that puts the
     touching arm on the model's rim, δ(q_1; o_1 + x_1 a_1) = 0 (state ``reregistering``;
     x_1 ≈ d_1 / |∂δ/∂e| — twice d_1 where the forearm comes over the rim's corner at a
     slant, as on the paper's task): along a_1 the link is now where the rim says the
     centre is. A touch that needs more than ``max_shift`` is not re-registered: the arm
     backs off and holds as with ``"stop"`` (:attr:`ContactReaction.outcome` says so);
  2. with ``probe`` (and a clearance model), o moves across, along t = n × a_1 in the
     plate (state ``probing``; the sign along which the model puts the rim nearer), at
     ``speed`` and, from where the rim may be, at ``probe_speed``, until the rim is felt
     again — the second touch, at q_2 and o_2 — or until it has gone past the model's rim
     by the first leg's move plus ``max_backoff`` (no rim felt: o goes back and leg 1's
     answer stands);
  3. the true centre c is the plate's place at which the model's clearance is zero at
     both touches, δ(q_1; c) = δ(q_2; c) = 0 (two equations, two unknowns in the plate;
     Gauss–Newton from leg 1's answer on the model's own distance, so the polygon and the
     link's tilt count), and o moves there (state ``reregistering``); then the operator's
     command is followed again (``following``). A fit beyond ``max_shift`` goes back to
     leg 1's answer and holds.

  Without ``probe`` or without a model, leg 1 alone: the least correction that explains
  one touch (``backoff`` without a model). The clearance model's plate moves with o.

  A first touch that no in-plane shift up to max_shift explains is an error the
  registration cannot see: the plate deeper along the link than believed, or the
  platform's height read wrong — track slip (ḣ_true = (1 − s) ḣ_read) or a wrong flipper
  length (h_read = σ h_true), both a height read with a gain g since the registration,
  an error that grows and shrinks with the height. Leg 1 then moves o along ±n (the
  sign that takes less) until the model puts the touching arm on its rim (at most
  max_shift), the probe across goes at ``probe_speed`` all the way (where the rim is
  across is not known before the fit), and the fit of both touches gives the plate's
  depth x_0 and the gain g (:meth:`ContactReaction._fit_depth`). From then on the
  controller reads the height as h_c = h_0 + g (h − h_0) (h_0 the height read at the
  registration) and sends ḣ / g (:meth:`ContactReaction.reading`,
  :meth:`ContactReaction.command`): its model moves with the chassis again. A gain
  outside [MIN_GAIN, MAX_GAIN] or a depth beyond max_shift is declined (back to leg 1's
  answer, then hold). A shift along the normal that comes with an in-plane one within
  max_shift is taken as in-plane (:meth:`ContactReaction._fit`).
- ``"none"``: detect and report only.

The direction: the controller's clearance model knows where each link comes nearest the
rim and which way opens the gap there; where it is given (``away``), that direction is
used, otherwise f̂. A force too small to give a direction (|f| < ``min_force``) with no
model gives no back-off: the arm holds where it is. So does a controller that is not
holding its own axis (the believed axis distance beyond ``backoff``: a stalled or
saturated joint), whose planned move would not be executed as planned.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.limits import HeightReading
from cjik.sensing.force import LateralForce
from cjik.validation import as_positive, as_vector

if TYPE_CHECKING:
    from cjik.sensing.contact import ContactSensing

#: the reaction modes (module docstring)
REACTIONS = ("stop", "reregister", "none")
#: the reaction's states (``ContactReaction.state``)
STATES = ("following", "backing_off", "holding", "reregistering", "probing")
#: the states in which the reaction moves the believed opening
MOVING = ("backing_off", "reregistering", "probing")
#: the height gains a re-registration may fit (:meth:`ContactReaction._fit_depth`); beyond
#: them the touches are not a height read with a gain, and the arm holds
MIN_GAIN, MAX_GAIN = 0.2, 2.0
#: [m] the least height change since the registration that a gain is fitted to
MIN_RISE = 0.001
#: the re-registration's legs towards its answer (to the fitted centre, back along the
#: probe's way): a touch there is a new one, and ends the re-registration in a hold ...
TOWARDS = ("fit", "retrace", "back")
#: ... once the detector has seen no contact for this long [s] (before: the touch the leg
#: began at, felt again as the link leaves the rim)
REARM_TIME = 0.1
#: when a reaction's opening stops, the link settles on it — within this axis distance
#: [m] ... (Teleop, the closed loop: the supervisor watches the path until then)
SETTLE_DISTANCE = 1e-4
#: ... or after this long [s]
SETTLE_TIME = 1.0


@dataclass(frozen=True)
class ReactionOptions:
    """The reaction to a contact (a task file's ``[sensing]`` table, its reaction part).

    Attributes:
        mode: "stop", "reregister" or "none" (module docstring).
        backoff: how far the link backs off the rim, at least [m].
        max_backoff: how far it goes at most, past the planned move, while the contact
            is still felt [m].
        speed: the speed of the opening's centre during a reaction [m/s].
        min_force: the smallest force whose direction is trusted [N].
        reflex: K_R [rad/(N·m·s)] of the reflex while holding in contact (0: off).
        reflex_speed: the reflex's largest joint speed [rad/s].
        probe: ``"reregister"`` probes across the first touch for a second one, to fix
            both components of the opening's error (module docstring).
        probe_speed: the probe's speed where the rim may be [m/s] (a slower touch).
        max_shift: the largest re-registration [m]: a touch that an in-plane shift of the
            opening explains only with more is fitted along the plate's normal and the
            height (module docstring), and one that needs more than max_shift along the
            normal too is backed off and held as ``"stop"`` does.
    """

    mode: str = "stop"
    backoff: float = 0.002
    max_backoff: float = 0.005
    speed: float = 0.01
    min_force: float = 0.1
    reflex: float = 0.2
    reflex_speed: float = 0.05
    probe: bool = True
    probe_speed: float = 0.0015
    max_shift: float = 0.01

    def __post_init__(self) -> None:
        if self.mode not in REACTIONS:
            raise InvalidInputError(
                f"sensing reaction must be one of {', '.join(REACTIONS)}, got {self.mode!r}"
            )
        backoff = as_positive(self.backoff, "sensing backoff")
        most = as_positive(self.max_backoff, "sensing max_backoff")
        if most < backoff:
            raise InvalidInputError(
                f"sensing max_backoff ({most} m) must be >= backoff ({backoff} m)"
            )
        as_positive(self.speed, "sensing speed")
        as_positive(self.probe_speed, "sensing probe_speed")
        as_positive(self.max_shift, "sensing max_shift")
        as_positive(self.min_force, "sensing min_force", allow_zero=True)
        as_positive(self.reflex, "sensing reflex", allow_zero=True)
        as_positive(self.reflex_speed, "sensing reflex_speed")
        if not isinstance(self.probe, bool):
            raise InvalidInputError(f"sensing probe must be true or false, got {self.probe!r}")


class ContactReaction:
    """What the controller does after a detection (module docstring).

    Args:
        options: :class:`ReactionOptions`.
        constraint: the insertion constraint whose opening the reaction moves.
        clearance: the controller's clearance model (:class:`cjik.constraints.clearance.Clearance`)
            for ``"reregister"``'s distance; its plate moves with the opening.

    Attributes:
        state: one of :data:`STATES`; direction: f̂ of the reaction in progress (world,
        zeros before one); shift: how far o has moved in it [m]; force: the estimate that
        started it; reactions: how many have started; moved: o's total displacement
        from where it was first engaged (world [m]); height_gain: g of the height's
        reading (1 until a re-registration fits one; :meth:`reading`, :meth:`command`);
        outcome: how the last re-registration ended, in words.
    """

    def __init__(
        self,
        options: ReactionOptions,
        constraint: InsertionConstraint,
        clearance: object | None = None,
    ) -> None:
        if not isinstance(options, ReactionOptions):
            raise InvalidInputError("options must be a cjik.sensing.ReactionOptions")
        self.options = options
        self.constraint = constraint
        self.clearance = clearance
        self.reset()

    def reset(self) -> None:
        """Back to following, nothing moved (a new run)."""
        self.state = "following"
        self.direction = np.zeros(3)
        self.shift = 0.0
        self.planned = 0.0
        self.force: LateralForce | None = None
        self.reactions = 0
        self._start: np.ndarray | None = None
        self._corner: np.ndarray | None = None
        self._origin: np.ndarray | None = None
        # a re-registration's touches (q, the believed centre then) and its leg: "first"
        # (along a_1), "fit" (to the fitted centre), "back" (from a probe that felt no rim),
        # "declined" (back to leg 1's answer, then hold), "" otherwise
        self._touches: list[tuple[np.ndarray, np.ndarray]] = []
        self._leg = ""
        self._slow_from = 0.0  # [m] the probe's shift from which it goes at probe_speed
        self._first: tuple[np.ndarray, np.ndarray] | None = None  # (q, o) of a touch to plan
        self._across = np.zeros(3)  # the first touch's gap-opening direction in the plate
        self._depth = False  # the touches are fitted along the normal and the height
        # the height reading h_c = h_0 + g (h − h_0) (:meth:`reading`): h_0 the registration's
        # measured height (None: not yet read), g its gain now
        self._h0: float | None = None
        self.height_gain = 1.0
        self._h_read = math.nan  # the last height measured (read before the gain)
        self._read_gain = 1.0  # the gain it was read with (reread)
        self._free = 0.0  # [s] since the detector last saw a contact (step)
        self._leg1 = np.zeros(3)  # where the probe began: leg 1's answer
        self._centre = np.zeros(3)  # the fitted centre, after the retrace
        self._peak: tuple[float, np.ndarray] | None = None  # (level, residual) at touch 2
        self.outcome = ""  # how the last re-registration ended (a phrase; "" before one)

    @property
    def following(self) -> bool:
        """The operator's command is followed (no reaction in progress, not holding)."""
        return self.state == "following"

    def registered(self) -> None:
        """A new registration: the height is read as measured, anchored at the next
        :meth:`reading` (the re-registration's gain is forgotten)."""
        self._h0, self.height_gain = None, 1.0

    @property
    def height_reading(self) -> HeightReading | None:
        """How the controller reads the height now, for its step bounds
        (:class:`cjik.limits.HeightReading`: g and h_0; None while g = 1): the flippers'
        range and speed are the measured height's, so the controller's bounds on the
        height it reads are g times theirs."""
        if self.height_gain == 1.0 or self._h0 is None:
            return None
        return HeightReading(self.height_gain, self._h0)

    def reading(self, q: npt.ArrayLike) -> np.ndarray:
        """The measured q as the controller should read it: the platform's height h (the
        ``flipper_height`` joint) through the re-registration's height gain,
        h_c = h_0 + g (h − h_0), with h_0 the height measured at the registration (the
        first reading after :meth:`reset`). q itself while g = 1 (no correction, or a robot
        without a flipper). Every controller that measures q reads it through this, once."""
        index = self.constraint.robot.flipper_index
        if index is None:
            return q  # type: ignore[return-value]
        h = float(np.asarray(q, dtype=float)[index])
        if self._h0 is None:
            if not math.isfinite(h):
                return q  # type: ignore[return-value]
            self._h0 = h
        self._h_read, self._read_gain = h, self.height_gain
        if self.height_gain == 1.0:
            return q  # type: ignore[return-value]
        out = np.array(q, dtype=float)
        out[index] = self._h0 + self.height_gain * (out[index] - self._h0)
        return out

    def reread(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """q (read by :meth:`reading` this cycle) read again if this cycle's :meth:`step`
        changed the gain (a re-registration moved the opening with it, so the rest of the
        cycle must read the height the new way): (q read anew, how far the tool's model
        moved with it [m, world]); None if the gain is the one q was read with."""
        index = self.constraint.robot.flipper_index
        if index is None or self._h0 is None or self.height_gain == self._read_gain:
            return None
        self._read_gain = self.height_gain
        out = np.array(q, dtype=float)
        out[index] = self._h0 + self.height_gain * (self._h_read - self._h0)
        robot = self.constraint.robot
        return out, robot.ee_pose(out).translation - robot.ee_pose(q).translation

    def command(self, qdot: np.ndarray, dt: float) -> np.ndarray:
        """The joint speeds to send for the controller's θ̇ over a step of dt [s] (the
        other half of :meth:`reading`): the height read at gain g moves g ḣ per ḣ sent, so
        ḣ / g is sent. Where that is beyond what the flippers can do over the step
        (:meth:`cjik.Flipper.height_step_bounds` at the measured height), the whole θ̇ is
        scaled down with it (A θ̇ = s b: the link keeps its path, more slowly) — a guard:
        a controller whose solver bounds the height through :attr:`height_reading` sends
        nothing beyond it. θ̇ itself while g = 1."""
        index = self.constraint.robot.flipper_index
        flipper = self.constraint.robot.flipper
        if index is None or self.height_gain == 1.0:
            return qdot
        out = np.array(qdot, dtype=float)
        h = out[index] / self.height_gain
        s = 1.0
        if flipper is not None and math.isfinite(self._h_read):
            lo, hi = flipper.height_step_bounds(self._h_read, dt)
            if h > hi:
                s = max(hi, 0.0) / h
            elif h < lo:
                s = min(lo, 0.0) / h
        out *= s
        out[index] = s * h
        return out

    def path_distance(self, q: npt.ArrayLike) -> float:
        """The link axis's distance at q from the reaction's path [m]: the segments from
        where the last leg began to where this one began, and from there to where the
        opening is now (one segment in a one-leg reaction; the opening itself before any).
        The link follows the moving opening with a lag (about the opening's speed over the
        solver's drift gain, ~0.6–1 mm at 10 mm/s), and at a turn between legs (the probe)
        it is still on the last one; along the path that lag is the plan, so the
        supervisor's axis-distance rule watches this distance during a reaction (off the
        path it is still a fault)."""
        c = self.constraint
        assert c.opening is not None
        b = np.asarray(c.opening, dtype=float)
        pose = c.pose(np.asarray(q, dtype=float))
        z = np.asarray(pose.rotation)[:, 2]
        p = np.asarray(pose.translation)
        points = [x for x in (self._corner, self._start) if x is not None] + [b]
        if len(points) == 1:
            points.append(b)
        best = math.inf
        for a, e in zip(points, points[1:], strict=False):
            x, y = p - a, e - a
            x, y = x - (x @ z) * z, y - (y @ z) * z  # perpendicular to the axis
            yy = float(y @ y)
            s = 0.0 if yy == 0.0 else min(max(float(x @ y) / yy, 0.0), 1.0)
            best = min(best, float(np.linalg.norm(x - s * y)))
        return best

    @property
    def moved(self) -> np.ndarray:
        o = self.constraint.opening
        if self._origin is None or o is None:
            return np.zeros(3)
        return np.asarray(o) - self._origin

    def trigger(
        self, force: LateralForce, q: npt.ArrayLike, away: npt.ArrayLike | None = None
    ) -> bool:
        """A detection began with estimate ``force`` at q: start the reaction (a no-op in
        mode "none", or while one is in progress). True if one started.

        ``away``: the direction in the plate that opens the gap where the contact is (from
        the controller's clearance model: :attr:`cjik.sensing.ContactSensing.away`); when
        given it is used instead of f̂, which the measured joints observe poorly along some
        directions of the plate where the contact is on a link above the wrist."""
        mode = self.options.mode
        if self.state == "probing":
            return self._second_touch(force, q)
        if self.state == "reregistering" and self._leg in TOWARDS:
            if self._free < REARM_TIME:
                return False  # the touch it left, felt again as the link leaves the rim
            return self._touched_again(force, away)
        if mode == "none" or not self.following:
            return False
        o = self.constraint.opening
        if o is None:
            raise InvalidInputError("a contact reaction needs the constraint engaged")
        if self._origin is None:
            self._origin = np.array(o, dtype=float)
        self.force = force
        self.reactions += 1
        f = as_vector(force.force, 3, "contact force")
        self._start = np.array(o, dtype=float)
        self._corner = None
        self.shift = 0.0
        if self.constraint.axis_distance(q) > self.options.backoff:
            # the controller is not holding its own axis (a stalled or saturated joint): a
            # planned move would not be executed as planned, so it stops where it is
            self.direction = np.zeros(3)
            self.planned = 0.0
            self.state = "holding"
            return True
        self.direction = self._away(f, away)
        if not np.any(self.direction):  # no direction to back off along: hold where it is
            self.planned = 0.0
            self.state = "holding"
            return True
        self._across = self.direction.copy()
        if mode == "stop":
            self.planned = self.options.backoff
            self.state = "backing_off"
        else:  # leg 1 is planned at the next step (not in the torque sample's time)
            self._first = (np.array(q, dtype=float), self._start.copy())
            self.planned, self.state, self._leg, self.outcome = (
                math.nan,
                "reregistering",
                "first",
                "",
            )
        return True

    def _away(self, f: np.ndarray, away: npt.ArrayLike | None) -> np.ndarray:
        """The unit direction to back off along: the model's ``away`` where given, else the
        estimated force's; zeros for a force under min_force with no model."""
        if away is not None:
            w = as_vector(away, 3, "away direction")
            return w / max(float(np.linalg.norm(w)), 1e-12)
        size = float(np.linalg.norm(f))
        return f / size if size >= self.options.min_force else np.zeros(3)

    def _touched_again(self, force: LateralForce, away: npt.ArrayLike | None) -> bool:
        """A touch on a re-registration's way (its answer does not hold where the arm is):
        no further legs — back off as ``"stop"`` does, along the new touch's direction,
        and hold."""
        self.force = force
        self.reactions += 1
        direction = self._away(as_vector(force.force, 3, "contact force"), away)
        self.outcome = (self.outcome + "; " if self.outcome else "") + (
            "touched again on the way: backed off and held"
        )
        self._leg = ""
        if not np.any(direction):
            self.state, self.planned = "holding", 0.0
            return True
        self._begin_leg(direction, self.options.backoff, "backing_off")
        return True

    def _plan_first_leg(self) -> None:
        """Leg 1 of a re-registration (module docstring): its move, or a decline."""
        assert self._first is not None
        q1, o1 = self._first
        self._first = None
        shift = self._to_rim(q1, o1, self.direction)
        self._depth = False
        if shift > self.options.max_shift:
            depth = self._along_normal(q1, o1)
            if depth is None:
                self._decline(shift)
                return
            self._depth = True  # leg 1 along the normal; the fit adds the height
            self.direction, shift = depth
        self.planned = shift
        self._touches = [(q1, o1)] if self._can_probe() else []

    def _along_normal(self, q: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, float] | None:
        """Leg 1 for a touch no in-plane shift up to max_shift explains: the plate moved
        along ±n (the sign that takes less) until the model puts the arm at q on its rim,
        (n̂, x) with x ≤ max_shift; None if neither sign does."""
        _, axes = self.clearance.plate  # type: ignore[attr-defined]
        n = np.asarray(axes[:, 2], dtype=float)
        best: tuple[np.ndarray, float] | None = None
        for w in (n, -n):
            x = self._root(q, o, w, self.options.max_shift + 1e-4)
            if np.isfinite(x) and (best is None or x < best[1]):
                best = (w, x)
        return best

    def _decline(self, shift: float) -> None:
        """A touch no shift up to max_shift explains, in the plate or along its normal (or
        a fit beyond it): back off and hold as ``"stop"`` does, and say why."""
        need = (
            "no shift in the hole's size" if math.isinf(shift) else f"a {1e3 * shift:.1f} mm shift"
        )
        self.outcome = (
            f"not re-registered: the touch needs {need} "
            f"(max_shift {1e3 * self.options.max_shift:.1f} mm)"
        )
        self.planned, self.state, self._leg = self.options.backoff, "backing_off", ""

    def _can_probe(self) -> bool:
        model = self.clearance
        return self.options.probe and model is not None and bool(getattr(model, "placed", False))

    def _begin_leg(self, direction: np.ndarray, planned: float, state: str) -> None:
        o = self.constraint.opening
        assert o is not None
        self._corner = self._start  # (the last leg's start: the path keeps that leg)
        self._start = np.array(o, dtype=float)
        self.direction, self.planned, self.shift, self.state = direction, planned, 0.0, state

    @contextmanager
    def _plate_at(self, centre: np.ndarray) -> Iterator[object]:
        """The clearance model with its plate's centre at ``centre`` (its axes kept), put
        back where it was afterwards."""
        model = self.clearance
        o, axes = model.plate  # type: ignore[attr-defined]
        model.place(centre, axes)  # type: ignore[attr-defined]
        try:
            yield model
        finally:
            model.place(o, axes)  # type: ignore[attr-defined]

    def _distance(self, q: np.ndarray, centre: np.ndarray) -> float:
        """The model's clearance δ(q; c) at q with the plate's centre at c."""
        with self._plate_at(centre) as model:
            return float(model.distance(q))  # type: ignore[attr-defined]

    def _root(self, q: np.ndarray, centre: np.ndarray, w: np.ndarray, reach: float) -> float:
        """The least x in [0, reach] with δ(q; centre + x w) ≤ 0 — how far the plate must
        move along the unit w for the model to put the arm at q on its rim [m], to 1 µm;
        NaN if none within reach. Sphere tracing first: moving the plate by s changes the
        distance by at most s, so x + δ(x) never passes the first root; within 0.1 mm of
        the rim (where it slows down on a grazing approach) a doubling step brackets the
        root and bisection ends it. Tens of the model's distance calls: a few ms."""

        def gap(x: float) -> float:
            return self._distance(q, centre + x * w)

        x = 0.0
        for _ in range(100):
            d = gap(x)
            if not d > 0.0:
                return x
            if d < 1e-4:
                break
            x += d
            if x > reach:
                return math.nan
        step, hi = 1e-4, x + 1e-4
        while gap(min(hi, reach)) > 0.0:
            if hi >= reach:
                return math.nan
            x, step = hi, 2.0 * step
            hi = x + step
        hi = min(hi, reach)
        while hi - x > 1e-6:
            mid = 0.5 * (x + hi)
            x, hi = (mid, hi) if gap(mid) > 0.0 else (x, mid)
        return hi

    def _reach(self) -> float:
        """How far a plate move is searched: the hole's inradius (the model's own size)."""
        return float(self.clearance.geometry.inradius)  # type: ignore[attr-defined]

    def _to_rim(self, q: np.ndarray, o: np.ndarray, a: np.ndarray) -> float:
        """Leg 1's move [m]: the true plate is where the model puts the touching arm on the
        rim — the plate moved from o along a (the gap-opening direction: the rim lies the
        other way from the link, so the plate moved along a closes the gap) until the
        model's clearance at q vanishes; infinite when that takes more than max_shift (or
        the model's clearance does not vanish that way), ``backoff`` without a model."""
        model = self.clearance
        if model is None or not getattr(model, "placed", False):
            return self.options.backoff
        x = self._root(q, o, a, self.options.max_shift + 1e-4)
        if np.isfinite(x):
            return x
        x = self._root(q, o, a, self._reach())  # (for the message: how much it would take)
        return x if np.isfinite(x) else math.inf

    def _begin_probe(self) -> None:
        """At the end of leg 1 (its move x_1 = ``planned`` along a_1 = ``direction``): the
        probe across the first touch, along ±t = ±n × a_1 in the plate — the sign along
        which the model puts the rim nearer — as far as that rim and a spread past it (x_1
        plus max_backoff: the error across is unknown), at ``probe_speed`` within the
        spread of the model's rim."""
        _, axes = self.clearance.plate  # type: ignore[attr-defined]
        q1, o1 = self._touches[0]
        t = np.cross(axes[:, 2], self._across)
        t /= max(float(np.linalg.norm(t)), 1e-12)
        spread = self.planned + self.options.max_backoff
        # the link sits on the centre found so far as it sat on o1 at the first touch:
        # moving it by s along p is the plate at o1 moving by −s p
        best: tuple[float, np.ndarray] | None = None
        for p in (t, -t):
            s = self._root(q1, o1, -p, self._reach())
            if np.isfinite(s) and (best is None or s < best[0]):
                best = (s, p)
        if best is None:  # the model has no rim that way within the hole's size
            self._finish_probes("no rim across in the model")
            return
        # after a leg 1 along the normal, the plate's in-plane error is the height's, not
        # known before the fit: the probe goes at probe_speed all the way
        self._slow_from = 0.0 if self._depth else max(best[0] - spread, 0.0)
        self._begin_leg(best[1], best[0] + spread, "probing")

    def _finish_probes(self, why: str) -> None:
        """No further probe: the centre found so far stands, the operator is followed."""
        n = len(self._touches)
        moved = float(np.linalg.norm(np.asarray(self.constraint.opening) - self._touches[0][1]))
        self.outcome = (
            f"re-registered by {1e3 * moved:.2f} mm from {n} touch{'es' * (n > 1)} ({why})"
        )
        self.state, self._leg = "following", ""

    def _second_touch(self, force: LateralForce, q: npt.ArrayLike) -> bool:
        """The probe felt the rim at q: fit the true centre to both touches, move there,
        then follow. After a leg 1 along the normal the fit waits until the link has
        backed off by ``backoff`` along the probe's way back: the joints' residual at its
        largest in that touch tells which link touched (:meth:`_fit_depth`)."""
        o_k = np.array(self.constraint.opening, dtype=float)
        self._touches.append((np.array(q, dtype=float), o_k))
        self.force = force
        self.reactions += 1
        assert self._start is not None
        self._leg1 = self._start.copy()  # where the probe began: leg 1's answer
        if self._depth:
            self._peak = None
            self._begin_leg(-self.direction, self.options.backoff, "reregistering")
            self._leg = "settle"
            return True
        centre, fitted = self._fit(self._leg1)
        self._go_to_fit(centre, 1.0, fitted)
        return True

    def _go_to_fit(self, centre: np.ndarray, gain: float, fitted: bool) -> None:
        """The last leg: the height read with the fitted gain from now on
        (:meth:`_read_with`), and the opening to the fitted centre; or, for a fit beyond
        max_shift (or a gain outside [MIN_GAIN, MAX_GAIN]), back to leg 1's answer, then
        hold."""
        c1 = self._leg1
        o1 = self._touches[0][1]
        total = float(np.linalg.norm(centre - o1))
        if self._depth:
            n = self.clearance.plate[1][:, 2]  # type: ignore[attr-defined]
            too_far = abs(float((centre - o1) @ n)) > self.options.max_shift
            too_far = too_far or not MIN_GAIN <= gain <= MAX_GAIN
        else:
            too_far = total > self.options.max_shift
        n_touches = len(self._touches)
        how = f"{n_touches} touches" if fitted else "the touches one by one (the fit did not close)"
        height = f", the height read × {gain:.3f}" if gain != 1.0 else ""
        self.outcome = f"re-registered by {1e3 * total:.2f} mm{height} from {how}"
        self._leg = "fit"
        if too_far:  # back to the first leg's centre, then hold
            self._decline(total)
            if height:
                self.outcome += f" (with the height read × {gain:.3f})"
            centre, gain, self._leg = c1, 1.0, "declined"
        if gain != 1.0:
            self._read_with(self.height_gain * gain)
        leg = self._leg
        if self._depth:  # back along the probe's own way first: it was free of the rim
            self._centre, leg = centre, "retrace"
            centre = self._leg1
        self._head_for(centre, leg)

    def _head_for(self, centre: np.ndarray, leg: str) -> None:
        """A straight leg of ``leg`` from the opening to ``centre``."""
        o = np.array(self.constraint.opening, dtype=float)
        step = centre - o
        size = float(np.linalg.norm(step))
        self._begin_leg(step / max(size, 1e-12), size, "reregistering")
        self._leg = leg

    def _read_with(self, gain: float) -> None:
        """From now on the height is read with ``gain``: the model's arm moves by
        (g_1 − g_0)(h − h_0) ∂p/∂h, and the opening with it, so that the link sits where it
        sat (the controller sees no jump); the last leg then moves the opening from there
        to the fitted centre, on the new reading."""
        lift = self._height_direction(self._touches[-1][0])
        assert lift is not None and self._h0 is not None
        shift = (gain - self.height_gain) * (self._h_read - self._h0) * lift[1] * lift[0]
        self.height_gain = gain
        self._move(np.asarray(self.constraint.opening, dtype=float) + shift)
        # the path so far, as the new reading sees it (the link still lags on it)
        self._start = None if self._start is None else self._start + shift
        self._corner = None if self._corner is None else self._corner + shift
        self._leg1 = self._leg1 + shift

    def _gauss_newton(
        self, centres: Callable[[np.ndarray], list[np.ndarray]], start: np.ndarray
    ) -> tuple[np.ndarray, bool]:
        """The parameters x with δ(q_k; c_k(x)) = 0 at every touch k, least squares from
        ``start`` (damped Gauss–Newton on finite differences of the model's distance); (x, True)
        when every clearance ends within 0.05 mm of zero."""
        touches = self._touches

        def residual(x: np.ndarray) -> np.ndarray:
            return np.array(
                [self._distance(qk, c) for (qk, _), c in zip(touches, centres(x), strict=True)]
            )

        x = np.array(start, dtype=float)
        m = len(x)
        f, h = residual(x), 1e-5
        for _ in range(12):
            if float(np.max(np.abs(f))) < 1e-6:
                break
            J = np.column_stack([(residual(x + h * e) - f) / h for e in np.eye(m)])
            dx = np.linalg.lstsq(J, -f, rcond=1e-3)[0]
            for _halve in range(6):  # a damped step: |f| must shrink
                trial = residual(x + dx)
                if np.all(np.isfinite(trial)) and np.linalg.norm(trial) < np.linalg.norm(f):
                    break
                dx = 0.5 * dx
            else:
                break
            x, f = x + dx, trial
        return x, bool(float(np.max(np.abs(f))) <= 5e-5)

    def _fit(self, c1: np.ndarray) -> tuple[np.ndarray, bool]:
        """The plate centre c with δ(q_k; c) = 0 at every touch k (module docstring, leg 3):
        over the plate's (u, v), from the first leg's answer c_1 = o_1 + x_1 a_1, which
        meets the first equation (:meth:`_gauss_newton`). (c, True) when it closes; else
        (c_1 moved along the probe by its touch's own root, False).

        A shift along the plate's normal (the plate deeper along the link than believed)
        moves the rim's corners, and a touch near a corner feels it as an in-plane one:
        this fit, chosen when the first touch needs at most max_shift in the plate, takes
        all of it as in-plane (on the paper's task both touches are the forearm on the
        rim's top edge, 0.91–0.95 of the normal shift, 0.28–0.42 of the in-plane one; the
        rim across the hole is beyond the probe's reach, and a third touch on the first
        touch's side repeats the first equation)."""
        _, axes = self.clearance.plate  # type: ignore[attr-defined]
        B = axes[:, :2]  # world ← plate (u, v)
        x, fitted = self._gauss_newton(lambda x: [c1 + B @ x] * len(self._touches), np.zeros(2))
        if fitted:
            return c1 + B @ x, True
        # the fit did not close: take the last probe's touch alone along its direction
        qk = self._touches[-1][0]
        s = self._root(qk, c1, self.direction, self._reach())
        return (c1 + s * self.direction if np.isfinite(s) else c1), False

    def _height_direction(self, q: np.ndarray) -> tuple[np.ndarray, float] | None:
        """(ĥ, |∂p/∂h|): where a rise of the platform's height moves F_r at q, and how far
        per metre; None without a flipper."""
        index = self.constraint.robot.flipper_index
        if index is None:
            return None
        dq = np.zeros(len(q))
        dq[index] = 1e-4
        p0 = np.asarray(self.constraint.pose(q).translation)
        dp = (np.asarray(self.constraint.pose(q + dq).translation) - p0) / 1e-4
        size = float(np.linalg.norm(dp))
        return (dp / size, size) if size > 1e-9 else None

    def _fit_depth(
        self, c1: np.ndarray, sensing: ContactSensing | None
    ) -> tuple[np.ndarray, float, bool]:
        """After a leg 1 along the plate's normal n (a touch no in-plane shift explains):
        the two errors a registration cannot see — the plate's depth along n, and the
        platform's height read with a gain g (an unobserved track slip, ḣ_true = (1 − s)
        ḣ_read; a wrong flipper length) — from both touches. With x_0 along n and x_1
        along the height's direction ĥ at the first touch, the plate at touch k is at
        c_1 + x_0 n + x_1 w_k ĥ, w_k = (h_k − h_0) / (h_1 − h_0) (a gain moves the plate
        in proportion to the height read since the registration h_0); then
        g = 1 − x_1 / (|∂p/∂h| (h_1 − h_0)). If the height has not changed since the
        registration (|h_1 − h_0| < MIN_RISE) or the robot has no flipper, x_1 ĥ is a
        fixed shift of the plate.

        The two equations can have more than one root (the second touch on another link
        or another side of the rim); Gauss–Newton starts from leg 1's answer and from the
        height alone (x_0 undoing leg 1, x_1 the height's own root at the first touch).
        Of the roots that close, the one whose touching link — the model's nearest capsule
        at the second touch — explains the joints' residual at that touch best
        (:meth:`cjik.sensing.ContactSensing.place_error`) is taken. Returns (the centre, g,
        closed); none closed: leg 1's answer."""
        _, axes = self.clearance.plate  # type: ignore[attr-defined]
        n = np.asarray(axes[:, 2], dtype=float)
        touches = self._touches
        q1, o1 = touches[0]
        index = self.constraint.robot.flipper_index
        lift = self._height_direction(q1)
        if lift is None or self._h0 is None or index is None:
            x, fitted = self._gauss_newton(lambda x: [c1 + x[0] * n] * len(touches), np.zeros(1))
            return (c1 + x[0] * n, 1.0, True) if fitted else (c1, 1.0, False)
        up, rate = lift
        rise = float(q1[index]) - self._h0
        gained = abs(rise) >= MIN_RISE
        weights = [(float(qk[index]) - self._h0) / rise if gained else 1.0 for qk, _ in touches]

        def centres(x: np.ndarray) -> list[np.ndarray]:
            return [c1 + x[0] * n + x[1] * w * up for w in weights]

        back = -float((c1 - o1) @ n)  # x_0 that undoes leg 1
        alone = self._root(q1, o1, up, self._reach())
        starts = [np.zeros(2)] + ([np.array([back, alone])] if np.isfinite(alone) else [])
        roots: list[np.ndarray] = []
        for start in starts:
            x, fitted = self._gauss_newton(centres, start)
            if fitted and all(np.linalg.norm(x - y) > 1e-4 for y in roots):
                roots.append(x)
        if not roots:
            return c1, 1.0, False
        x = roots[0]
        if len(roots) > 1 and sensing is not None and self._peak is not None:
            q2 = touches[-1][0]
            scores = [self._place_error(sensing, q2, centres(y)[-1]) for y in roots]
            x = roots[int(np.argmin(scores))]
        if not gained:
            return c1 + x[0] * n + x[1] * up, 1.0, True
        return c1 + x[0] * n, 1.0 - x[1] / (rate * rise), True

    def _place_error(self, sensing: ContactSensing, q: np.ndarray, centre: np.ndarray) -> float:
        """How badly the force at the model's nearest point to the rim (the plate at
        ``centre``) explains the residual felt at the touch (relative)."""
        with self._plate_at(centre) as model:
            near = model.closest(q)  # type: ignore[attr-defined]
        assert self._peak is not None
        return sensing.place_error(q, near.body, near.surface_point, self._peak[1])

    def step(self, dt: float, contact: bool, sensing: ContactSensing | None = None) -> None:
        """Advance a reaction in progress by dt [s]; ``contact``: the detector still sees
        the contact (``sensing``: the sensing itself, whose residual a re-registration
        reads at a touch). Moves the constraint's opening (and the clearance model's
        plate). Holding while the contact is still felt goes on backing off, up to
        max_backoff."""
        self._free = 0.0 if contact else self._free + dt
        if self._leg == "settle" and sensing is not None:
            level = sensing.level()
            if self._peak is None or level > self._peak[0]:
                self._peak = (level, sensing.external)
        if (
            self.state == "holding"
            and contact
            and self.options.mode == "stop"
            and np.any(self.direction)
            and self.shift < self.options.max_backoff - 1e-12
        ):
            self.state = "backing_off"
        if self.state not in MOVING:
            return
        assert self._start is not None
        if self._first is not None:
            self._plan_first_leg()
            if self.state not in MOVING:
                return
        if self.state == "probing":  # until the rim is felt (trigger) or as far as it reaches
            # at ``speed`` up to where the rim may be, then at ``probe_speed`` (a gentle touch)
            fast = self.shift < self._slow_from
            speed = self.options.speed if fast else self.options.probe_speed
            self.shift = min(self.shift + speed * dt, self.planned)
            if fast:
                self.shift = min(self.shift, self._slow_from)
            self._move(self._start + self.shift * self.direction)
            if self.shift >= self.planned - 1e-12:  # no rim felt: back to where it began
                self._leg = "back"
                self._begin_leg(-self.direction, self.shift, "reregistering")
            return
        # stop: at most max_backoff in all; reregister: the planned move (a contact still
        # felt after it is a new touch, with its own estimate, once the detector releases)
        limit = self.options.max_backoff if self.state == "backing_off" else self.planned
        target = self.planned if not contact else limit
        self.shift = min(self.shift + self.options.speed * dt, max(target, self.shift))
        self._move(self._start + self.shift * self.direction)
        reached = self.shift >= self.planned - 1e-12
        if (reached and not contact) or self.shift >= limit - 1e-12:
            if self.state == "backing_off":
                self.state = "holding"
            elif self._leg == "declined":
                self.state, self._leg = "holding", ""
            elif self._leg == "first" and self._touches and not contact:
                self._begin_probe()  # leg 2 (module docstring)
            elif self._leg == "back":
                self._finish_probes(f"no rim felt within {1e3 * self.planned:.1f} mm")
            elif self._leg == "settle":
                self._go_to_fit(*self._fit_depth(self._leg1, sensing))
            elif self._leg == "retrace":
                self._head_for(self._centre, "fit")
            else:
                self.state, self._leg = "following", ""

    def _move(self, centre: np.ndarray) -> None:
        self.constraint.move_opening(centre)
        model = self.clearance
        if model is not None and getattr(model, "placed", False):
            _, axes = model.plate  # type: ignore[attr-defined]
            model.place(centre, axes)  # type: ignore[attr-defined]

    def reflex(self, residual: npt.ArrayLike, index: npt.ArrayLike, nv: int) -> np.ndarray:
        """Joint speeds that yield to the contact while the arm holds in it:
        θ̇_i = clip(K_R r_i, ±reflex_speed) on the measured joints i (``index``: their
        velocity indices), zero elsewhere — each joint gives way along the external torque
        it feels, so the rim pushes the arm off itself (the reflex reaction of the
        collision-handling literature, De Luca et al. 2006). A rim the arm only rests on
        gives a residual under the release threshold: the detector then releases and the
        arm stands still."""
        r = as_vector(residual, len(np.atleast_1d(index)), "residual")
        out = np.zeros(int(nv))
        limit = self.options.reflex_speed
        out[np.asarray(index, dtype=int)] = np.clip(self.options.reflex * r, -limit, limit)
        return out

    def resume(self) -> None:
        """The operator's reset: back to following (the opening stays where it moved)."""
        if self.state != "following":
            self.state, self._leg, self._first = "following", "", None


def bound_height(reaction: ContactReaction, *parts: object) -> None:
    """Give the controller's parts that bound its steps (a solver, a supervisor: their
    ``height_reading``) the height's reading of ``reaction``
    (:attr:`ContactReaction.height_reading`); a part that is None or has no such attribute
    is left alone."""
    reading = reaction.height_reading
    for part in parts:
        if part is not None and hasattr(part, "height_reading"):
            part.height_reading = reading  # type: ignore[attr-defined]
