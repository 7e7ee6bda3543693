"""Why the arm is slowed or stopped: one :class:`Limit` per cause and cycle, and their history.

:meth:`cjik.Teleop.update` lists in :attr:`cjik.teleop.TeleopStep.limits` every cause that
slowed or stopped the operator's motion in that cycle, each derived from numbers the
controller computes anyway (a report: nothing here changes θ̇). :class:`LimitHistory`
collects them over a run into episodes — which joint or bound, how close it came, when it
began (simulated time) and for how long — for a live status and an end-of-run summary.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

#: kind → what it means (and what ``Limit.margin`` holds for it).
KINDS: dict[str, str] = {
    "range_end": "a joint moving towards a range end within range_slow (8 %) of it: slowed "
    "linearly, stopped range_halt (1 %) before it (margin: the fraction of the joint's range "
    "left to that end at the measured q)",
    "insertion_depth": "the opening would leave the band depth_margin (2 cm) inside the "
    "inserted link's segment: slowed to stop at its edge (margin: room left [m])",
    "clearance": "the arm's surface would come within clearance_slow (3 mm) of the opening's "
    "rim at q + θ̇T, moving towards it (the controller's model, cjik.Clearance): slowed, "
    "halted at clearance_halt (1 mm) (margin: that clearance [m])",
    "singularity": "σ_min(J_r) predicted at q + θ̇T below singular_slow (8e-3), moving "
    "towards it: slowed, halted at singular_halt (3e-3) (margin: that σ_min)",
    "speed_bound": "the solver holds a joint's speed on its step bound (rated speed, its "
    "acceleration limit over a period, the flipper's 45 °/s, or the range end reached within "
    "one period): tracking reduced, the "
    "constraint kept; solver status limited (margin: the bound [rad/s, m/s])",
    "acceleration": "the operator's twist is still ramping towards the command at "
    "max_linear_accel / max_angular_accel (smoothing) (margin: how long the ramp still "
    "needs, max(‖Δv‖ / a_lin, ‖Δω‖ / a_ang) [s])",
    "operator_speed": "the operator's command exceeds max_linear / max_angular and is "
    "clipped to it (margin: the command's ratio to the cap, > 1)",
    "stale_command": "no command for command_timeout (0.1 s): halting, then idle "
    "(margin: the last command's age [s])",
    "no_command": "no command received yet: the arm holds",
    "deadman": "the deadman is released: halting, then idle",
    "supervisor_stop": "the supervisor stopped the arm (its rule and detail in the text): "
    "stopped until reset",
    "solver": "the solver failed or found the constraint infeasible here: zero output",
    "contact": "the joint torques felt a contact with the rim (cjik.ContactSensing): the "
    "operator is not followed, the reaction backs the link off (or re-registers the "
    "opening), then holds until reset (margin: the estimated lateral force [N])",
}

#: kinds whose margin is smaller when closer to the limit (the episode keeps the closest)
_CLOSER_IS_SMALLER = ("range_end", "insertion_depth", "singularity")
#: a cause whose scale is at or below this has all but stopped the arm (5 %)
NEARLY_STOPPED = 0.05


@dataclass(frozen=True)
class Limit:
    """One cause that slowed or stopped the operator's motion in one control cycle.

    Attributes:
        kind: one of :data:`KINDS`.
        joint: the joint it concerns ("" when none: the operator, the supervisor).
        margin: how close, in the kind's unit (:data:`KINDS`); NaN when it has none.
        scale: the factor this cause alone applies to the operator's twist (0: stopped,
            1: not slowed); NaN where it does not scale the twist (a halt's ramp, the
            solver's bound, the supervisor's ramp).
        text: one line for a person, e.g. "flipper_height at 1.3 % of its range from its
            upper end".
    """

    kind: str
    joint: str = ""
    margin: float = float("nan")
    scale: float = float("nan")
    text: str = ""

    @property
    def key(self) -> tuple[str, str]:
        """(kind, joint): what an episode is about."""
        return self.kind, self.joint

    @property
    def label(self) -> str:
        """A short name: "flipper_height range end", "stale command"."""
        name = self.kind.replace("_", " ")
        return f"{self.joint} {name}" if self.joint else name


@dataclass
class Episode:
    """A run of consecutive control cycles with the same (kind, joint).

    Attributes:
        first: the limit at the first cycle; closest: the one nearest to its limit (the
            smallest margin for range ends, depth and singularity; else the last one).
        start: simulated time of the first cycle [s]; last: of the last cycle [s];
        period: the control period [s] (a cycle holds for one period); cycles: how many;
        min_scale: the smallest scale this cause applied (NaN: it does not scale).
        stopped_s: when its scale first fell to :data:`NEARLY_STOPPED` or below [s] (NaN:
            never).
        open: it still applied at the last cycle seen.
    """

    first: Limit
    closest: Limit
    start: float
    last: float
    period: float
    cycles: int = 1
    min_scale: float = float("nan")
    stopped_s: float = float("nan")
    open: bool = True

    @property
    def duration(self) -> float:
        """How long it applied [s]: from its first cycle to the end of its last."""
        return self.last - self.start + self.period


class LimitHistory:
    """The episodes of a run's limits, fed once per control cycle (:meth:`add`).

    Args:
        period: the control period [s].
    """

    def __init__(self, period: float) -> None:
        self.period = float(period)
        self.episodes: list[Episode] = []
        self._open: dict[tuple[str, str], Episode] = {}
        self.t_end = math.nan  # the last cycle's time [s]

    def add(self, t: float, limits: Iterable[Limit]) -> tuple[list[Limit], list[Episode]]:
        """Record the limits of the cycle at time t [s]; returns (the limits that began
        this cycle, the episodes that ended with the cycle before)."""
        self.t_end = float(t)
        began: list[Limit] = []
        seen: set[tuple[str, str]] = set()
        for limit in limits:
            if limit.key in seen:  # (one per key and cycle; the first wins)
                continue
            seen.add(limit.key)
            episode = self._open.get(limit.key)
            if episode is None:
                episode = Episode(limit, limit, float(t), float(t), self.period)
                self._open[limit.key] = episode
                self.episodes.append(episode)
                began.append(limit)
            else:
                episode.last, episode.cycles = float(t), episode.cycles + 1
                if limit.kind not in _CLOSER_IS_SMALLER or _closer(limit, episode.closest):
                    episode.closest = limit
            if limit.scale <= NEARLY_STOPPED and math.isnan(episode.stopped_s):
                episode.stopped_s = float(t)
            if math.isfinite(limit.scale):
                episode.min_scale = (
                    limit.scale
                    if math.isnan(episode.min_scale)
                    else min(episode.min_scale, limit.scale)
                )
        ended = [e for key, e in self._open.items() if key not in seen]
        for episode in ended:
            episode.open = False
            del self._open[episode.first.key]
        return began, ended

    def active(self) -> list[Episode]:
        """The episodes that applied at the last cycle, oldest first."""
        return sorted(self._open.values(), key=lambda e: e.start)

    def summary(self) -> list[dict[str, object]]:
        """One entry per (kind, joint), in order of first appearance: kind, joint, label,
        first_s (when it first began), total_s (time it applied, all episodes), episodes,
        last_end_s (end of its last episode), to_the_end (still applying when the run
        ended), min_margin / closest (the closest it came, as a number and a sentence),
        min_scale, stopped_s (when its scale first fell to 5 % or below, NaN: never), text
        (the sentence when it first began)."""
        by_key: dict[tuple[str, str], list[Episode]] = {}
        for episode in self.episodes:
            by_key.setdefault(episode.first.key, []).append(episode)
        out = []
        for (kind, joint), episodes in by_key.items():
            closest = [e.closest for e in episodes]
            if kind in _CLOSER_IS_SMALLER:
                best = min(closest, key=lambda x: x.margin if math.isfinite(x.margin) else math.inf)
            else:
                best = closest[-1]
            scales = [e.min_scale for e in episodes if math.isfinite(e.min_scale)]
            stops = [e.stopped_s for e in episodes if math.isfinite(e.stopped_s)]
            last = episodes[-1]
            # an episode open at the run's last sample lasts to it (its command is not run)
            durations = [
                (self.t_end - e.start) if e.open and math.isfinite(self.t_end) else e.duration
                for e in episodes
            ]
            end = last.start + durations[-1]
            out.append(
                {
                    "kind": kind,
                    "joint": joint,
                    "label": episodes[0].first.label,
                    "first_s": round(episodes[0].start, 9),
                    "total_s": round(sum(durations), 9),
                    "episodes": len(episodes),
                    "last_end_s": round(end, 9),
                    "to_the_end": last.open,
                    "min_margin": best.margin,
                    "closest": best.text,
                    "min_scale": min(scales) if scales else math.nan,
                    "stopped_s": round(stops[0], 9) if stops else math.nan,
                    "text": episodes[0].first.text,
                }
            )
        return out


def _closer(a: Limit, b: Limit) -> bool:
    """a is closer to its limit than b (NaN margins are never closer)."""
    return math.isfinite(a.margin) and (not math.isfinite(b.margin) or a.margin < b.margin)


def describe(entry: dict[str, object]) -> str:
    """One line of :meth:`LimitHistory.summary`'s entry: "flipper_height range end: from
    0.825 s for 1.43 s (to 2.25 s); closest: flipper_height at 1.3 % of its range from its
    upper end; speed × 0.00"."""
    first, total = float(entry["first_s"]), float(entry["total_s"])  # type: ignore[arg-type]
    n = int(entry["episodes"])  # type: ignore[call-overload]
    last_end = float(entry["last_end_s"])  # type: ignore[arg-type]
    end = "the end of the run" if entry["to_the_end"] else f"{last_end:.3f} s"
    when = (
        f"from {first:.3f} s for {total:.3g} s (until {end})"
        if n == 1
        else f"from {first:.3f} s, {n} times, {total:.3g} s in all (the last until {end})"
    )
    parts = [f"{entry['label']}: {when}"]
    if entry["kind"] in _CLOSER_IS_SMALLER and entry["closest"]:
        parts.append(f"closest: {entry['closest']}")
    elif entry["text"]:
        parts.append(str(entry["text"]))
    scale, stopped = float(entry["min_scale"]), float(entry["stopped_s"])  # type: ignore[arg-type]
    if math.isfinite(stopped) and scale > 0.0:
        parts.append(f"speed below 5 % from {stopped:.3f} s (down to × {scale:.2g})")
    elif math.isfinite(stopped):
        parts.append(f"the arm stopped (speed × 0) from {stopped:.3f} s")
    elif math.isfinite(scale) and scale < 1.0:
        parts.append(f"speed down to × {scale:.2g}")
    return "; ".join(parts)


__all__ = ["KINDS", "Episode", "Limit", "LimitHistory", "describe"]


def why(limits: Iterable[Limit], message: str = "") -> str:
    """Why the arm slows or stops, in one line: the limits' texts, the most binding (lowest
    scale) first, else ``message`` (the controller's; "" when following freely)."""
    ordered = sorted(limits, key=lambda lim: 1.0 if math.isnan(lim.scale) else lim.scale)
    return "; ".join(lim.text for lim in ordered if lim.text) or message
