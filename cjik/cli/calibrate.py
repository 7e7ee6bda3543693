"""``cjik calibrate-contact TASK [--solver NAME] [--duration S] [--rate HZ] [--out FILE]``:
the contact detector's thresholds from a contact-free run of the task.

Runs the task as planned — no faults, no supervisor, its ``[sensors]`` noise on another
seed — in physics, the momentum observer on the torques it reads, and writes each arm
joint's offset, peak and on/off thresholds (:func:`cjik.experiments.build.calibrate_task`)
as JSON, to name in the task file's ``[sensing] thresholds`` or the bridge's. Thresholds
are per sample rate (the observer's gain and noise depend on it): ``--rate HZ`` calibrates
for torque samples at that rate — the joint-state rate of the robot the bridge reads
(``cjik sim-robot --state-rate``) — instead of every physics step (1 kHz); the file records
the sample period ``dt``. Prints one line per joint.
"""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "calibrate-contact"
HELP = "the contact detector's thresholds from a contact-free run of a task"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", help="task file or shipped name")
    p.add_argument("--solver", help="solver name (default: the task's)")
    p.add_argument("--duration", type=float, help="run length [s] (default: the task's)")
    p.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="the torque samples' rate [Hz]: the joint-state rate the thresholds are for "
        "(default: every physics step, 1000)",
    )
    p.add_argument(
        "--out",
        type=Path,
        help="the thresholds file (default: runs/<task>/contact_thresholds.json)",
    )


def execute(args: argparse.Namespace) -> int:
    from cjik.experiments.build import calibrate_task
    from cjik.experiments.taskfile import load_task
    from cjik.sensing.contact import save_thresholds

    task = load_task(args.task)
    thresholds, about = calibrate_task(task, args.solver, duration=args.duration, rate=args.rate)
    out = args.out or Path("runs") / task.name / "contact_thresholds.json"
    save_thresholds(out, thresholds, **about)
    print(
        f"{task.name} [{about['solver']}]: {about['duration']:g} s contact-free, K_O "
        f"{about['gain']:g}/s, samples every {1e3 * about['dt']:g} ms"
    )
    print(f"{'joint':>8} {'offset':>9} {'rms':>8} {'peak':>8} {'on':>8} {'off':>8}   [N·m]")
    for i, joint in enumerate(about["joints"]):
        print(
            f"{joint:>8} {thresholds.offset[i]:9.4f} {about['rms'][i]:8.4f} "
            f"{thresholds.peak[i]:8.4f} {thresholds.on[i]:8.4f} {thresholds.off[i]:8.4f}"
        )
    print(f"wrote {out}")
    return 0
