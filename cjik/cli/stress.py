"""``cjik stress TASK [--grid FILE] [--solvers a,b] ...``: a task under a grid of faults ×
solvers in parallel processes (:mod:`cjik.experiments.stress`); writes DIR/stress.md and
stress.json and prints the table of safety metrics."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cjik.exceptions import CjikError, InvalidInputError

NAME = "stress"
HELP = "a task under a grid of faults × solvers, in parallel: table of safety metrics"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from cjik.sim.options import MODES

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
    p.add_argument(
        "--workers",
        type=int,
        help="parallel runs: processes (default 2), or with --backend ray the CPUs of the "
        "local Ray instance (default: all cores)",
    )
    p.add_argument(
        "--backend",
        choices=("process", "ray"),
        default="process",
        help="run the jobs in local processes, or as Ray tasks (needs cjik[distributed]) "
        "(default process)",
    )
    p.add_argument(
        "--address",
        metavar="ADDR",
        help="with --backend ray: the Ray cluster to join (auto, HOST:PORT or ray://HOST:PORT); "
        "default: a local instance on 127.0.0.1, stopped at the end",
    )
    p.add_argument("--no-supervisor", action="store_true", help="run without the supervisor")
    p.add_argument("--out", type=Path, help="output folder (default: runs/<task>/stress/)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")


def execute(args: argparse.Namespace) -> int:
    from cjik.cli.run import check_duration_flag, check_solver_flag
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.stress import (
        DEFAULT_SOLVERS,
        load_grid,
        markdown,
        parse_solver,
        run_stress,
        sample_cases,
        write_results,
    )
    from cjik.experiments.taskfile import load_task

    task = load_task(args.task)
    cases, grid_solvers = load_grid(args.grid)
    if args.sample is not None:
        if args.sample < 1:
            raise InvalidInputError(f"--sample must be >= 1, got {args.sample}")
        cases = sample_cases(cases, args.sample, args.seed)
    check_duration_flag(args.duration)
    if args.workers is not None and args.workers < 1:
        raise InvalidInputError(f"--workers must be >= 1, got {args.workers}")
    if args.address is not None and args.backend != "ray":
        raise InvalidInputError("--address needs --backend ray")
    names = (
        [s.strip().replace(";", ",") for s in args.solvers.split(",") if s.strip()]
        if args.solvers
        else list(grid_solvers or DEFAULT_SOLVERS)
    )
    for n in names:  # the flag named in the error
        check_solver_flag("--solvers", n.partition(":")[0])
    try:
        solvers = [parse_solver(n) for n in names]
    except CjikError as exc:
        raise InvalidInputError(f"--solvers: {exc}") from None
    if not solvers:
        raise InvalidInputError("--solvers names no solver")

    def calibrated(done: int, total: int, about: dict[str, Any]) -> None:
        if not args.no_progress:
            on = about["on"]
            print(
                f"[calibration {done}/{total}] {about['solver']}: contact thresholds "
                f"{min(on):.3g}–{max(on):.3g} N·m",
                file=sys.stderr,
                flush=True,
            )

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
        on_calibrated=calibrated,
        backend=args.backend,
        address=args.address,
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
