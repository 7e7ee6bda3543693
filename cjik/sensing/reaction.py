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
- ``"reregister"``: the believed opening was wrong by about the clearance the controller's
  model sees at the moment of contact — the model says the rim is d_model away, and the
  link touches it, so the true centre is o + d_model f̂ (a link nearly normal to the
  plate; d_model from :class:`cjik.constraints.clearance.Clearance`, or ``backoff`` without
  a model). o moves there at ``speed``, the clearance model's plate moves with it, and the
  operator's command is followed again (state ``following``) — the opening is where the
  rim said it is, along the one direction a touch measures: the least correction that
  explains it. A touch elsewhere on the rim later corrects the rest.
- ``"none"``: detect and report only.

The direction: the controller's clearance model knows where each link comes nearest the
rim and which way opens the gap there; where it is given (``away``), that direction is
used, otherwise f̂. A force too small to give a direction (|f| < ``min_force``) with no
model gives no back-off: the arm holds where it is. So does a controller that is not
holding its own axis (the believed axis distance beyond ``backoff``: a stalled or
saturated joint), whose planned move would not be executed as planned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError
from cjik.sensing.force import LateralForce
from cjik.validation import as_positive, as_vector

#: the reaction modes (module docstring)
REACTIONS = ("stop", "reregister", "none")
#: the reaction's states (``ContactReaction.state``)
STATES = ("following", "backing_off", "holding", "reregistering")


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
    """

    mode: str = "stop"
    backoff: float = 0.002
    max_backoff: float = 0.005
    speed: float = 0.01
    min_force: float = 0.1
    reflex: float = 0.2
    reflex_speed: float = 0.05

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
        as_positive(self.min_force, "sensing min_force", allow_zero=True)
        as_positive(self.reflex, "sensing reflex", allow_zero=True)
        as_positive(self.reflex_speed, "sensing reflex_speed")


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
        from where it was first engaged (world [m]).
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
        self._origin: np.ndarray | None = None

    @property
    def following(self) -> bool:
        """The operator's command is followed (no reaction in progress, not holding)."""
        return self.state == "following"

    @property
    def start(self) -> np.ndarray | None:
        """Where the believed opening was when the reaction in progress (or the last one)
        began (world [m]; None before one): its path runs from there along ``direction``."""
        return None if self._start is None else self._start.copy()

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
        size = float(np.linalg.norm(f))
        self._start = np.array(o, dtype=float)
        self.shift = 0.0
        if self.constraint.axis_distance(q) > self.options.backoff:
            # the controller is not holding its own axis (a stalled or saturated joint): a
            # planned move would not be executed as planned, so it stops where it is
            self.direction = np.zeros(3)
            self.planned = 0.0
            self.state = "holding"
            return True
        if away is not None:
            w = as_vector(away, 3, "away direction")
            self.direction = w / max(float(np.linalg.norm(w)), 1e-12)
        elif size >= self.options.min_force:
            self.direction = f / size
        else:  # no direction to back off along: hold where it is
            self.direction = np.zeros(3)
            self.planned = 0.0
            self.state = "holding"
            return True
        if mode == "stop":
            self.planned = self.options.backoff
            self.state = "backing_off"
        else:
            self.planned = self._clearance(q)
            self.state = "reregistering"
        return True

    def _clearance(self, q: npt.ArrayLike) -> float:
        model = self.clearance
        if model is None or not getattr(model, "placed", False):
            return self.options.backoff
        distance = float(model.distance(q))  # type: ignore[attr-defined]
        return distance if np.isfinite(distance) and distance > 0 else self.options.backoff

    def step(self, dt: float, contact: bool) -> None:
        """Advance a reaction in progress by dt [s]; ``contact``: the detector still sees
        the contact. Moves the constraint's opening (and the clearance model's plate).
        Holding while the contact is still felt goes on backing off, up to max_backoff."""
        if (
            self.state == "holding"
            and contact
            and self.options.mode == "stop"
            and np.any(self.direction)
            and self.shift < self.options.max_backoff - 1e-12
        ):
            self.state = "backing_off"
        if self.state not in ("backing_off", "reregistering"):
            return
        assert self._start is not None
        # stop: at most max_backoff in all; reregister: the planned move (a contact still
        # felt after it is a new touch, with its own estimate, once the detector releases)
        limit = self.options.max_backoff if self.state == "backing_off" else self.planned
        target = self.planned if not contact else limit
        self.shift = min(self.shift + self.options.speed * dt, max(target, self.shift))
        self._move(self._start + self.shift * self.direction)
        reached = self.shift >= self.planned - 1e-12
        if (reached and not contact) or self.shift >= limit - 1e-12:
            self.state = "holding" if self.state == "backing_off" else "following"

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
        if self.state in ("holding", "backing_off", "reregistering"):
            self.state = "following"
