"""A differential check of the compiled step against the readable path on random steps.

Each step draws a posture (a quarter of them within a few hundredths of a radian of a range
end), a twist of random direction and a magnitude from 1e-6 to saturating, a control period
from 1/100 to 1/10 s, an opening up to 3 mm off the link axis, and solves it with the
kernel and the readable solver of the same options, each twice. It counts where they
differ (θ̇ beyond ``tol``, status, conditions, active bounds), values beyond a bound on
either path, and answers that change when the same step is solved again.

``python -m cjik.experiments.differential --steps 20000`` runs it on the redundant 10-DOF
platform (r = 2) and prints the counts. ``--limits ros2_kortex`` loads the robot with that
limit profile and gives every step a random previous speed that holds the constraint
(``previous=``: the acceleration bounds, zero outside them on most steps) — ``accelerating``
counts those.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from cjik.constraints.insertion import InsertionConstraint
from cjik.limits import step_bounds
from cjik.model.robot import load_robot
from cjik.solvers import kernel, make_solver
from cjik.solvers.base import Solution

#: constraint settings of the check (keyword arguments of InsertionConstraint)
SETTINGS: dict[str, dict[str, object]] = {
    "xy": {},
    "x+rz": {"axes": ("x", "rz")},
    "yx": {"axes": ("y", "x")},
    "xz, forearm": {"body": "forearm_link", "axes": "xz"},
}


@dataclass
class Report:
    """Counts of a differential check."""

    steps: int = 0
    kernel_answered: int = 0
    handbacks: Counter[str] = field(default_factory=Counter)
    qdot_differs: int = 0
    worst_qdot: float = 0.0
    status_differs: int = 0
    active_differs: int = 0
    beyond_bound_kernel: int = 0
    beyond_bound_readable: int = 0
    not_repeatable: int = 0
    statuses: Counter[str] = field(default_factory=Counter)
    accelerating: int = 0  #: steps whose bounds exclude zero (the acceleration bounds)


def _beyond(solution: Solution) -> bool:
    return solution.bound_violation > 0.0


def check(
    robot_name: str = "rosi_gen3_10dof",
    solver: str = "qp",
    steps: int = 20_000,
    seed: int = 0,
    tol: float = 1e-9,
    settings: tuple[str, ...] = ("xy", "x+rz"),
    discrete: tuple[bool, ...] = (True, False),
    limits: str = "urdf",
) -> Report:
    """Run the check (module docstring); needs the compiled kernel. With a ``limits``
    profile that has acceleration limits, each step gets a previous speed: a random one up
    to the speed limits that holds A θ̇ = 0 at q (a loop's last command does)."""
    if not kernel.available():
        raise RuntimeError(kernel.status())
    rng = np.random.default_rng(seed)
    robot = load_robot(robot_name, limits=limits)
    accelerating = robot.limits.bounds_acceleration
    lo, hi = robot.position_limits
    report = Report()
    per_case = 50  # steps per (posture neighbourhood, solver pair)
    while report.steps < steps:
        options = SETTINGS[settings[int(rng.integers(len(settings)))]]
        form = bool(discrete[int(rng.integers(len(discrete)))])
        q0 = robot.q_home + rng.normal(size=robot.nv) * 0.15
        q0 = np.clip(q0, lo + 1e-3, hi - 1e-3)
        opening = InsertionConstraint(robot, **options).pose(q0).translation
        opening = opening + rng.uniform(-1.0, 1.0, size=3) * 3e-3 * rng.uniform()
        fast, slow = (
            make_solver(
                solver, robot, InsertionConstraint(robot, **options, opening=opening),
                fast=f, discrete=form,
            )
            for f in (True, False)
        )  # fmt: skip
        fast.solve(q0, np.zeros(6), 0.025)  # (the first solve engages: the readable path)
        slow.solve(q0, np.zeros(6), 0.025)
        for _ in range(min(per_case, steps - report.steps)):
            q = q0 + rng.normal(size=robot.nv) * 0.02
            if rng.uniform() < 0.25:  # near a range end
                j = int(rng.integers(robot.nv))
                end = hi[j] if rng.uniform() < 0.5 else lo[j]
                if np.isfinite(end):
                    q[j] = end - np.sign(end - q0[j]) * rng.uniform(0.0, 0.03)
            q = np.clip(q, lo, hi)
            direction = rng.normal(size=6)
            twist = direction / np.linalg.norm(direction) * 10 ** rng.uniform(-6.0, 0.3)
            dt = float(10 ** rng.uniform(-2.0, -1.0))
            previous = None
            if accelerating:
                # a previous command that kept the link in the opening (as a loop's does):
                # a random speed, up to the speed limits, made to hold A θ̇ = 0 at q
                v = robot.velocity_limits
                previous = rng.uniform(-1.0, 1.0, robot.nv) * v * rng.choice([0.05, 0.3, 1.0])
                A = slow.constraint.jacobian(q)
                previous = previous - np.linalg.lstsq(A, A @ previous, rcond=None)[0]
                previous = np.clip(previous, -v, v)
                lower, upper = step_bounds(robot, q, dt, previous)
                report.accelerating += bool(np.any(lower > 0.0) or np.any(upper < 0.0))
            before = Counter(fast._fast.handbacks)
            a1, a2 = fast.solve(q, twist, dt, previous), fast.solve(q, twist, dt, previous)
            b1, b2 = slow.solve(q, twist, dt, previous), slow.solve(q, twist, dt, previous)
            report.steps += 1
            handed = Counter(fast._fast.handbacks) - before
            report.handbacks.update(handed)
            report.kernel_answered += not handed
            diff = float(np.max(np.abs(a1.qdot - b1.qdot)))
            report.worst_qdot = max(report.worst_qdot, diff)
            report.qdot_differs += diff > tol
            report.status_differs += a1.conditions != b1.conditions
            report.active_differs += a1.active_bounds != b1.active_bounds
            report.beyond_bound_kernel += _beyond(a1)
            report.beyond_bound_readable += _beyond(b1)
            report.not_repeatable += not (
                np.array_equal(a1.qdot, a2.qdot) and np.array_equal(b1.qdot, b2.qdot)
            )
            report.statuses[b1.status.value] += 1
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="rosi_gen3_10dof")
    parser.add_argument("--solver", default="qp")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limits", default="urdf", help="limit profile (urdf, ros2_kortex)")
    args = parser.parse_args(argv)
    report = check(args.robot, args.solver, args.steps, args.seed, limits=args.limits)
    counts = {name: dict(v) if isinstance(v, Counter) else v for name, v in vars(report).items()}
    print(json.dumps(counts, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
