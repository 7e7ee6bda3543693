"""``cjik bench [--steps N] [--batch N] [--block N]``: the per-step time of every solver and
backend against a mink baseline, interleaved (:mod:`cjik.experiments.bench`)."""

from __future__ import annotations

import argparse
import json

from cjik.exceptions import InvalidInputError

NAME = "bench"
HELP = "per-step time of every solver and backend against a mink baseline, interleaved"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=1000, help="control steps per entry (default 1000)")
    p.add_argument("--batch", type=int, default=10_000, help="configurations for the batch row")
    p.add_argument(
        "--block",
        type=int,
        default=20,
        help="steps per entry and turn in the warm pass (default 20)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def execute(args: argparse.Namespace) -> int:
    from cjik.experiments.bench import format_report, run_bench

    if args.steps < 2 or args.batch < 0 or args.block < 1:
        raise InvalidInputError("--steps must be >= 2, --batch >= 0 and --block >= 1")
    report = run_bench(args.steps, args.batch, args.block)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
