r"""``cjik stress TASK``: a task under a grid of faults × solvers, in parallel processes.

A *stress grid* (TOML; the shipped one is ``tasks/stress/faults.toml``) lists fault
cases. Each case is a flat table of the fault keys of a task file — the ``[sim]`` ones
(``noise``, ``delay``, ``lag``) and the ``[faults]`` ones (``drop``, ``slip``,
``slip_observed``, ``link_scale``, ``flipper_scale``, ``opening_error``,
``opening_frame``, ``rate``, a ``stall`` table) — checked by the task-file loader, so
a bad entry is a one-line :class:`cjik.TaskFileError`::

    solvers = ["cj", "qp"]            # optional: the default solver list

    [[case]]
    name = "noise + delay + drop"
    noise = 1e-4                      # σ [rad, m]
    delay = 1                         # control periods
    drop = 0.05                       # probability per cycle

    [grid]                            # optional: the Cartesian product of these lists
    noise = [0.0, 1e-4]
    delay = [0, 1, 2]

Each case replaces the task's own faults (the task's mode, limits and seed stay). A
solver is a registered name with optional options, ``NAME[:key=value,...]`` (e.g.
``cj:on_limit=report``: the analytic law leaving its bounds).
Every run has the supervisor (:mod:`cjik.safety.supervisor`, the task's ``[supervisor]``
thresholds or the defaults) unless ``supervisor=False``.

Per run the table reports (MuJoCo's state, :mod:`cjik.experiments.metrics`): the largest distance of
the opening's centre from the link axis over the whole run (true) and as the controller
saw it (believed); the largest end-effector position error while the arm was running
(up to the stop, if any); the largest use of a speed limit by the commands and the
samples over one, and whether a joint left its range; robot–structure contacts and the
smallest clearance; the supervisor's stop (rule and time) and its warnings; and a
verdict:

- ``ok``: ran to the end with the opening within ``bar`` (0.5 mm) of the axis, no
  contact, no limit exceeded;
- ``safe stop``: the supervisor stopped the arm and nothing touched;
- ``DRIFT``: no stop, but the opening left the bar (a fault the controller cannot see);
- ``LIMITS``: a command exceeded a speed limit or a joint left its range;
- ``CONTACT``: the robot touched the structure.

Runs go to a :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` start method:
no state inherited from the parent), one job per (case, solver); ``workers=1`` runs
them in this process. With ``backend="ray"`` the same jobs are Ray tasks (the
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
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cjik.exceptions import CjikError, TaskFileError
from cjik.experiments.build import build_loop
from cjik.experiments.jsonio import dumps
from cjik.experiments.metrics import compute
from cjik.experiments.taskfile import (
    _Reader,
    _seed,
    _typename,
    load_task,
    read_faults,
    read_sim_faults,
    read_toml,
)
from cjik.model.robot import data_dir, load_robot
from cjik.optional import require
from cjik.sim.faults import Faults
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
    """One fault setting: SimOptions overrides (noise, delay, lag) and :class:`Faults`."""

    name: str
    sim: dict[str, Any] = field(default_factory=dict)
    faults: Faults = field(default_factory=Faults)
    settings: dict[str, Any] = field(default_factory=dict)  # the case's table, as written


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


def _case(path: Path, table: dict[str, Any], prefix: str, name: str | None = None) -> Case:
    """A case table checked like the task file's [sim] and [faults] tables."""
    reader = _Reader(path, table, prefix)
    name = reader.get("name", "string", name if name is not None else prefix)
    sim = read_sim_faults(reader)
    seed = _seed(reader)
    faults = read_faults(reader, seed=seed, done=False)
    reader.done()
    settings = {k: v for k, v in table.items() if k != "name"}
    return Case(name, sim, faults, settings)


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
    ``solvers`` list (empty when it gives none).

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
    cases_value = doc.get("case", [])
    top.seen.add("case")
    if not isinstance(cases_value, list) or not all(isinstance(c, dict) for c in cases_value):
        raise top.fail(
            "case", f"must be an array of tables ([[case]]), got {_typename(cases_value)}"
        )
    cases = [_case(path, table, f"case[{i}]") for i, table in enumerate(cases_value)]
    grid = top.sub("grid")
    keys = list(grid.table)
    for key in keys:
        values = grid.table[key]
        if not isinstance(values, list) or not values:
            raise grid.fail(key, f"must be a non-empty list of values, got {values!r}")
        grid.seen.add(key)
    for combo in itertools.product(*(grid.table[k] for k in keys)) if keys else ():
        table = dict(zip(keys, combo, strict=True))
        cases.append(_case(path, table, "grid", _label(table)))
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
    """Everything a worker process needs for one run (plain, picklable data)."""

    task: str
    case: Case
    solver: SolverSpec
    duration: float | None
    mode: str | None
    supervisor: bool


def _base_sim(task_sim: Any, case: Case) -> Any:
    """The task's SimOptions without its faults, plus the case's."""
    clean = dataclasses.replace(task_sim, noise=0.0, delay=0, lag=0.0)
    return dataclasses.replace(clean, **case.sim)


def run_job(job: Job) -> dict[str, Any]:
    """Simulate one (case, solver) and return its table row (a JSON-ready dict)."""
    task = load_task(job.task)
    loop = build_loop(
        task,
        job.solver.name,
        duration=job.duration,
        mode=job.mode,
        sim=_base_sim(task.sim, job.case),
        faults=job.case.faults,
        supervisor=True if job.supervisor else False,
        solver_options=job.solver.options,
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
    return {
        "case": job.case.name,
        "settings": job.case.settings,
        "faults": metrics["faults"],
        "solver": job.solver.label,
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
        "verdict": verdict,
        "mode": metrics["mode"],
        "duration_s": metrics["duration_s"],
    }


# -- the sweep --------------------------------------------------------------------------------
def check_cases(task_path: str, cases: Sequence[Case]) -> None:
    """Fail early (in this process) on a case the loop would reject (a stalled joint that
    does not exist, a robot without flippers...)."""
    task = load_task(task_path)
    robot = load_robot(task.robot, limits=task.limit_profile)
    for case in cases:
        try:
            case.faults.disturbances(robot, np.eye(3))
            dataclasses.replace(task.sim, **case.sim).disturbances(robot)
        except CjikError as exc:
            raise TaskFileError(f"case {case.name!r}: {exc}") from None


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
        supervisor: run with the supervisor.
        on_result: called as ``on_result(done, total, row)`` as each run finishes.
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
    check_cases(task_path, cases)
    jobs = [Job(task_path, c, s, duration, mode, supervisor) for c in cases for s in solvers]
    rows: list[dict[str, Any] | None] = [None] * len(jobs)

    def done(i: int, result: dict[str, Any]) -> None:
        rows[i] = result
        if on_result is not None:
            on_result(sum(r is not None for r in rows), len(jobs), result)

    if ray is not None:
        with _ray_session(ray, workers, address):
            _run_ray(ray, jobs, done)
    elif workers == 1:
        for i, job in enumerate(jobs):
            done(i, run_job(job))
    else:
        _run_pool(jobs, workers or DEFAULT_WORKERS, done)
    return [r for r in rows if r is not None]


def _run_pool(
    jobs: Sequence[Job], workers: int, done: Callable[[int, dict[str, Any]], None]
) -> None:
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures: dict[Future[dict[str, Any]], int] = {
            pool.submit(run_job, job): i for i, job in enumerate(jobs)
        }
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_EXCEPTION)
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


def _run_ray(ray: Any, jobs: Sequence[Job], done: Callable[[int, dict[str, Any]], None]) -> None:
    """The jobs as Ray tasks (one CPU each, no retries: a crash fails the sweep as in the
    pool); the first error raised as the run raised it, the other tasks cancelled."""
    remote = ray.remote(num_cpus=1, max_retries=0)(run_job)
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
    if not r["stopped"]:
        return "–"
    return f"{r['stop_rule']} @ {r['stop_time_s']:.3g} s"


def _limits(r: dict[str, Any]) -> str:
    use = r["speed_use_max"]
    # inf: a command where the bound is zero (the flipper height at α = 0)
    shown = "∞" if use is not None and math.isinf(use) else _num(None if use is None else 100 * use)
    text = f"{shown} % / {r['samples_over_limit']}"
    return text + (" / range left" if r["left_range"] else "")


def _contacts(r: dict[str, Any]) -> str:
    return f"{r['contacts']} ({_num(r['min_clearance_mm'], 3)} mm)"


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
    "Case",
    "Job",
    "SolverSpec",
    "VERDICTS",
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
