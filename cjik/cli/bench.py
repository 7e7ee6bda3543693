"""``cjik bench [--steps N] [--batch N] [--block N]``: the per-step time of every solver and
backend against a mink baseline, interleaved (:mod:`cjik.experiments.bench`).

``cjik bench --bridge [--cycles N] [--rate HZ ...]``: only the ROS 2 bridge over loopback DDS —
its cycle part by part beside the step, latency, overruns, at 40, 250 and 500 Hz by default
(:mod:`cjik.experiments.bridge_bench`)."""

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
    p.add_argument(
        "--bridge",
        action="store_true",
        help="run only the ROS 2 bridge bench (loopback DDS): its cycle part by part beside the "
        "step, latency, overruns",
    )
    p.add_argument(
        "--cycles", type=int, default=400, help="bridge cycles per rate with --bridge (default 400)"
    )
    p.add_argument(
        "--rate",
        type=float,
        nargs="+",
        default=None,
        metavar="HZ",
        help="the bridge's rates with --bridge (default 40 250 500)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def execute(args: argparse.Namespace) -> int:
    if args.bridge:
        from cjik.experiments.bridge_bench import RATES, format_bridge_report, run_bridge_bench

        if args.cycles < 1:
            raise InvalidInputError("--cycles must be >= 1")
        if args.rate is not None and not all(0 < r <= 2000 for r in args.rate):
            raise InvalidInputError("--rate must be in (0, 2000] Hz")
        report = run_bridge_bench(args.cycles, rates=tuple(args.rate or RATES))
        print(json.dumps(report, indent=2) if args.json else format_bridge_report(report))
        return 0
    from cjik.experiments.bench import format_report, run_bench

    if args.steps < 2 or args.batch < 0 or args.block < 1:
        raise InvalidInputError("--steps must be >= 2, --batch >= 0 and --block >= 1")
    report = run_bench(args.steps, args.batch, args.block)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
