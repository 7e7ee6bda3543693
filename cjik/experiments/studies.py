r"""Studies behind the README's tables: the opening error against the control rate.

The velocity-level constraint H V_0r = −k c holds at each sample, but over one control
period the joints carry the insertion point along a curve, so the opening's distance
from the link axis grows with the period T. The discrete-time form (default,
:mod:`cjik.solvers.base`) makes c(q + θ̇ T) decay exactly. :func:`rate_study` runs
both forms (and the paper's law, k = 0) in kinematic closed loops (q ← q + θ̇ T, the
ideal robot: what remains is the law's own error) on three moves — a 3 cm
figure-eight, a move along the link axis, an orientation wobble — at several rates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cjik.constraints.insertion import InsertionConstraint
from cjik.control.pose import PoseLaw
from cjik.control.trajectories import Bump, Figure8, Trajectory, Wobble
from cjik.model.robot import load_robot
from cjik.sim.loop import ClosedLoop, SimOptions
from cjik.sim.scene import build_scene
from cjik.solvers import make_solver

#: name -> (trajectory, duration [s])
MOVES: dict[str, tuple[Trajectory, float]] = {
    "figure-eight 3 cm": (Figure8(0.03, 20.0, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), "world"), 20.0),
    "along the axis 4 cm": (Bump(0.04, 10.0), 20.0),
    "wobble ±10°": (Wobble(10.0, 10.0, (1.0, 0.0, 0.0), "insertion"), 20.0),
}

#: form name -> solver options
FORMS: dict[str, dict[str, object]] = {
    "paper (k = 0)": {"drift_gain": 0.0, "discrete": False},
    "velocity, k = 10/s": {"drift_gain": 10.0, "discrete": False},
    "discrete, k = 10/s": {"drift_gain": 10.0, "discrete": True},
}


@dataclass(frozen=True)
class RateResult:
    """Largest distance of the opening's centre from the link axis over one run [m]."""

    move: str
    form: str
    solver: str
    rate: float
    axis_distance: float
    statuses: tuple[str, ...]


def axis_distance_run(
    solver_name: str,
    trajectory: Trajectory,
    duration: float,
    rate: float,
    options: dict[str, object],
    kind: str = "point",
) -> tuple[float, tuple[str, ...]]:
    """Kinematic closed loop from the robot's home with the material insertion point
    ("point") or the sliding one ("opening"): (the largest distance of the opening's
    centre from the link axis at any depth [m], the statuses seen)."""
    from cjik.constraints.opening import OpeningConstraint

    robot = load_robot("rosi_gen3")
    material = InsertionConstraint(robot)
    scene = build_scene(robot, robot.q_home, material, structure=False)
    axis = OpeningConstraint(robot, centre=scene.opening_centre)  # the link's line
    constraint = axis if kind == "opening" else material
    solver = make_solver(solver_name, robot, constraint, **options)
    loop = ClosedLoop(
        robot,
        scene,
        solver,
        trajectory,
        PoseLaw(5.0, 5.0),
        rate=rate,
        duration=duration,
        options=SimOptions(mode="kinematic", saturate=False),
    )
    log = loop.run()
    distance = max(axis.axis_distance(q) for q in log.q)
    return distance, tuple(sorted(set(log.status.tolist())))


def rate_study(
    rates: tuple[float, ...] = (40.0, 10.0),
    solvers: tuple[str, ...] = ("cj", "qp"),
    moves: dict[str, tuple[Trajectory, float]] | None = None,
    forms: dict[str, dict[str, object]] | None = None,
) -> list[RateResult]:
    """Every move × form × solver × rate (see the module docstring)."""
    results = []
    for move, (trajectory, duration) in (moves or MOVES).items():
        for form, options in (forms or FORMS).items():
            for solver in solvers:
                for rate in rates:
                    d, statuses = axis_distance_run(solver, trajectory, duration, rate, options)
                    results.append(RateResult(move, form, solver, rate, d, statuses))
    return results


def rate_table(results: list[RateResult]) -> str:
    """A Markdown table: rows move × form, columns solver @ rate, cells max distance [mm]."""
    columns = sorted({(r.solver, r.rate) for r in results}, key=lambda c: (c[0], -c[1]))
    rows: dict[tuple[str, str], dict[tuple[str, float], float]] = {}
    for r in results:
        rows.setdefault((r.move, r.form), {})[(r.solver, r.rate)] = r.axis_distance
    header = "| move | form | " + " | ".join(f"{s} @ {rate:g} Hz" for s, rate in columns) + " |"
    lines = [header, "|" + "---|" * (2 + len(columns))]
    for (move, form), cells in rows.items():
        values = " | ".join(f"{cells[c] * 1e3:.2e}" for c in columns)
        lines.append(f"| {move} | {form} | {values} |")
    return "\n".join(lines) + "\n\nmax distance of the opening's centre from the link axis [mm]"


def as_records(results: list[RateResult]) -> list[dict[str, object]]:
    """JSON-friendly records."""
    return [
        {
            "move": r.move,
            "form": r.form,
            "solver": r.solver,
            "rate_hz": r.rate,
            "axis_distance_mm": r.axis_distance * 1e3,
            "statuses": list(r.statuses),
        }
        for r in results
    ]


@dataclass(frozen=True)
class DeeperAndSwing:
    r"""5 cm deeper along the link and back (a Bump in F_r), plus a sideways swing.

    .. math::  p_d = p_0 - \tfrac{D}{2}(1 - \cos\varphi)\, z_r + S \sin\varphi\, x_r,
               \quad \varphi = 2\pi t / P

    with z_r, x_r F_r's axes at t = 0. S = 0 is the plain deeper-and-back move.
    """

    depth: float = 0.05
    swing: float = 0.0
    period: float = 20.0

    def bind(self, start, insertion_rotation):  # type: ignore[no-untyped-def]
        import math

        import pinocchio as pin

        z, x = insertion_rotation[:, 2], insertion_rotation[:, 0]
        p0, R0, w = start.translation.copy(), start.rotation.copy(), 2 * math.pi / self.period

        def reference(t: float):  # type: ignore[no-untyped-def]
            phi = w * t
            p = p0 - 0.5 * self.depth * (1 - math.cos(phi)) * z + self.swing * math.sin(phi) * x
            v = -0.5 * self.depth * w * math.sin(phi) * z + self.swing * w * math.cos(phi) * x
            return pin.SE3(R0, p), np.concatenate([v, np.zeros(3)])

        return reference


SLIDING_MOVES: dict[str, DeeperAndSwing] = {
    "5 cm deeper and back": DeeperAndSwing(0.05, 0.0),
    "5 cm deeper and back, 2 cm swing": DeeperAndSwing(0.05, 0.02),
}


SLIDING_FORMS: dict[str, tuple[str, dict[str, object]]] = {
    "paper: material F_r, k = 0": ("point", {"drift_gain": 0.0, "discrete": False}),
    "material F_r, velocity k = 10/s": ("point", {"drift_gain": 10.0, "discrete": False}),
    "sliding point, velocity k = 10/s": ("opening", {"drift_gain": 10.0, "discrete": False}),
    "material F_r, discrete": ("point", {}),
    "sliding point, discrete": ("opening", {}),
}


def sliding_run(
    kind: str,
    solver_name: str,
    move: DeeperAndSwing,
    options: dict[str, object],
    rate: float = 40.0,
) -> float:
    """:func:`axis_distance_run` of one sliding move: the largest axis distance [m]."""
    return axis_distance_run(solver_name, move, move.period, rate, options, kind)[0]


def sliding_table(solvers: tuple[str, ...] = ("cj", "qp")) -> str:
    """Markdown: the forms of :data:`SLIDING_FORMS` on the moves of :data:`SLIDING_MOVES`."""
    columns = [f"{m} ({s})" for m in SLIDING_MOVES for s in solvers]
    lines = ["| constraint | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for form, (kind, options) in SLIDING_FORMS.items():
        cells = [
            f"{sliding_run(kind, s, move, options) * 1e3:.2e}"
            for move in SLIDING_MOVES.values()
            for s in solvers
        ]
        lines.append(f"| {form} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + (
        "\n\nmax distance of the opening's centre from the link axis [mm] (40 Hz, kinematic)"
    )


def saturation_sample(n: int = 160, seed: int = 7, dt: float = 0.025) -> dict[str, dict]:
    """Saturated teleoperation steps near the start posture, one step each: postures within
    ±0.3 rad (±3 cm of flipper height) of ``home``, the opening 0.2–2 mm off the link axis,
    commands of 0.3 m/s and 1 rad/s in random directions, ``dt`` = 25 ms; both solvers at
    their defaults. Per solver: the status counts, how many steps predicted a larger
    opening error than standing still, and the largest ratio of the two (measured here
    with Pinocchio at q + θ̇T)."""
    robot = load_robot("rosi_gen3")
    rng = np.random.default_rng(seed)
    spread = np.where(np.arange(robot.nv) == robot.flipper_index, 0.03, 0.3)
    out: dict[str, dict] = {
        name: {"statuses": {}, "grew": 0, "max_ratio": 0.0} for name in ("cj", "qp")
    }
    for _ in range(n):
        q = np.clip(
            robot.q_home + rng.uniform(-1.0, 1.0, robot.nv) * spread, *robot.position_limits
        )
        direction = rng.normal(size=2)
        offset = rng.uniform(0.2e-3, 2e-3) * direction / np.linalg.norm(direction)
        v, w = rng.normal(size=3), rng.normal(size=3)
        twist = np.r_[0.3 * v / np.linalg.norm(v), 1.0 * w / np.linalg.norm(w)]
        for name, row in out.items():
            c = InsertionConstraint(robot)
            oMr = c.pose(q)
            c.engage(q, opening=oMr.translation - oMr.rotation @ np.r_[offset, 0.0])
            sol = make_solver(name, robot, c).solve(q, twist, dt)
            row["statuses"][sol.status.value] = row["statuses"].get(sol.status.value, 0) + 1
            before = float(np.linalg.norm(c.error(q)))
            after = float(np.linalg.norm(c.error(q + sol.qdot * dt)))
            row["grew"] += after > before + 1e-12
            row["max_ratio"] = max(row["max_ratio"], after / before)
    return out
