"""``cjik replay PATH [--solver NAME] [--out DIR] [--json]``: run a teleoperation recording
again, headless and deterministically. With the recorded solver its metrics equal the live
run's (except wall-clock timings); with another solver it is the side-by-side comparison
an incident review asks for."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "replay"
HELP = "replay a teleoperation recording (headless, deterministic)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", type=Path, help="a file written by `cjik teleop --record`")
    p.add_argument("--solver", help="another solver than the recorded one")
    p.add_argument("--out", type=Path, help="output folder (default: runs/replay/<solver>/)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")


def execute(args: argparse.Namespace) -> int:
    from cjik.cli.run import check_solver_flag
    from cjik.cli.teleop import report
    from cjik.experiments.teleop import Recording, replay

    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    recording = Recording.load(args.recording)
    loop = replay(recording, solver=args.solver)
    log = loop.run()
    out = args.out or Path("runs") / "replay" / loop.solver.name
    return report(args, Path(recording.task).stem, loop, log, out)
