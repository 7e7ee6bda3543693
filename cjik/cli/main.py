"""Command line: ``cjik run TASK``, ``cjik compare TASK`` (and room for more subcommands).

``cjik run TASK [--solver NAME] [--out DIR] [--json]`` simulates one task file (a path,
or the name of a shipped task such as ``paper_sine_x``), writes ``metrics.json``,
``trajectory.npz`` and the PNG figures (the paper's Figs 6-10 and the axis distance)
into DIR (default ``runs/<task>/``), prints the metrics and says where the figures are.

``cjik compare TASK [--solvers a,b] [--out DIR] [--json]`` runs the built-in solvers
("cj", "cj-paper", "qp": those registered) on the task and prints them side by side
with the paper's reported figures.

Every cjik error (a missing or malformed task file, a bad option) ends with one line on
stderr and exit status 1; usage errors exit with 2 (argparse). A subcommand is a
:class:`Command` in :data:`COMMANDS`; add one there (``bench``, ``stress``...).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cjik.exceptions import CjikError, InvalidInputError
from cjik.experiments.metrics import Series, compute
from cjik.experiments.plots import plot_comparison, plot_run
from cjik.experiments.taskfile import Task, load_task
from cjik.sim.loop import MODES, RunLog
from cjik.solvers import available_solvers

#: Solvers that ``cjik compare`` runs by default (user-registered ones only on request).
BUILTIN_SOLVERS = ("cj", "cj-paper", "qp")


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, one-line help, argument setup and handler (-> exit code)."""

    name: str
    help: str
    arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]


# -- running a task -------------------------------------------------------------------
@dataclass
class Result:
    """One solver's run of a task: its log, metrics, per-sample series and figure files."""

    log: RunLog
    metrics: dict[str, Any]
    series: Series
    figures: list[Path]


def run_task(
    task: Task,
    solver: str | None,
    out: Path,
    *,
    duration: float | None = None,
    mode: str | None = None,
    progress: bool = True,
) -> Result:
    """Simulate ``task`` with ``solver`` and write metrics.json, trajectory.npz, PNGs to ``out``."""
    loop = task.build(solver, duration=duration, mode=mode)
    log = loop.run(progress=progress)
    metrics, series = compute(log, loop.scene.model)
    try:
        out.mkdir(parents=True, exist_ok=True)
        log.save(out / "trajectory.npz")
        (out / "metrics.json").write_text(dumps(metrics) + "\n")
        title = f"{task.name} [{log.solver}]"
        paths = plot_run(series, log.joint_names, log.flipper_index, out, title=title)
    except OSError as exc:
        raise CjikError(f"cannot write results to {out}: {exc.strerror or exc}") from exc
    return Result(log, metrics, series, paths)


def _clean(value: Any) -> Any:
    """JSON-ready copy: NaN/inf -> None, numpy scalars -> Python numbers."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(metrics: dict[str, Any]) -> str:
    return json.dumps(_clean(metrics), indent=2, allow_nan=False)


# -- tables -----------------------------------------------------------------------------
def _f(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return f"{value:.{digits}g}"


def _pair(values: Sequence[float], digits: int = 2) -> str:
    return "/".join(_f(v, digits) for v in values)


def _with_joint(value: float, joint: str, digits: int = 4) -> str:
    return f"{_f(value, digits)} {joint}"


def _contacts(c: dict[str, Any]) -> str:
    return f"{c['samples_with_contact']} / {c['physics_steps_with_contact']}"


def _statuses(summary: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in summary["solver"]["statuses"].items())


@dataclass(frozen=True)
class _Row:
    """One metric of the tables: a label, how to read it from a summary, the paper's figure.

    ``window`` is the summary ``cjik compare`` shows (the paper reports tracking after
    convergence, so those rows use ``after_2s``); ``cjik run`` shows both.
    """

    label: str
    read: Callable[[dict[str, Any]], str]
    paper: str = ""
    window: str = "whole_run"


_ROWS = (
    _Row("position error max [mm]", lambda s: _f(s["position_error_mm"]["max_abs"]),
         "≤ 0.4 (paper)", "after_2s"),
    _Row("orientation error ZYZ max [deg]", lambda s: _f(s["orientation_error_deg"]["max_abs_zyz"]),
         "< 0.01 (paper)", "after_2s"),
    _Row("orientation error angle max [deg]", lambda s: _f(s["orientation_error_deg"]["max_angle"]),
         "", "after_2s"),
    _Row("lateral speed at F_r max [mm/s]", lambda s: _f(s["lateral_speed_mm_s"]["max_abs"]),
         "≤ 4 (paper)", "after_2s"),
    _Row("  of the link's point in the opening",
         lambda s: _f(s["lateral_speed_mm_s"]["max_abs_at_opening"]), "", "after_2s"),
    _Row("lateral speed mean V_x/V_y [mm/s]", lambda s: _pair(s["lateral_speed_mm_s"]["mean_xy"]),
         "≈ 0 (paper)", "after_2s"),
    _Row("axis distance max [mm]", lambda s: _f(s["axis_distance_mm"]["max"]), "≤ 0.1 (our bar)"),
    _Row("flipper speed max [deg/s]", lambda s: _f(s["speed_limits"]["max_flipper_deg_s"]),
         "≤ 45 (limit)"),
    _Row("arm joint speed max [deg/s]", lambda s: _f(s["speed_limits"]["max_joint_deg_s"])),
    _Row("speed-limit use max [%]", lambda s: _with_joint(
        100 * s["speed_limits"]["max_use"], s["speed_limits"]["max_use_joint"]), "≤ 100"),
    _Row("samples over a speed limit", lambda s: _f(s["speed_limits"]["samples_over_limit"]), "0"),
    _Row("range margin min [% of range]",
         lambda s: _with_joint(100 * s["range_margin"]["min"], s["range_margin"]["min_joint"], 3),
         "> 0"),
    _Row("contacts (samples / physics steps)", lambda s: _contacts(s["contacts"]), "0 (our bar)"),
    _Row("clearance min [mm]", lambda s: _f(s["contacts"]["min_clearance_mm"], 3), "> 0"),
    _Row("solver's constraint residual max",
         lambda s: _f(s["solver"]["max_constraint_residual"], 3)),
    _Row("solve time mean / max [ms]",
         lambda s: f"{_f(s['solve_time_ms']['mean'], 3)} / {_f(s['solve_time_ms']['max'], 3)}"),
    _Row("solver statuses", _statuses),
)  # fmt: skip


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(r: Sequence[str]) -> str:
        return "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()

    return "\n".join([line(header), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


_VERDICT = {True: "ok", False: "FAIL", None: "n/a"}


def _checks_line(m: dict[str, Any]) -> str:
    return "checks: " + ", ".join(
        f"{name} {_VERDICT[row['ok']]}" for name, row in m["checks"].items()
    )


def format_run(m: dict[str, Any]) -> str:
    """One run's metrics: after 2 s and whole run, with the paper's figures."""
    head = (
        f"{m['task']} — solver {m['solver']}, {m['mode']}, {m['rate_hz']:g} Hz, "
        f"{m['duration_s']:g} s ({m['whole_run']['samples']} samples)"
    )
    rows = [(r.label, r.read(m["after_2s"]), r.read(m["whole_run"]), r.paper) for r in _ROWS]
    table = _table(("metric", "after 2 s", "whole run", "paper / bar"), rows)
    return f"{head}\n{table}\n{_checks_line(m)}"


def format_compare(task: str, results: dict[str, dict[str, Any]]) -> str:
    """Solvers side by side: tracking after 2 s (the paper's window), the rest whole run."""
    names = list(results)
    rows = [
        (
            r.label
            + (" (t ≥ 2 s)" if r.window == "after_2s" and not r.label.startswith(" ") else ""),
            *(r.read(results[n][r.window]) for n in names),
            r.paper,
        )
        for r in _ROWS
    ]
    first = results[names[0]]
    head = f"{task} — {first['mode']}, {first['rate_hz']:g} Hz, {first['duration_s']:g} s"
    checks = "\n".join(f"{n}: {_checks_line(results[n])}" for n in names)
    return f"{head}\n{_table(('metric', *names, 'paper / bar'), rows)}\n{checks}"


# -- subcommands ------------------------------------------------------------------------
def _task_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", help="task file, or the name of a shipped task (e.g. paper_sine_x)")
    p.add_argument("--out", type=Path, help="output folder (default: runs/<task>/)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--duration", type=float, help="override the task's duration [s]")
    p.add_argument("--mode", choices=MODES, help="override the simulation mode")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _run_arguments(p: argparse.ArgumentParser) -> None:
    _task_arguments(p)
    p.add_argument("--solver", help=f"solver name (registered: {', '.join(available_solvers())})")


def _compare_arguments(p: argparse.ArgumentParser) -> None:
    _task_arguments(p)
    p.add_argument(
        "--solvers",
        help=f"comma-separated solvers (default: those of {', '.join(BUILTIN_SOLVERS)})",
    )


def _run(args: argparse.Namespace) -> int:
    task = load_task(args.task)
    out = args.out or Path("runs") / task.name
    result = run_task(
        task,
        args.solver,
        out,
        duration=args.duration,
        mode=args.mode,
        progress=not args.no_progress,
    )
    if args.json:
        print(dumps(result.metrics))
    else:
        print(format_run(result.metrics))
        print(f"figures: {out}/ ({', '.join(p.name for p in result.figures)})")
        print(f"metrics: {out / 'metrics.json'}; trajectory: {out / 'trajectory.npz'}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    task = load_task(args.task)
    if args.solvers:
        names = [s.strip() for s in args.solvers.split(",") if s.strip()]
    else:
        names = [s for s in BUILTIN_SOLVERS if s in available_solvers()]
    if not names:
        raise CjikError("no solver to compare (give --solvers a,b)")
    out = args.out or Path("runs") / task.name / "compare"
    results = {}
    series = {}
    for name in names:
        r = run_task(
            task,
            name,
            out / name,
            duration=args.duration,
            mode=args.mode,
            progress=not args.no_progress,
        )
        results[name], series[name] = r.metrics, r.series
    try:
        (out / "compare.json").write_text(dumps(results) + "\n")
        figure = plot_comparison(series, out, task.name)
    except OSError as exc:
        raise CjikError(f"cannot write results to {out}: {exc.strerror or exc}") from exc
    if args.json:
        print(dumps(results))
    else:
        print(format_compare(task.name, results))
        print(f"figures: {figure} and {out}/<solver>/*.png; metrics: {out / 'compare.json'}")
    return 0


def _rates_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rates", default="40,10", help="control rates [Hz], comma-separated")
    p.add_argument("--solvers", default="cj,qp", help="solvers, comma-separated")
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def _rates(args: argparse.Namespace) -> int:
    from cjik.experiments.studies import as_records, rate_study, rate_table

    try:
        rates = tuple(float(r) for r in args.rates.split(","))
    except ValueError:
        raise InvalidInputError(
            f"--rates must be numbers separated by commas, got {args.rates!r}"
        ) from None
    results = rate_study(rates=rates, solvers=tuple(args.solvers.split(",")))
    print(json.dumps(as_records(results), indent=2) if args.json else rate_table(results))
    return 0


def _bench_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=1000, help="control steps per entry (default 1000)")
    p.add_argument("--batch", type=int, default=10_000, help="configurations for the batch row")
    p.add_argument(
        "--block",
        type=int,
        default=20,
        help="steps per entry and turn in the warm pass (default 20)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def _bench(args: argparse.Namespace) -> int:
    from cjik.experiments.bench import format_report, run_bench

    if args.steps < 2 or args.batch < 0 or args.block < 1:
        raise InvalidInputError("--steps must be >= 2, --batch >= 0 and --block >= 1")
    report = run_bench(args.steps, args.batch, args.block)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def _stress_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", help="task file, or the name of a shipped task (e.g. paper_sine_x)")
    p.add_argument(
        "--grid", default="faults", help="stress grid file, or a shipped grid's name (faults)"
    )
    p.add_argument(
        "--solvers",
        help="solvers, comma-separated, each NAME[:key=value;...] (default: the grid's, or cj,qp)",
    )
    p.add_argument("--sample", type=int, help="run only N cases drawn at random from the grid")
    p.add_argument("--seed", type=int, default=0, help="seed of --sample (default 0)")
    p.add_argument("--duration", type=float, help="override the task's duration [s]")
    p.add_argument("--mode", choices=MODES, help="override the simulation mode")
    p.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--no-supervisor", action="store_true", help="run without the supervisor")
    p.add_argument("--out", type=Path, help="output folder (default: runs/<task>/stress/)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")


def _stress(args: argparse.Namespace) -> int:
    from cjik.experiments.stress import (
        DEFAULT_SOLVERS,
        load_grid,
        markdown,
        parse_solver,
        run_stress,
        sample_cases,
        write_results,
    )

    task = load_task(args.task)
    cases, grid_solvers = load_grid(args.grid)
    if args.sample is not None:
        if args.sample < 1:
            raise InvalidInputError(f"--sample must be >= 1, got {args.sample}")
        cases = sample_cases(cases, args.sample, args.seed)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise InvalidInputError(f"--duration must be > 0, got {args.duration}")
    if args.workers < 1:
        raise InvalidInputError(f"--workers must be >= 1, got {args.workers}")
    names = (
        [s.strip().replace(";", ",") for s in args.solvers.split(",") if s.strip()]
        if args.solvers
        else list(grid_solvers or DEFAULT_SOLVERS)
    )
    solvers = [parse_solver(n) for n in names]
    if not solvers:
        raise InvalidInputError("--solvers names no solver")

    def progress(done: int, total: int, r: dict[str, Any]) -> None:
        if not args.no_progress:
            print(
                f"[{done}/{total}] {r['case']} × {r['solver']}: axis {r['axis_distance_mm']:.3g} mm, "
                f"{r['verdict']}",
                file=sys.stderr,
                flush=True,
            )

    rows = run_stress(
        task.path,
        cases,
        solvers,
        duration=args.duration,
        mode=args.mode,
        workers=args.workers,
        supervisor=not args.no_supervisor,
        on_result=progress,
    )
    out = args.out or Path("runs") / task.name / "stress"
    meta = {
        "task": task.name,
        "grid": str(args.grid),
        "mode": rows[0]["mode"],
        "duration_s": rows[0]["duration_s"],
        "supervisor": not args.no_supervisor,
        "solvers": [s.label for s in solvers],
    }
    md, js = write_results(rows, out, meta)
    if args.json:
        print(dumps({**meta, "rows": rows}))
    else:
        print(markdown(rows), end="")
        print(f"table: {md}; rows: {js}")
    return 0


COMMANDS: list[Command] = [
    Command("run", "simulate a task file, write metrics/trajectory/figures", _run_arguments, _run),
    Command(
        "compare", "run every built-in solver on a task, side by side", _compare_arguments, _compare
    ),
    Command(
        "bench",
        "per-step time of every solver and backend against a mink baseline, interleaved",
        _bench_arguments,
        _bench,
    ),
    Command(
        "rates",
        "opening error against control rate: velocity-level vs discrete-time constraint",
        _rates_arguments,
        _rates,
    ),
    Command(
        "stress",
        "a task under a grid of faults × solvers, in parallel: table of safety metrics",
        _stress_arguments,
        _stress,
    ),
]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cjik", description="Constrained differential IK: closed-loop runs of task files."
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for cmd in COMMANDS:
        sp = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.arguments(sp)
        sp.set_defaults(handler=cmd.handler)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cjik`` script; returns the exit status."""
    args = parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except CjikError as exc:
        print(f"cjik: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("cjik: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `cjik ... | head`: stop quietly
        sys.stdout = open(os.devnull, "w")  # the interpreter flushes stdout at exit
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
