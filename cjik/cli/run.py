"""``cjik run TASK``: simulate one task file (a path, or the name of a shipped task such as
``paper_sine_x``), write ``metrics.json``, ``trajectory.npz`` and the PNG figures (the
paper's Figs 6-10 and the axis distance) into DIR (default ``runs/<task>/``), print the
metrics (and, for a supervised task, the supervisor's warnings and stop) and say where the
figures are.

``--record FILE.mcap``: the run's samples as a ROS 2 bag (joint states, commands, status,
``/tf``; simulated time; :func:`cjik.ros.bag.record_run`).

Exit status :data:`CHECKS_FAILED` (3) when a check of the metrics failed (the line
``cjik: checks failed: ...`` on stderr says which), unless ``--no-check`` is given; a check
without samples to judge (``n/a``) does not fail.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cjik.cli.format import failed_checks, format_run
from cjik.exceptions import CjikError, InvalidInputError, SolverNotFound

if TYPE_CHECKING:
    from cjik.experiments.metrics import Series
    from cjik.experiments.taskfile import Task
    from cjik.sim.log import RunLog

NAME = "run"
HELP = "simulate a task file, write metrics/trajectory/figures"

#: exit status of ``cjik run`` / ``cjik compare`` when a check failed (without --no-check)
CHECKS_FAILED = 3


def task_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of a command that simulates one task (``run``, ``compare``)."""
    from cjik.sim.options import MODES

    p.add_argument("task", help="task file, or the name of a shipped task (e.g. paper_sine_x)")
    p.add_argument("--out", type=Path, help="output folder (default: runs/<task>/)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--duration", type=float, help="override the task's duration [s]")
    p.add_argument("--mode", choices=MODES, help="override the simulation mode")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--no-check",
        action="store_true",
        help=f"exit with status 0 even when a check fails (default: {CHECKS_FAILED})",
    )


def check_solver_flag(flag: str, name: str) -> str:
    """``name`` if it is a registered solver, else the error that names ``flag``:
    ``--solver: unknown solver 'foo'; valid names: cj, cj-paper, qp``."""
    from cjik.solvers import available_solvers

    if name not in available_solvers():
        raise InvalidInputError(f"{flag}: {SolverNotFound('solver', name, available_solvers())}")
    return name


def check_duration_flag(duration: float | None) -> None:
    """``--duration`` follows a task file's rule (> 0 and finite) and its wording."""
    from cjik.experiments.taskhead import duration_problem  # (the core alone: cjik bridge)

    if duration is not None and (problem := duration_problem(duration)) is not None:
        raise InvalidInputError(f"--duration: {problem}")


def check_video_flag(video: str | None) -> None:
    """``--video PATH`` ends in .mp4 (so a task name after ``--video`` is not taken for it)."""
    if video and Path(video).suffix.lower() != ".mp4":
        raise InvalidInputError(
            f"--video: {video!r} is not an .mp4 path (give one, or put --video last to "
            "write <out>/<command>.mp4)"
        )


def write_video(log: RunLog, path: Path, args: argparse.Namespace) -> None:
    """The run's MP4, a progress bar on a terminal while it encodes (a line before it
    elsewhere); where it went on stdout (stderr with --json)."""
    from cjik.sim.render import video

    show = not getattr(args, "no_progress", False)
    if show:
        print(f"video: encoding {path} (q replayed offscreen, real time at 30 fps) ...",
              file=sys.stderr, flush=True)  # fmt: skip
    done = video(log, path, progress=show)
    print(f"video: {done}", file=sys.stderr if args.json else sys.stdout)


def exit_status(args: argparse.Namespace, results: dict[str, dict[str, Any]]) -> int:
    """0, or :data:`CHECKS_FAILED` with the line ``cjik: checks failed: ...`` on stderr
    when a check of ``results`` (metrics by solver) failed and ``--no-check`` is not given."""
    failed = None if args.no_check else failed_checks(results)
    if failed is None:
        return 0
    print(f"cjik: {failed}", file=sys.stderr)
    return CHECKS_FAILED


def add_arguments(p: argparse.ArgumentParser) -> None:
    from cjik.solvers import available_solvers

    task_arguments(p)
    p.add_argument("--solver", help=f"solver name (registered: {', '.join(available_solvers())})")
    p.add_argument(
        "--video",
        nargs="?",
        const="",
        metavar="PATH",
        help="also write an MP4 of the run (q replayed); PATH default: <out>/run.mp4",
    )
    from cjik.cli.wire import add_record_argument

    add_record_argument(p, "the run's joint states, commands, status and /tf")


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
    record: Path | None = None,
) -> Result:
    """Simulate ``task`` with ``solver`` and write metrics.json, trajectory.npz, PNGs to ``out``;
    with ``record`` (``.mcap``) also the run's samples as a ROS 2 bag
    (:func:`cjik.ros.bag.record_run`)."""
    import contextlib

    from cjik.cli.wire import open_recorder
    from cjik.experiments.build import build_loop

    loop = build_loop(task, solver, duration=duration, mode=mode)
    recorder = open_recorder(
        record, "run", task.path, solver=loop.solver.name, rate=1.0 / loop.period,
        clock="simulation", duration=loop.duration, mode=loop.options.mode,
    )  # fmt: skip
    with recorder if recorder is not None else contextlib.nullcontext():
        log = loop.run(progress=progress)
        if recorder is not None:
            from cjik.ros.bag import record_run

            record_run(recorder, log, loop.robot, loop.constraint)
    if recorder is not None:
        print(f"run record: {recorder.summary()}", file=sys.stderr)
    return save_run(log, loop.scene.model, out, title=f"{task.name} [{log.solver}]")


def save_run(log: RunLog, model: Any, out: Path, title: str) -> Result:
    """The metrics of a run (MuJoCo ``model``), written with its log and figures to ``out``:
    metrics.json, trajectory.npz and the PNGs (also for teleoperation runs and replays)."""
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.metrics import compute
    from cjik.experiments.plots import plot_run

    metrics, series = compute(log, model)
    try:
        out.mkdir(parents=True, exist_ok=True)
        log.save(out / "trajectory.npz")
        (out / "metrics.json").write_text(dumps(metrics) + "\n")
        paths = plot_run(series, log.joint_names, log.flipper_index, out, title=title)
    except OSError as exc:
        raise CjikError(f"cannot write results to {out}: {exc.strerror or exc}") from exc
    return Result(log, metrics, series, paths)


def execute(args: argparse.Namespace) -> int:
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.taskfile import load_task

    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    check_duration_flag(args.duration)
    check_video_flag(args.video)
    if args.record is not None:
        from cjik.ros.bag import check_bag_path

        check_bag_path(args.record)  # (before the run)
    task = load_task(args.task)
    out = args.out or Path("runs") / task.name
    result = run_task(
        task,
        args.solver,
        out,
        duration=args.duration,
        mode=args.mode,
        progress=not args.no_progress,
        record=args.record,
    )
    if args.json:
        print(dumps(result.metrics))
    else:
        print(format_run(result.metrics))
        print(f"figures: {out}/ ({', '.join(p.name for p in result.figures)})")
        print(f"metrics: {out / 'metrics.json'}; trajectory: {out / 'trajectory.npz'}")
    if args.video is not None:
        write_video(result.log, Path(args.video) if args.video else out / "run.mp4", args)
    return exit_status(args, {result.log.solver: result.metrics})
