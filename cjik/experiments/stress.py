r"""``cjik stress TASK``: a task under a grid of faults × solvers, in parallel processes.

A *stress grid* (TOML; the shipped one is ``tasks/stress/faults.toml``) lists fault
cases. Each case is a flat table of the fault keys of a task file — the ``[sim]`` ones
(``noise``, ``delay``, ``lag``) and the ``[faults]`` ones (``drop``, ``slip``,
``slip_observed``, ``link_scale``, ``flipper_scale``, ``opening_error``,
``opening_frame``, ``rate``, a ``stall`` table) — checked by the task-file loader, so
a bad entry is a one-line :class:`cjik.TaskFileError`; and of three keys of the run
itself: ``sensing`` (true: contact sensing in the loop, :mod:`cjik.sensing`; default
false), ``reaction`` (its reaction, ``"stop"``, ``"reregister"`` or ``"none"``; default
``"stop"``; only with ``sensing = true``) and ``supervisor`` (false: this case runs
without the supervisor, as a contact the supervisor would prevent needs)::

    solvers = ["cj", "qp"]            # optional: the default solver list

    [sensors]                         # optional: the torque sensors of the sensing cases
    torque_noise = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05]   # σ [N·m] per arm joint

    [[case]]
    name = "noise + delay + drop"
    noise = 1e-4                      # σ [rad, m]
    delay = 1                         # control periods
    drop = 0.05                       # probability per cycle

    [[case]]
    name = "opening off 7 mm, no supervisor + sensing"
    opening_error = [0.007, 0.0, 0.0]
    opening_frame = "plate"
    supervisor = false
    sensing = true                    # reaction = "stop"

    [grid]                            # optional: the Cartesian product of these lists
    noise = [0.0, 1e-4]
    delay = [0, 1, 2]

Each case replaces the task's own faults and its ``[sensing] enabled`` (the task's mode,
limits, seed and other ``[sensing]`` options stay). The grid's ``[sensors]`` table (the
task file's keys: ``torque_noise``, ``torque_offset``, ``torque_drift``, ``seed``)
replaces the task's ``[sensors]`` in the sensing cases; without it they keep the task's.
A solver is a registered name with optional options, ``NAME[:key=value,...]`` (e.g.
``cj:on_limit=report``: the analytic law leaving its bounds).
A run has the supervisor (:mod:`cjik.safety.supervisor`, the task's ``[supervisor]``
thresholds or the defaults) unless ``supervisor=False`` (the whole grid) or its case
says ``supervisor = false``.

The contact detector's thresholds come from one calibration per (task, solver name,
sensors) for the whole grid run — :func:`cjik.experiments.build.calibrate_task`, a
contact-free run of the task with the sensing cases' sensors, none of the task's own
faults, the grid run's duration and mode, the solver with the task's options (not a
spec's extra ones) — run before the cases, on the same backend, and passed to every
sensing run of that solver. A ``[sensing] thresholds`` file of the task is not used.

Per run the table reports (MuJoCo's state, :mod:`cjik.experiments.metrics`): the largest distance of
the opening's centre from the link axis over the whole run (true) and as the controller
saw it (believed); the largest end-effector position error while the arm was running
(up to the stop, if any); the largest use of a speed limit by the commands and the
samples over one, and whether a joint left its range; robot–structure contacts and the
smallest clearance; the supervisor's stop (rule and time; "off": the run had no
supervisor) and its warnings; the largest contact normal force, the longest contact,
the detection delay (the first detection after MuJoCo's first contact, to the physics
step; "–" without sensing or without contact, "missed" for a contact not detected, and
the false detections); the true axis distance at the end; and a verdict:

- ``ok``: ran to the end with the opening within ``bar`` (0.5 mm) of the axis, no
  contact, no limit exceeded;
- ``safe stop``: the supervisor stopped the arm and nothing touched;
- ``DRIFT``: no stop, but the opening left the bar (a fault the controller cannot see);
- ``LIMITS``: a command exceeded a speed limit or a joint left its range;
- ``CONTACT``: the robot touched the structure (with sensing too: the force and contact
  columns say how hard and how long).

Runs go to a :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` start method:
no state inherited from the parent), one job per (case, solver), after the calibration
jobs; ``workers=1`` runs them in this process. With ``backend="ray"`` the same jobs are Ray tasks (the
``[distributed]`` extra): on a Ray instance cjik starts on this machine (``workers``
CPUs, no dashboard, every server on 127.0.0.1, no usage statistics; shut down at the
end) or, given ``address``, on an existing cluster (whose nodes need cjik installed).
The rows, their order, the progress calls and the errors are the same with both.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import math
import multiprocessing
import os
import random
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cjik.exceptions import CjikError, TaskFileError, did_you_mean
from cjik.experiments.build import build_loop, calibrate_task
from cjik.experiments.jsonio import dumps
from cjik.experiments.metrics import compute
from cjik.experiments.taskfile import (
    Task,
    _Reader,
    _seed,
    _sensors,
    _typename,
    load_task,
    read_faults,
    read_sim_faults,
    read_toml,
)
from cjik.model.robot import Robot, data_dir, load_robot
from cjik.optional import require
from cjik.sensing.detector import Thresholds
from cjik.sensing.joints import arm_joints, per_joint
from cjik.sensing.reaction import REACTIONS
from cjik.sim.faults import Faults
from cjik.sim.torques import SensorOptions
from cjik.solvers import available_solvers, check_options

if sys.version_info >= (3, 11):
    pass
else:  # pragma: no cover - Python 3.10
    pass

BAR_MM = 0.5  #: the opening's distance from the axis a run must stay within [mm]
DEFAULT_GRID = "faults"  #: the shipped grid (tasks/stress/faults.toml)
DEFAULT_SOLVERS = ("cj", "qp")
DEFAULT_WORKERS = 2  #: processes of the local pool
BACKENDS = ("process", "ray")
VERDICTS = ("ok", "safe stop", "DRIFT", "LIMITS", "CONTACT")


# -- the grid ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One fault setting: SimOptions overrides (noise, delay, lag), :class:`Faults`, and
    how the run watches for contact.

    Attributes:
        sensing: contact sensing in the loop (its reaction: ``reaction``, one of
            :data:`cjik.sensing.reaction.REACTIONS`).
        supervisor: False: this case runs without the supervisor even when the grid
            run has one.
        sensors: the grid's ``[sensors]`` for a sensing case (None: the task's).
    """

    name: str
    sim: dict[str, Any] = field(default_factory=dict)
    faults: Faults = field(default_factory=Faults)
    settings: dict[str, Any] = field(default_factory=dict)  # the case's table, as written
    sensing: bool = False
    reaction: str = "stop"
    supervisor: bool = True
    sensors: SensorOptions | None = None


@dataclass(frozen=True)
class SolverSpec:
    """A registered solver and keyword options: ``NAME[:key=value,...]``."""

    name: str
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        if not self.options:
            return self.name
        return f"{self.name} ({', '.join(f'{k}={v}' for k, v in self.options.items())})"


def _value(text: str) -> Any:
    """A solver option's value: bool, int, float, else the string."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text.strip()


def parse_solver(text: str) -> SolverSpec:
    """``"cj"``, ``"cj:on_limit=scale"`` or ``"qp:backend=osqp,damping=1e-8"`` as a SolverSpec.

    Raises:
        CjikError: an unknown solver or a malformed option.
    """
    name, _, rest = str(text).strip().partition(":")
    if name not in available_solvers():
        raise CjikError(
            f"unknown solver {name!r} in {text!r}; valid names: {', '.join(available_solvers())}"
        )
    options: dict[str, Any] = {}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise CjikError(f"solver {text!r}: options are key=value, got {item!r}")
        options[key.strip()] = _value(value)
    check_options(name, options)  # a misspelt option is found before any run starts
    return SolverSpec(name, options)


def resolve_grid(name_or_path: str | Path) -> Path:
    """The file of a stress grid given by path or by the name of a shipped one."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = data_dir("tasks") / "stress" / f"{name_or_path}.toml"
    if not path.suffix and shipped.is_file():
        return shipped
    names = sorted(p.stem for p in (data_dir("tasks") / "stress").glob("*.toml"))
    raise TaskFileError(f"{path}: stress grid not found (shipped grids: {', '.join(names)})")


def _case(
    path: Path,
    table: dict[str, Any],
    prefix: str,
    name: str | None = None,
    sensors: SensorOptions | None = None,
) -> Case:
    """A case table checked like the task file's [sim] and [faults] tables, plus
    ``sensing`` (bool), ``reaction`` (a reaction mode, only with ``sensing = true``) and
    ``supervisor`` (bool); ``sensors``: the grid's, kept by a sensing case."""
    reader = _Reader(path, table, prefix)
    name = reader.get("name", "string", name if name is not None else prefix)
    sim = read_sim_faults(reader)
    seed = _seed(reader)
    faults = read_faults(reader, seed=seed, done=False)
    sensing = reader.get("sensing", "bool", False)
    reaction = reader.get("reaction", "string", "stop")
    if reaction not in REACTIONS:
        raise reader.fail(
            "reaction",
            f"must be one of {', '.join(REACTIONS)}, got {reaction!r}"
            f"{did_you_mean(reaction, REACTIONS)}",
        )
    if "reaction" in table and not sensing:
        raise reader.fail("reaction", "needs sensing = true (a reaction to what it senses)")
    supervisor = reader.get("supervisor", "bool", True)
    reader.done()
    settings = {k: v for k, v in table.items() if k != "name"}
    return Case(
        name, sim, faults, settings, sensing=sensing, reaction=reaction,
        supervisor=supervisor, sensors=sensors if sensing else None,
    )  # fmt: skip


def _label(settings: dict[str, Any]) -> str:
    if not settings:
        return "none"
    return ", ".join(f"{k}={_short(v)}" for k, v in settings.items())


def _short(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}={_short(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


def load_grid(name_or_path: str | Path) -> tuple[list[Case], tuple[str, ...]]:
    """The cases of a stress grid ([[case]] tables, then the [grid] product) and its
    ``solvers`` list (empty when it gives none). The grid's ``[sensors]`` table (the task
    file's) goes to its sensing cases (:attr:`Case.sensors`).

    Raises:
        TaskFileError: a missing or malformed grid (one line, ``file: key: problem``).
    """
    path = resolve_grid(name_or_path)
    doc = read_toml(path)
    top = _Reader(path, doc, "")
    top.get("description", "string", "")
    solvers = tuple(top.get("solvers", "string_list", []))
    for s in solvers:
        try:
            parse_solver(s)
        except CjikError as exc:
            raise top.fail("solvers", str(exc)) from None
    sensors = _sensors(top) if "sensors" in doc else None
    top.seen.add("sensors")
    cases_value = doc.get("case", [])
    top.seen.add("case")
    if not isinstance(cases_value, list) or not all(isinstance(c, dict) for c in cases_value):
        raise top.fail(
            "case", f"must be an array of tables ([[case]]), got {_typename(cases_value)}"
        )
    cases = [
        _case(path, table, f"case[{i}]", sensors=sensors) for i, table in enumerate(cases_value)
    ]
    grid = top.sub("grid")
    keys = list(grid.table)
    for key in keys:
        values = grid.table[key]
        if not isinstance(values, list) or not values:
            raise grid.fail(key, f"must be a non-empty list of values, got {values!r}")
        grid.seen.add(key)
    for combo in itertools.product(*(grid.table[k] for k in keys)) if keys else ():
        table = dict(zip(keys, combo, strict=True))
        cases.append(_case(path, table, "grid", _label(table), sensors=sensors))
    top.done()
    if not cases:
        raise TaskFileError(f"{path}: no cases (give [[case]] tables or a [grid] table)")
    names = [c.name for c in cases]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate is not None:
        raise TaskFileError(f"{path}: case name {duplicate!r} appears twice")
    return cases, solvers


def sample_cases(cases: Sequence[Case], n: int, seed: int = 0) -> list[Case]:
    """n cases drawn at random without replacement (seeded), in the grid's order."""
    if n >= len(cases):
        return list(cases)
    chosen = set(random.Random(seed).sample(range(len(cases)), n))
    return [c for i, c in enumerate(cases) if i in chosen]


# -- one run -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """Everything a worker process needs for one run (plain, picklable data).

    ``supervisor``: the grid run's (the case's own ``supervisor`` applies too);
    ``thresholds`` and ``calibration``: a sensing case's detector thresholds and what
    they were calibrated on (:func:`calibrate_job`)."""

    task: str
    case: Case
    solver: SolverSpec
    duration: float | None
    mode: str | None
    supervisor: bool
    thresholds: Thresholds | None = None
    calibration: dict[str, Any] | None = None

    @property
    def supervised(self) -> bool:
        """The run has the supervisor: the grid run's and the case's say so."""
        return self.supervisor and self.case.supervisor


@dataclass(frozen=True)
class Calibration:
    """One contact-free calibration run (plain, picklable data): the task, a solver name,
    the torque sensors (None: the task's) and the grid run's duration and mode overrides."""

    task: str
    solver: str
    sensors: SensorOptions | None
    duration: float | None
    mode: str | None


def _base_sim(task_sim: Any, case: Case) -> Any:
    """The task's SimOptions without its faults, plus the case's."""
    clean = dataclasses.replace(task_sim, noise=0.0, delay=0, lag=0.0)
    return dataclasses.replace(clean, **case.sim)


def _with_sensors(task: Task, sensors: SensorOptions | None) -> Task:
    """``task`` with these torque sensors (None: its own)."""
    return task if sensors is None else dataclasses.replace(task, sensors=sensors)


def calibrate_job(job: Calibration) -> tuple[Thresholds, dict[str, Any]]:
    """The detector thresholds of one (task, solver, sensors) and what they were calibrated
    on (:func:`cjik.experiments.build.calibrate_task`'s record, plus the thresholds ``on``
    [N·m]): the task's contact-free run with those sensors, none of its own ``[sim]``
    faults, and the grid run's duration and mode."""
    task = _with_sensors(load_task(job.task), job.sensors)
    sim = _base_sim(task.sim, Case("calibration"))
    if job.mode is not None:
        sim = dataclasses.replace(sim, mode=job.mode)
    task = dataclasses.replace(task, sim=sim)
    thresholds, about = calibrate_task(task, job.solver, duration=job.duration)
    return thresholds, {**about, "on": thresholds.on.tolist()}


def run_job(job: Job) -> dict[str, Any]:
    """Simulate one (case, solver) and return its table row (a JSON-ready dict)."""
    task = load_task(job.task)
    case = job.case
    if case.sensing:
        task = dataclasses.replace(
            _with_sensors(task, case.sensors),
            reaction=dataclasses.replace(task.reaction, mode=case.reaction),
        )
    loop = build_loop(
        task,
        job.solver.name,
        duration=job.duration,
        mode=job.mode,
        sim=_base_sim(task.sim, case),
        faults=case.faults,
        supervisor=job.supervised,
        solver_options=job.solver.options,
        sensing=case.sensing,
        thresholds=job.thresholds,
    )
    log = loop.run()
    metrics, series = compute(log, loop.scene.model)
    return row(job, metrics, series, log)


def row(job: Job, metrics: dict[str, Any], series: Any, log: Any) -> dict[str, Any]:
    """The table row of one run (see the module docstring for the columns)."""
    whole = metrics["whole_run"]
    sup = metrics["supervisor"]
    t = np.asarray(series.t)
    running = t <= sup["stop_time_s"] + 1e-12 if sup["stopped"] else np.ones_like(t, dtype=bool)
    pos = np.abs(series.position_error_mm[running])
    statuses, counts = np.unique(np.asarray(log.status)[running], return_counts=True)
    contacts = whole["contacts"]
    touched = contacts["samples_with_contact"] + contacts["physics_steps_with_contact"]
    over = whole["speed_limits"]["samples_over_limit"]
    range_min = whole["range_margin"]["min"]
    left_range = bool(np.isfinite(range_min) and range_min < 0)
    axis = whole["axis_distance_mm"]["max"]
    if touched:
        verdict = "CONTACT"
    elif over or left_range:
        verdict = "LIMITS"
    elif sup["stopped"]:
        verdict = "safe stop"
    elif not axis <= BAR_MM:
        verdict = "DRIFT"
    else:
        verdict = "ok"
    sensing = metrics["sensing"]
    return {
        "case": job.case.name,
        "settings": job.case.settings,
        "faults": metrics["faults"],
        "solver": job.solver.label,
        "supervisor": job.supervised,
        "sensing": job.case.sensing,
        "reaction": job.case.reaction if job.case.sensing else None,
        "axis_distance_mm": axis,
        "believed_axis_distance_mm": sup["believed_axis_distance_mm_max"],
        "tracking_error_mm": float(np.nanmax(pos)) if np.any(np.isfinite(pos)) else float("nan"),
        "speed_use_max": whole["speed_limits"]["max_use"],
        "samples_over_limit": over,
        "left_range": left_range,
        "contacts": touched,
        "min_clearance_mm": contacts["min_clearance_mm"],
        "stopped": sup["stopped"],
        "stop_rule": sup["stop_rule"],
        "stop_time_s": sup["stop_time_s"],
        "first_contact_s": sup["first_contact_s"],
        "warnings": sup["warnings"],
        "statuses": {str(k): int(v) for k, v in zip(statuses, counts, strict=True)},
        "peak_contact_force_n": contacts["max_force_n"],
        "longest_contact_s": contacts["longest_contact_s"],
        "detection_delay_s": sensing["detection_delay_s"] if job.case.sensing else float("nan"),
        "final_axis_distance_mm": whole["axis_distance_mm"]["final"],
        "sensing_metrics": sensing,
        "calibration": job.calibration,
        "verdict": verdict,
        "mode": metrics["mode"],
        "duration_s": metrics["duration_s"],
    }


# -- the sweep --------------------------------------------------------------------------------
def check_cases(task_path: str, cases: Sequence[Case], mode: str | None = None) -> None:
    """Fail early (in this process) on a case the loop would reject (a stalled joint that
    does not exist, a robot without flippers, sensing outside the physics mode (``mode``:
    the grid run's, None: the task's), sensors that do not fit the arm...)."""
    task = load_task(task_path)
    robot = load_robot(task.robot, limits=task.limit_profile)
    run_mode = task.sim.mode if mode is None else mode
    for case in cases:
        try:
            case.faults.disturbances(robot, np.eye(3))
            dataclasses.replace(task.sim, **case.sim).disturbances(robot)
            if case.sensing:
                if run_mode != "physics":
                    raise CjikError(f"sensing needs the physics mode (torques), not {run_mode!r}")
                _check_sensors(robot, case.sensors or task.sensors)
        except CjikError as exc:
            raise TaskFileError(f"case {case.name!r}: {exc}") from None


def _check_sensors(robot: Robot, sensors: SensorOptions) -> None:
    """The sensors' per-joint values fit the arm's torque-sensed joints (InvalidInputError)."""
    m = len(arm_joints(robot))
    per_joint(sensors.torque_noise, m, "sensors.torque_noise", bound="nonnegative")
    per_joint(sensors.torque_offset, m, "sensors.torque_offset")
    per_joint(sensors.torque_drift, m, "sensors.torque_drift")


def calibrations(
    task_path: str,
    cases: Sequence[Case],
    solvers: Sequence[SolverSpec],
    duration: float | None = None,
    mode: str | None = None,
) -> list[Calibration]:
    """The calibration runs a grid needs: one per (solver name, sensors) of its sensing
    cases, in grid order (none without a sensing case)."""
    needed: list[Calibration] = []
    for case in cases:
        for solver in solvers if case.sensing else ():
            job = Calibration(task_path, solver.name, case.sensors, duration, mode)
            if job not in needed:
                needed.append(job)
    return needed


def run_stress(
    task: str | Path,
    cases: Sequence[Case],
    solvers: Sequence[SolverSpec],
    *,
    duration: float | None = None,
    mode: str | None = None,
    workers: int | None = None,
    supervisor: bool = True,
    on_result: Callable[[int, int, dict[str, Any]], None] | None = None,
    on_calibrated: Callable[[int, int, dict[str, Any]], None] | None = None,
    backend: str = "process",
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Run every (case, solver) and return the rows in grid order (cases, then solvers).

    Args:
        task: a task file or a shipped task's name.
        cases, solvers: the grid.
        duration, mode: override the task's.
        workers: with ``"process"``, processes (default 2; 1: in this process); with
            ``"ray"``, the CPUs of the local Ray instance (default: Ray's, all cores);
            unused on an existing cluster, whose CPUs bound the parallel runs.
        supervisor: run with the supervisor (a case's ``supervisor = false`` still
            runs that case without it).
        on_result: called as ``on_result(done, total, row)`` as each run finishes.
        on_calibrated: called as ``on_calibrated(done, total, about)`` as each calibration
            finishes (``about``: :func:`calibrate_job`'s record), before the runs start.
        backend: ``"process"`` (a local process pool) or ``"ray"`` (Ray tasks).
        address: with ``"ray"``, the cluster to join (``ray.init(address=...)``:
            ``"auto"``, ``"HOST:PORT"``, ``"ray://HOST:PORT"``); none starts a local
            instance and shuts it down at the end. A Ray session this process
            already has is used as it is.

    Raises:
        CjikError: a bad task, case, solver or option (before anything runs), or a
            run's error (the one the run raised, with either backend).
        MissingExtraError: ``"ray"`` without the ``[distributed]`` extra.
    """
    if backend not in BACKENDS:
        raise CjikError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address is not None and backend != "ray":
        raise CjikError(f"address is for backend 'ray' only, got backend {backend!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise CjikError(f"workers must be an integer >= 1, got {workers!r}")
    ray = require("ray", "distributed", "cjik stress --backend ray") if backend == "ray" else None
    task_path = str(load_task(task).path)
    check_cases(task_path, cases, mode)
    needed = calibrations(task_path, cases, solvers, duration, mode)
    calibrated: list[tuple[Thresholds, dict[str, Any]] | None] = [None] * len(needed)
    rows: list[dict[str, Any] | None] = [None] * len(cases) * len(solvers)

    def have(i: int, result: tuple[Thresholds, dict[str, Any]]) -> None:
        calibrated[i] = result
        if on_calibrated is not None:
            on_calibrated(sum(c is not None for c in calibrated), len(needed), result[1])

    def done(i: int, result: dict[str, Any]) -> None:
        rows[i] = result
        if on_result is not None:
            on_result(sum(r is not None for r in rows), len(rows), result)

    with _runner(ray, workers, address) as run_all:
        run_all(calibrate_job, needed, have)  # first: every sensing run needs its thresholds
        found = {k: v for k, v in zip(needed, calibrated, strict=True) if v is not None}
        jobs = []
        for c in cases:
            for s in solvers:
                key = Calibration(task_path, s.name, c.sensors, duration, mode)
                thresholds, about = found[key] if c.sensing else (None, None)
                jobs.append(Job(task_path, c, s, duration, mode, supervisor, thresholds, about))
        run_all(run_job, jobs, done)
    return [r for r in rows if r is not None]


#: ``run_all(fn, jobs, done)``: ``fn`` on every job, ``done(index, result)`` as each ends
_RunAll = Callable[[Callable[[Any], Any], Sequence[Any], Callable[[int, Any], None]], None]


@contextlib.contextmanager
def _runner(ray: Any, workers: int | None, address: str | None) -> Iterator[_RunAll]:
    """The backend for the block, as a ``run_all`` function: Ray tasks in one Ray session
    (``ray`` given), this process (``workers == 1``), or one process pool."""
    if ray is not None:
        with _ray_session(ray, workers, address):
            yield lambda fn, jobs, done: _run_ray(ray, fn, jobs, done)
    elif workers == 1:
        yield _run_here
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=workers or DEFAULT_WORKERS, mp_context=context
        ) as pool:
            yield lambda fn, jobs, done: _run_pool(pool, fn, jobs, done)


def _run_here(
    fn: Callable[[Any], Any], jobs: Sequence[Any], done: Callable[[int, Any], None]
) -> None:
    for i, job in enumerate(jobs):
        done(i, fn(job))


def _run_pool(
    pool: ProcessPoolExecutor,
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    done: Callable[[int, Any], None],
) -> None:
    """The jobs on the pool, ``done`` called as each finishes; the first error raised as
    the run raised it, the jobs not yet started cancelled."""
    futures: dict[Future[Any], int] = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
    pending = set(futures)
    while pending:
        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
        for future in finished:
            if future.exception() is not None:
                for other in pending:
                    other.cancel()
                raise future.exception()  # type: ignore[misc]
            done(futures[future], future.result())


#: The environment of a local Ray instance's processes. Usage statistics off (ray.init
#: turns them off for a local instance too, except in nightly wheels). "Clusters off" (a
#: switch meant for Windows and macOS): Ray then takes the loopback address as the node's,
#: so every server it starts listens on 127.0.0.1 only; otherwise Ray 2.x replaces
#: ``_node_ip_address="127.0.0.1"`` with the host's outward address and listens there.
_LOCAL_RAY_ENV = {
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_USAGE_STATS_PROMPT_ENABLED": "0",
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
}
_LOOPBACK = ("127.0.0.1", "::1")
_RAY_POLL_S = 1.0


@contextlib.contextmanager
def _patched(env: dict[str, str], module: Any = None, **attributes: Any) -> Iterator[None]:
    """``os.environ`` and the attributes of ``module`` (those it has) set for the block."""
    saved_env = {key: os.environ.get(key) for key in env}
    present = {k: v for k, v in attributes.items() if hasattr(module, k)}
    saved = {key: getattr(module, key) for key in present}
    os.environ.update(env)
    for key, value in present.items():
        setattr(module, key, value)
    try:
        yield
    finally:
        for key, value in saved.items():
            setattr(module, key, value)
        for key, old in saved_env.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old


@contextlib.contextmanager
def _ray_session(ray: Any, workers: int | None, address: str | None) -> Iterator[None]:
    """A Ray session for the block: this process's own if it has one, else a cluster
    joined at ``address``, else a local instance on 127.0.0.1 (shut down afterwards)."""
    if ray.is_initialized():
        yield
        return
    quiet = logging.WARNING  # not Ray's "Started a local Ray instance" on stderr
    try:  # a failed start is shut down too
        if address is not None:
            ray.init(address=address, logging_level=quiet)  # the cluster's own settings
        else:
            # the switch is read when ray is imported: set its constant too, for a ray
            # imported before (ip is checked below should a later Ray lack it)
            constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
            with _patched(_LOCAL_RAY_ENV, constants, ENABLE_RAY_CLUSTER=False):
                ip = ray.util.get_node_ip_address()  # the address ray.init would listen on
                if ip not in _LOOPBACK:
                    raise CjikError(
                        f"a local Ray instance would listen on {ip}, not 127.0.0.1 "
                        f"(Ray {ray.__version__}); start one with `ray start --head "
                        "--node-ip-address 127.0.0.1` and give its address"
                    )
                ray.init(
                    address="local",
                    num_cpus=workers,
                    include_dashboard=False,
                    _node_ip_address=ip,
                    logging_level=quiet,
                )
        yield
    finally:
        ray.shutdown()


def _run_ray(
    ray: Any, fn: Callable[[Any], Any], jobs: Sequence[Any], done: Callable[[int, Any], None]
) -> None:
    """The jobs as Ray tasks (one CPU each, no retries: a crash fails the sweep as in the
    pool); the first error raised as the run raised it, the other tasks cancelled."""
    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    refs = {remote.remote(job): i for i, job in enumerate(jobs)}
    pending = list(refs)
    try:
        while pending:
            # a bounded wait: back in Python each second, where Ctrl-C and signals act
            finished, pending = ray.wait(pending, num_returns=1, timeout=_RAY_POLL_S)
            for ref in finished:
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from exc
                    raise
                done(refs[ref], result)
    finally:
        for ref in pending:
            with contextlib.suppress(Exception):  # cleaning up: never hide the error
                ray.cancel(ref)


# -- the table ------------------------------------------------------------------------------------
def _num(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}g}"


def _stop(r: dict[str, Any]) -> str:
    """The supervisor's stop: rule @ time, "–" (none), "off" (the run had no supervisor)."""
    if not r["stopped"]:
        return "–" if r.get("supervisor", True) else "off"
    return f"{r['stop_rule']} @ {r['stop_time_s']:.3g} s"


def _limits(r: dict[str, Any]) -> str:
    use = r["speed_use_max"]
    # inf: a command where the bound is zero (the flipper height at α = 0)
    shown = "∞" if use is not None and math.isinf(use) else _num(None if use is None else 100 * use)
    text = f"{shown} % / {r['samples_over_limit']}"
    return text + (" / range left" if r["left_range"] else "")


def _contacts(r: dict[str, Any]) -> str:
    return f"{r['contacts']} ({_num(r['min_clearance_mm'], 3)} mm)"


def _detection(r: dict[str, Any]) -> str:
    """The detection delay [ms] after MuJoCo's first contact: "–" without sensing or
    without contact, "missed" for a contact with no detection; " (n false)" after it
    when the detector flagged n times with no contact within 50 ms."""
    if not r["sensing"]:
        return "–"
    sensed = r["sensing_metrics"]
    if not r["contacts"]:
        text = "–"
    elif not sensed["detections"]:
        text = "missed"
    else:
        text = _num(1e3 * r["detection_delay_s"])
    false = sensed["false_detections"]
    return text + (f" ({false} false)" if false else "")


COLUMNS: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
    ("fault", lambda r: r["case"]),
    ("solver", lambda r: r["solver"]),
    ("axis dist. max [mm]", lambda r: _num(r["axis_distance_mm"])),
    ("believed max [mm]", lambda r: _num(r["believed_axis_distance_mm"])),
    ("tracking max [mm]", lambda r: _num(r["tracking_error_mm"])),
    ("speed use max / samples over", _limits),
    ("contacts (min clearance)", _contacts),
    ("safe stop", _stop),
    ("warnings", lambda r: str(r["warnings"])),
    ("peak contact force [N]", lambda r: _num(r["peak_contact_force_n"])),
    ("longest contact [s]", lambda r: _num(r["longest_contact_s"])),
    ("detection delay [ms]", _detection),
    ("final axis dist. [mm]", lambda r: _num(r["final_axis_distance_mm"])),
    ("verdict", lambda r: r["verdict"]),
)


def markdown(rows: Sequence[dict[str, Any]], title: str = "") -> str:
    """The rows as a Markdown table (with a heading line when ``title`` is given)."""
    header = [name for name, _ in COLUMNS]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    for r in rows:
        lines.append("| " + " | ".join(read(r).replace("|", "/") for _, read in COLUMNS) + " |")
    table = "\n".join(lines)
    return f"{title}\n\n{table}\n" if title else table + "\n"


def write_results(
    rows: Sequence[dict[str, Any]], out: Path, meta: dict[str, Any]
) -> tuple[Path, Path]:
    """Write ``stress.md`` and ``stress.json`` (rows and ``meta``) into ``out``."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        md = out / "stress.md"
        title = (
            f"{meta['task']} — {meta['mode']}, {meta['duration_s']:g} s, "
            f"supervisor {'on' if meta['supervisor'] else 'off'}"
        )
        md.write_text(markdown(rows, title))
        js = out / "stress.json"
        js.write_text(dumps({**meta, "rows": list(rows)}) + "\n")
    except OSError as exc:
        raise CjikError(f"cannot write results to {out}: {exc.strerror or exc}") from exc
    return md, js


__all__ = [
    "BAR_MM",
    "COLUMNS",
    "Calibration",
    "Case",
    "Job",
    "SolverSpec",
    "VERDICTS",
    "calibrate_job",
    "calibrations",
    "load_grid",
    "markdown",
    "parse_solver",
    "resolve_grid",
    "row",
    "run_job",
    "run_stress",
    "sample_cases",
    "write_results",
]
