r"""``cjik bench``: per-step cost of every solver and QP backend against a mink baseline.

Workload: the paper's task (5 cm sine, 40 Hz) run once in a kinematic closed loop; every
entry then solves the same sequence of (q_k, ū_k), interleaved step by step in one
process, so machine noise hits all of them alike. A step is everything a control loop
pays: kinematics update, build, solve (and checks).

Entries: each registered cjik solver at its defaults (discrete-time form on), the
velocity-level variant of "cj" and "qp" (``discrete=False``: the same problem mink
solves), "qp" with every available backend, and mink 1.3's ``solve_ik`` with
``cjik.mink.InsertionTask`` as a hard constraint, a ``FrameTask`` on the end effector (its
target the desired pose), ``VelocityLimit``, ``ConfigurationLimit`` and
``cjik.mink.FlipperSpeedLimit`` (the 45 °/s flipper bound at the current angle, which
makes it the same bounds), for every backend; the step includes
``Configuration.update(q)``.

The floor is the Pinocchio kinematics update a step needs: ``computeJointJacobians``,
the two frame Jacobians (end effector, F_a) and F_a's placement. Every entry's
constraint residual (|A θ̇ − target|, computed here for mink) and bound violation
(against :func:`cjik.limits.step_bounds`, computed here for everyone) are reported
beside its time, so speed is never bought with accuracy. The batch row is the cost per
configuration of :func:`cjik.batch.evaluate` on N configurations at once.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import mink
import mujoco
import numpy as np
import pinocchio as pin

from .backends import available_backends
from .batch import evaluate
from .constraint import InsertionConstraint
from .control import PoseLaw
from .exceptions import InvalidInputError
from .limits import bound_violation, step_bounds
from .robot import Robot, load_robot
from .solvers import available_solvers, make_solver
from .trajectories import Sine

DT = 1.0 / 40.0
DRIFT_GAIN = 10.0

StepFunction = Callable[[int], tuple[np.ndarray, dict[str, float], float]]


@dataclass
class Row:
    """Timings [s] and accuracy of one entry over the run."""

    name: str
    times: list[float] = field(default_factory=list)
    splits: dict[str, list[float]] = field(default_factory=dict)
    residual: float = 0.0
    violation: float = 0.0
    failures: int = 0

    def summary(self, baseline: float, floor: float) -> dict[str, object]:
        t = np.array(self.times) * 1e6
        median = float(np.median(t))
        return {
            "name": self.name,
            "median_us": median,
            "p99_us": float(np.percentile(t, 99)),
            "max_us": float(t.max()),
            "x_mink": baseline / median if baseline else float("nan"),
            "x_floor": median / floor if floor else float("nan"),
            "split_us": {k: float(np.median(v)) * 1e6 for k, v in self.splits.items()},
            "constraint_residual": self.residual,
            "bound_violation": self.violation,
            "failed_steps": self.failures,
        }


def workload(robot: Robot, steps: int) -> tuple[np.ndarray, np.ndarray, list[pin.SE3], np.ndarray]:
    """(q_k, ū_k, desired poses, opening) along the paper's sine in a kinematic 40 Hz loop."""
    c = InsertionConstraint(robot)
    solver = make_solver("cj", robot, c)
    law = PoseLaw(5.0, 5.0)
    q = robot.q_home.copy()
    c.engage(q)
    reference = Sine(0.05, 40.0).bind(robot.ee_pose(q), c.pose(q).rotation)
    qs, twists, targets = [], [], []
    for k in range(steps):
        target, twist_d = reference((k % 1600) * DT)
        u = law(robot.ee_pose(q), target, twist_d[:3], twist_d[3:])
        qs.append(q.copy())
        twists.append(u)
        targets.append(target)
        q = q + solver.solve(q, u, DT).qdot * DT
    return np.array(qs), np.array(twists), targets, np.array(c.opening)


class Bench:
    """Build the entries for one workload and time them interleaved."""

    def __init__(self, steps: int, robot_name: str = "rosi_gen3") -> None:
        if not isinstance(steps, int) or steps < 2:
            raise InvalidInputError(f"steps must be an int >= 2, got {steps!r}")
        self.robot = load_robot(robot_name)
        self.steps = steps
        self.qs, self.twists, self.targets, self.opening = workload(self.robot, steps)
        self.bounds = [step_bounds(self.robot, q, DT) for q in self.qs]
        self.rows: list[Row] = []
        self.entries: list[tuple[Row, StepFunction]] = []

    def _constraint(self) -> InsertionConstraint:
        return InsertionConstraint(self.robot, opening=self.opening)

    # -- entries ------------------------------------------------------------------
    def add_floor(self) -> None:
        robot = self.robot
        model, data, ee = robot.model, robot.model.createData(), robot.ee_frame_id
        fa = InsertionConstraint(robot).frame_id
        LWA, LOCAL = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED, pin.ReferenceFrame.LOCAL

        def step(k: int) -> tuple[np.ndarray, dict[str, float], float]:
            q = self.qs[k]
            pin.computeJointJacobians(model, data, q)
            pin.getFrameJacobian(model, data, ee, LWA)
            pin.getFrameJacobian(model, data, fa, LOCAL)
            pin.updateFramePlacement(model, data, fa)
            return np.zeros(robot.nv), {}, 0.0

        self._add("floor: Pinocchio kinematics update", step, check=False)

    def add_solver(self, label: str, name: str, **options: object) -> None:
        solver = make_solver(name, self.robot, self._constraint(), **options)

        def step(k: int) -> tuple[np.ndarray, dict[str, float], float]:
            sol = solver.solve(self.qs[k], self.twists[k], DT)
            return sol.qdot, sol.timings, sol.constraint_residual

        self._add(label, step)

    def add_mink(self, backend: str) -> None:
        from . import mink as cm

        robot = self.robot
        model = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
        configuration = mink.Configuration(model, self.qs[0])
        c = self._constraint()
        insertion = cm.InsertionTask.from_drift_gain(c, DRIFT_GAIN, DT)
        frame = mink.FrameTask(robot.ee_site, "site", position_cost=1.0, orientation_cost=1.0)
        limits = [
            mink.VelocityLimit(
                model, dict(zip(robot.joint_names, robot.velocity_limits, strict=True))
            ),
            mink.ConfigurationLimit(model),
            cm.FlipperSpeedLimit(robot),
        ]
        settings = {"daqp": {"primal_tol": 1e-12}, "proxqp": {"eps_abs": 1e-11, "eps_rel": 0.0}}
        settings["osqp"] = {"eps_abs": 1e-11, "eps_rel": 0.0, "polishing": False}
        extra = settings.get(backend, {})

        def step(k: int) -> tuple[np.ndarray, dict[str, float], float]:
            q = self.qs[k]
            t0 = time.perf_counter()
            configuration.update(q)
            T = self.targets[k]
            frame.set_target(
                mink.SE3.from_rotation_and_translation(
                    mink.SO3.from_matrix(T.rotation), T.translation
                )
            )
            t1 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                qdot = mink.solve_ik(configuration, [frame], DT, backend, damping=1e-10, limits=limits,
                                     constraints=[insertion], **extra)  # fmt: skip
            t2 = time.perf_counter()
            A = c.jacobian(q)
            residual = float(np.max(np.abs(A @ qdot + DRIFT_GAIN * c.error(q))))
            return qdot, {"kinematics": t1 - t0, "solve": t2 - t1}, residual

        self._add(f"mink solve_ik [{backend}]", step)

    def _add(self, label: str, step: StepFunction, check: bool = True) -> None:
        row = Row(label)
        self.rows.append(row)

        def timed(k: int) -> None:
            t0 = time.perf_counter()
            try:
                qdot, splits, residual = step(k)
            except Exception:  # a backend that fails on a step counts, the run goes on
                row.failures += 1
                return
            row.times.append(time.perf_counter() - t0)
            for name, value in splits.items():
                row.splits.setdefault(name, []).append(value)
            if check:
                lower, upper = self.bounds[k]
                row.residual = max(row.residual, residual)
                row.violation = max(row.violation, bound_violation(qdot, lower, upper))

        self.entries.append((row, timed))

    # -- the run -------------------------------------------------------------------
    def run(self) -> None:
        """Every entry on step k before any on step k + 1 (rotating the order)."""
        n = len(self.entries)
        for k in range(self.steps):
            for j in range(n):
                self.entries[(j + k) % n][1](k)

    def batch_row(self, configurations: int = 10_000) -> dict[str, object]:
        """Per-configuration cost of batch evaluation vs the floor loop, same run."""
        robot = self.robot
        rng = np.random.default_rng(0)
        qs = np.array([robot.random_configuration(rng, 0.05) for _ in range(configurations)])
        twists = rng.normal(size=(configurations, 6)) * 0.05
        c = InsertionConstraint(robot)
        model, data, ee, fa = robot.model, robot.model.createData(), robot.ee_frame_id, c.frame_id
        LWA, LOCAL = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED, pin.ReferenceFrame.LOCAL
        floor_times, batch_times = [], []
        for _ in range(3):  # interleaved repeats, best of each
            t0 = time.perf_counter()
            for q in qs:
                pin.computeJointJacobians(model, data, q)
                pin.getFrameJacobian(model, data, ee, LWA)
                pin.getFrameJacobian(model, data, fa, LOCAL)
                pin.updateFramePlacement(model, data, fa)
            floor_times.append((time.perf_counter() - t0) / configurations)
            t0 = time.perf_counter()
            evaluate(robot, c, qs, twists)
            batch_times.append((time.perf_counter() - t0) / configurations)
        floor, batch = min(floor_times), min(batch_times)
        return {
            "configurations": configurations,
            "per_configuration_us": batch * 1e6,
            "floor_loop_us": floor * 1e6,
            "x_floor": batch / floor,
        }


def run_bench(steps: int = 1000, batch: int = 10_000) -> dict[str, object]:
    """Build every entry, run them interleaved, and summarise (see the module docstring)."""
    bench = Bench(steps)
    bench.add_floor()
    for name in ("cj", "cj-paper", "qp"):
        if name in available_solvers():
            bench.add_solver(name, name)
    bench.add_solver("cj (velocity level)", "cj", discrete=False)
    bench.add_solver("qp (velocity level)", "qp", discrete=False)
    for backend in available_backends():
        if backend != "daqp":
            bench.add_solver(f"qp [{backend}]", "qp", backend=backend)
    for backend in available_backends():
        bench.add_mink(backend)
    bench.run()
    floor_row = bench.rows[0]
    floor = float(np.median(floor_row.times)) * 1e6
    mink_rows = [r for r in bench.rows if r.name.startswith("mink") and r.times]
    baseline_row = min(mink_rows, key=lambda r: np.median(r.times)) if mink_rows else None
    baseline = float(np.median(baseline_row.times)) * 1e6 if baseline_row else 0.0
    return {
        "steps": steps,
        "floor_us": floor,
        "baseline": baseline_row.name if baseline_row else None,
        "baseline_us": baseline,
        "rows": [r.summary(baseline, floor) for r in bench.rows],
        "batch": bench.batch_row(batch) if batch else None,
    }


def format_report(report: dict[str, object]) -> str:
    """The bench as a Markdown table."""
    lines = [
        f"{report['steps']} steps of the paper's task, interleaved; baseline: {report['baseline']} "
        f"({report['baseline_us']:.1f} µs); floor: {report['floor_us']:.2f} µs",
        "",
        "| entry | median µs | p99 µs | max µs | × faster than mink | × floor | kinematics / build / solve µs | constraint residual | bound violation |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:  # type: ignore[union-attr]
        split = r["split_us"]
        parts = " / ".join(
            f"{split[k]:.1f}" if k in split else "–" for k in ("kinematics", "build", "solve")
        )
        failed = f" ({r['failed_steps']} failed)" if r["failed_steps"] else ""
        lines.append(
            f"| {r['name']}{failed} | {r['median_us']:.1f} | {r['p99_us']:.1f} | {r['max_us']:.1f} | "
            f"{r['x_mink']:.2f} | {r['x_floor']:.1f} | {parts} | {r['constraint_residual']:.1e} | "
            f"{r['bound_violation']:.1e} |"
        )
    b = report.get("batch")
    if b:
        lines += [
            "",
            f"batch evaluation of {b['configurations']} configurations (J_r's singular values, "
            f"condition, rank and θ̇): {b['per_configuration_us']:.2f} µs per configuration, "
            f"{b['x_floor']:.2f} × the Pinocchio update loop alone ({b['floor_loop_us']:.2f} µs)",
        ]
    return "\n".join(lines)
