"""``cjik compare TASK [--solvers a,b]``: run the built-in solvers ("cj", "cj-paper", "qp":
those registered) on a task and print them side by side with the paper's figures.

Exit status 3 (:data:`cjik.cli.run.CHECKS_FAILED`) when a check of any solver's run
failed, unless ``--no-check`` is given (as ``cjik run``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from cjik.cli.format import format_compare
from cjik.cli.run import (
    check_duration_flag,
    check_solver_flag,
    exit_status,
    run_task,
    task_arguments,
)
from cjik.exceptions import CjikError

NAME = "compare"
HELP = "run every built-in solver on a task, side by side"

#: Solvers that ``cjik compare`` runs by default (user-registered ones only on request).
BUILTIN_SOLVERS = ("cj", "cj-paper", "qp")


def add_arguments(p: argparse.ArgumentParser) -> None:
    task_arguments(p)
    p.add_argument(
        "--solvers",
        help=f"comma-separated solvers (default: those of {', '.join(BUILTIN_SOLVERS)})",
    )


def execute(args: argparse.Namespace) -> int:
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.plots import plot_comparison
    from cjik.experiments.taskfile import load_task
    from cjik.solvers import available_solvers

    if args.solvers:
        given = (s.strip() for s in args.solvers.split(","))
        names = [check_solver_flag("--solvers", s) for s in given if s]
    else:
        names = [s for s in BUILTIN_SOLVERS if s in available_solvers()]
    if not names:
        raise CjikError("no solver to compare (give --solvers a,b)")
    check_duration_flag(args.duration)
    task = load_task(args.task)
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
    return exit_status(args, results)
