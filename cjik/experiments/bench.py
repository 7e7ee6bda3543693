r"""``cjik bench``: per-step cost of every solver and QP backend against a mink baseline.

Workload: the paper's task (5 cm sine, 40 Hz) run once in a kinematic closed loop; every
entry then solves the same sequence of (q_k, ū_k), interleaved in one process, twice:

- the warm pass: in each round every entry runs a block of consecutive steps (20 by
  default), the entries in a fresh random order per round — a solver called step after
  step, as in a control loop or a sweep;
- the cold pass: every entry on step k before any on step k + 1, in a fresh random order
  per step — each step starts from what up to a dozen other solvers left in the caches,
  which costs a small step tens of µs (the floor 2.4 → 5.3 µs), a large one about as much.

A step is everything a control loop pays: kinematics update, build, solve (and checks).

Entries: each registered cjik solver at its defaults (discrete-time form on), the
velocity-level variant of "cj" and "qp" (``discrete=False``: the same problem mink
solves), "cj" and "qp" without their compiled kernel (``fast=False``: the readable path),
"qp" on commands 40 times larger (the joint speed bounds are reached on every step, so
the QP calls DAQP), "qp" with every available backend, and mink 1.3's ``solve_ik`` with
``cjik.integrations.mink.InsertionTask`` as a hard constraint, a ``FrameTask`` on the end effector (its
target the desired pose), ``VelocityLimit``, ``ConfigurationLimit`` and
``cjik.integrations.mink.FlipperSpeedLimit`` (the 45 °/s flipper bound over the step, which
makes it the same bounds), for every backend; the step includes
``Configuration.update(q)``.

The floor is the Pinocchio kinematics update a step needs: ``computeJointJacobians``,
the two frame Jacobians (end effector, F_a) and F_a's placement. Every entry's
residual against what it promises (velocity level: |A θ̇ + k c| [m/s], computed here for
mink; the discrete-time form: |c(q + θ̇T) − g| [m]) and bound violation
(against :func:`cjik.limits.step_bounds`, computed here for everyone) are reported
beside its time, so speed is never bought with accuracy. The batch row is the cost per
configuration of :func:`cjik.analysis.batch.evaluate` on N configurations at once.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

from cjik.optional import require

require("mujoco", "sim", "cjik.experiments.bench")

import mink  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from cjik.analysis.batch import evaluate  # noqa: E402
from cjik.constraints.insertion import InsertionConstraint  # noqa: E402
from cjik.control.pose import PoseLaw  # noqa: E402
from cjik.control.trajectories import Sine  # noqa: E402
from cjik.exceptions import InvalidInputError  # noqa: E402
from cjik.limits import bound_violation, step_bounds  # noqa: E402
from cjik.model.robot import Robot, load_robot  # noqa: E402
from cjik.solvers import available_solvers, kernel, make_solver  # noqa: E402
from cjik.solvers.backends import available_backends  # noqa: E402

DT = 1.0 / 40.0
DRIFT_GAIN = 10.0

#: one timed step: what the clock covers returns a result, which ``unpack`` (after the clock
#: stops) turns into (θ̇, the entry's own split of the time, its reported residual)
StepFunction = Callable[[int], object]
Unpack = Callable[[object], tuple[np.ndarray, dict[str, float], float | None]]


@dataclass
class Row:
    """Timings [s] and accuracy of one entry over the run."""

    name: str
    times: list[float] = field(default_factory=list)  # the warm pass
    cold_times: list[float] = field(default_factory=list)  # the cold pass
    splits: dict[str, list[float]] = field(default_factory=dict)
    residual: float = 0.0
    violation: float = 0.0
    failures: int = 0
    promise: str = "velocity"  # what the residual measures: "velocity" or "discrete"
    solver: object = None  # a cjik solver entry (its compiled step counts its handbacks)

    def median(self, cold: bool = False) -> float:
        """Median step time [µs] of the warm (or cold) pass (NaN if it has none)."""
        t = self.cold_times if cold else self.times
        return float(np.median(t)) * 1e6 if t else float("nan")

    def summary(
        self, baseline: float, floor: float, cold_baseline: float, cold_floor: float
    ) -> dict[str, object]:
        t = np.array(self.times) * 1e6
        median, cold = self.median(), self.median(cold=True)
        return {
            "name": self.name,
            "median_us": median,
            "p99_us": float(np.percentile(t, 99)),
            "max_us": float(t.max()),
            "x_mink": baseline / median if baseline else float("nan"),
            "x_floor": median / floor if floor else float("nan"),
            "cold_median_us": cold,
            "cold_p99_us": float(np.percentile(np.array(self.cold_times) * 1e6, 99))
            if self.cold_times
            else float("nan"),
            "cold_x_mink": cold_baseline / cold if cold_baseline else float("nan"),
            "cold_x_floor": cold / cold_floor if cold_floor else float("nan"),
            "split_us": {k: float(np.median(v)) * 1e6 for k, v in self.splits.items()},
            "constraint_residual": self.residual,
            "promise": self.promise,
            "bound_violation": self.violation,
            "failed_steps": self.failures,
            "kernel_share": self.kernel_share(),
        }

    def kernel_share(self) -> float | None:
        """Fraction of the steps the compiled kernel answered (None: not a kernel entry)."""
        fast = getattr(self.solver, "_fast", None)
        if fast is None:
            return None
        steps = len(self.times) + len(self.cold_times)
        return 1.0 - sum(fast.handbacks.values()) / steps if steps else None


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

        zero, no_split = np.zeros(robot.nv), {}  # (made once: the floor is the calls alone)

        def step(k: int) -> tuple[np.ndarray, dict[str, float], float]:
            q = self.qs[k]
            pin.computeJointJacobians(model, data, q)
            pin.getFrameJacobian(model, data, ee, LWA)
            pin.getFrameJacobian(model, data, fa, LOCAL)
            pin.updateFramePlacement(model, data, fa)
            return zero, no_split, 0.0

        self._add("floor: Pinocchio kinematics update", step, check=False)

    def add_solver(
        self, label: str, name: str, twist_scale: float = 1.0, **options: object
    ) -> None:
        """A cjik solver; ``twist_scale`` multiplies the commands (40: the joint speed
        bounds are reached, the QP trades tracking)."""
        solver = make_solver(name, self.robot, self._constraint(), **options)
        twists = self.twists * twist_scale

        discrete = solver.discrete and solver.drift_gain > 0.0

        def step(k: int) -> object:
            sol = solver.solve(self.qs[k], twists[k], DT)
            sol.qdot  # noqa: B018  (what a control loop reads of every step: inside the clock)
            return sol

        def unpack(sol: object) -> tuple[np.ndarray, dict[str, float], float]:
            residual = sol.discrete_residual if discrete else sol.constraint_residual  # type: ignore[attr-defined]
            return sol.qdot, sol.timings, residual  # type: ignore[attr-defined]

        self._add(label, step, unpack=unpack)
        self.rows[-1].solver = solver
        if discrete:
            self.rows[-1].promise = "discrete"

    def add_mink(self, backend: str) -> None:
        from cjik.integrations import mink as cm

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
            return qdot, {"kinematics": t1 - t0, "solve": t2 - t1}, None

        def residual(k: int, qdot: np.ndarray) -> float:  # outside the timed step
            q = self.qs[k]
            return float(np.max(np.abs(c.jacobian(q) @ qdot + DRIFT_GAIN * c.error(q))))

        self._add(f"mink solve_ik [{backend}]", step, residual=residual)

    def _add(
        self,
        label: str,
        step: StepFunction,
        check: bool = True,
        residual: Callable[[int, np.ndarray], float] | None = None,
        unpack: Unpack | None = None,
    ) -> None:
        """Time ``step``; ``unpack`` (default: the step returned the tuple itself) and
        ``residual(k, θ̇)`` (for entries that report none) run after the clock stops."""
        row = Row(label)
        self.rows.append(row)

        def timed(k: int, cold: bool) -> None:
            t0 = time.perf_counter()
            try:
                result = step(k)
                elapsed = time.perf_counter() - t0
                qdot, splits, reported = unpack(result) if unpack else result  # type: ignore[misc]
            except Exception:  # a backend that fails on a step counts, the run goes on
                row.failures += 1
                return
            (row.cold_times if cold else row.times).append(elapsed)
            if not cold:
                for name, value in splits.items():
                    row.splits.setdefault(name, []).append(value)
            if check:
                lower, upper = self.bounds[k]
                if residual is not None:
                    reported = residual(k, qdot)
                row.residual = max(row.residual, reported)
                row.violation = max(row.violation, bound_violation(qdot, lower, upper))

        self.entries.append((row, timed))

    # -- the run -------------------------------------------------------------------
    def run(self, block: int = 20, seed: int = 0) -> None:
        """The warm pass, then the cold pass, over the same steps.

        Warm: in each round every entry runs ``block`` consecutive steps, entries in a
        fresh random order per round — a solver called step after step, as in a control
        loop or a sweep. Cold: every entry on step k before any on step k + 1, in a fresh
        random order per step — each step starts from what up to a dozen other solvers
        left in the caches, the bench's own worst case. A fixed or rotating order would put
        the same entry after the same one every time (two identical entries then measured
        77 and 121 µs); the random order averages that out.
        """
        rng = np.random.default_rng(seed)
        n = len(self.entries)
        for start in range(0, self.steps, block):
            for j in rng.permutation(n).tolist():
                for k in range(start, min(start + block, self.steps)):
                    self.entries[j][1](k, False)
        for k in range(self.steps):
            for j in rng.permutation(n).tolist():
                self.entries[j][1](k, True)

    def batch_row(self, configurations: int = 10_000) -> dict[str, object]:
        """Per-configuration cost of batch evaluation — the compiled kernel on every core and
        on one, and the NumPy path — against a Python loop of the floor's Pinocchio calls,
        interleaved in the same run (best of three each)."""
        robot = self.robot
        rng = np.random.default_rng(0)
        qs = np.array([robot.random_configuration(rng, 0.05) for _ in range(configurations)])
        twists = rng.normal(size=(configurations, 6)) * 0.05
        c = InsertionConstraint(robot)
        model, data, ee, fa = robot.model, robot.model.createData(), robot.ee_frame_id, c.frame_id
        LWA, LOCAL = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED, pin.ReferenceFrame.LOCAL

        def floor_loop() -> None:
            for q in qs:
                pin.computeJointJacobians(model, data, q)
                pin.getFrameJacobian(model, data, ee, LWA)
                pin.getFrameJacobian(model, data, fa, LOCAL)
                pin.updateFramePlacement(model, data, fa)

        entries: dict[str, Callable[[], object]] = {"floor_loop": floor_loop}
        if kernel.available():
            entries["kernel"] = lambda: evaluate(robot, c, qs, twists)
            entries["kernel_one_thread"] = lambda: evaluate(robot, c, qs, twists, threads=1)
        entries["numpy"] = lambda: evaluate(robot, c, qs, twists, compiled=False)
        best = {name: np.inf for name in entries}
        for _ in range(3):
            for name, run in entries.items():
                t0 = time.perf_counter()
                run()
                best[name] = min(best[name], (time.perf_counter() - t0) / configurations)
        floor = best["floor_loop"]
        main = "kernel" if "kernel" in best else "numpy"
        return {
            "configurations": configurations,
            "threads": os.cpu_count() or 1,
            "per_configuration_us": best[main] * 1e6,
            "floor_loop_us": floor * 1e6,
            "x_floor": best[main] / floor,
            "paths_us": {name: t * 1e6 for name, t in best.items() if name != "floor_loop"},
        }


def run_bench(steps: int = 1000, batch: int = 10_000, block: int = 20) -> dict[str, object]:
    """Build every entry, run them interleaved, and summarise (see the module docstring)."""
    bench = Bench(steps)
    bench.add_floor()
    for name in ("cj", "cj-paper", "qp"):
        if name in available_solvers():
            bench.add_solver(name, name)
    bench.add_solver("cj (velocity level)", "cj", discrete=False)
    bench.add_solver("qp (velocity level)", "qp", discrete=False)
    bench.add_solver("cj (readable path)", "cj", fast=False)  # what the kernel saves
    bench.add_solver("qp (readable path)", "qp", fast=False)
    bench.add_solver("qp, ū × 40: on a bound", "qp", twist_scale=40.0)  # DAQP every step
    bench.add_solver("qp, ū × 40 (velocity level)", "qp", twist_scale=40.0, discrete=False)
    bench.add_solver("qp, ū × 40 (readable path)", "qp", twist_scale=40.0, fast=False)
    for backend in available_backends():
        if backend != "daqp":
            bench.add_solver(f"qp [{backend}]", "qp", backend=backend)
    for backend in available_backends():
        bench.add_mink(backend)
    bench.run(block)
    floor_row = bench.rows[0]
    mink_rows = [r for r in bench.rows if r.name.startswith("mink") and r.times]
    baseline_row = min(mink_rows, key=lambda r: r.median()) if mink_rows else None
    cold_row = min(mink_rows, key=lambda r: r.median(cold=True)) if mink_rows else None
    baseline = baseline_row.median() if baseline_row else 0.0
    cold_baseline = cold_row.median(cold=True) if cold_row else 0.0
    floor, cold_floor = floor_row.median(), floor_row.median(cold=True)
    return {
        "steps": steps,
        "block": block,
        "kernel": kernel.status(),
        "floor_us": floor,
        "cold_floor_us": cold_floor,
        "baseline": baseline_row.name if baseline_row else None,
        "baseline_us": baseline,
        "cold_baseline": cold_row.name if cold_row else None,
        "cold_baseline_us": cold_baseline,
        "rows": [r.summary(baseline, floor, cold_baseline, cold_floor) for r in bench.rows],
        "batch": bench.batch_row(batch) if batch else None,
    }


def format_report(report: dict[str, object]) -> str:
    """The bench as a Markdown table."""
    lines = [
        f"{report['steps']} steps of the paper's task, interleaved in one process. "
        f"Warm pass (blocks of {report['block']} steps): baseline {report['baseline']} "
        f"{report['baseline_us']:.1f} µs, floor {report['floor_us']:.2f} µs. Cold pass (every "
        f"entry on each step): baseline {report['cold_baseline']} "
        f"{report['cold_baseline_us']:.1f} µs, floor {report['cold_floor_us']:.2f} µs.",
        "",
        "| entry | median µs | p99 µs | max µs | × faster than mink | × floor | cold median µs | cold p99 µs | cold × faster than mink | kinematics / build / solve µs | promise residual | bound violation | kernel answered |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:  # type: ignore[union-attr]
        split = r["split_us"]
        parts = " / ".join(
            f"{split[k]:.1f}" if k in split else "–" for k in ("kinematics", "build", "solve")
        )
        failed = f" ({r['failed_steps']} failed)" if r["failed_steps"] else ""
        lines.append(
            f"| {r['name']}{failed} | {r['median_us']:.1f} | {r['p99_us']:.1f} | {r['max_us']:.1f} | "
            f"{r['x_mink']:.2f} | {r['x_floor']:.1f} | {r['cold_median_us']:.1f} | "
            f"{r['cold_p99_us']:.1f} | {r['cold_x_mink']:.2f} | {parts} | "
            f"{r['constraint_residual']:.1e} {'m' if r['promise'] == 'discrete' else 'm/s'} | "
            f"{r['bound_violation']:.1e} | "
            f"{'–' if r['kernel_share'] is None else format(r['kernel_share'], '.0%')} |"
        )
    b = report.get("batch")
    if b:
        paths = ", ".join(f"{name.replace('_', ' ')} {t:.2f}" for name, t in b["paths_us"].items())
        lines += [
            "",
            f"batch evaluation of {b['configurations']} configurations (J_r's singular values, "
            f"condition, rank and θ̇) on {b['threads']} threads: {b['per_configuration_us']:.2f} "
            f"µs per configuration, {b['x_floor']:.2f} × a Python loop of the floor's Pinocchio "
            f"calls ({b['floor_loop_us']:.2f} µs); µs per configuration by path: {paths}",
        ]
    lines += ["", f"compiled kernel: {report['kernel']}"]
    return "\n".join(lines)
