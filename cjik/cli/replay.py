"""``cjik replay PATH [--solver NAME] [--out DIR] [--json] [--video [PATH]] [--no-check]``: run
a teleoperation recording again, headless and deterministically. With the recorded solver
its metrics equal the live run's (except wall-clock timings); with another solver it is the
side-by-side comparison an incident review asks for. The task is the recording's: a shipped
task by name, a task file relative to the recording's directory (so a recording copied
with its task replays anywhere). The same summary, checks and exit status as ``cjik
teleop`` (:func:`cjik.cli.teleop.report`).

A ROS 2 bag (``FILE.mcap``: ``cjik teleop --record``, ``cjik bridge --record``, or any bag
with the bridge's topics) replays its operator's stream, the ``/cjik/twist`` and
``/cjik/enable`` messages, on the task's scene (:func:`cjik.experiments.teleop.replay_bag`):
the task and solver are the bag's, ``--task`` names one for a bag cjik did not write."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "replay"
HELP = "replay a teleoperation recording (headless, deterministic)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from cjik.cli.teleop import STATUSES, output_arguments

    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = STATUSES
    p.add_argument(
        "recording",
        type=Path,
        help="a file written by `cjik teleop --record` (.json), or a ROS 2 bag (.mcap) with "
        "the operator's /cjik/twist and /cjik/enable",
    )
    p.add_argument("--solver", help="another solver than the recorded one")
    p.add_argument("--task", help="a bag's task (default: the one the bag names)")
    p.add_argument("--out", type=Path, help="output folder (default: runs/replay/<solver>/)")
    output_arguments(p, "replay.mp4")


def execute(args: argparse.Namespace) -> int:
    from cjik.cli.run import check_solver_flag, check_video_flag
    from cjik.cli.teleop import LiveStatus, report
    from cjik.exceptions import InvalidInputError
    from cjik.experiments.teleop import Recording, replay

    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    check_video_flag(args.video)
    if args.recording.suffix.lower() == ".mcap":
        from cjik.experiments.teleop import replay_bag

        loop = replay_bag(args.recording, solver=args.solver, task=args.task)
    elif args.task is not None:
        raise InvalidInputError("--task is for a bag (.mcap): a JSON recording names its task")
    else:
        loop = replay(Recording.load(args.recording), solver=args.solver)
    with LiveStatus.of(args, loop):
        log = loop.run()
    out = args.out or Path("runs") / "replay" / loop.solver.name
    return report(args, loop.task, loop, log, out, video_name="replay.mp4")
