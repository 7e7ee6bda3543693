"""``cjik rates [--rates 40,10] [--solvers cj,qp]``: the opening error against the control
rate, velocity-level against discrete-time constraint (:mod:`cjik.experiments.studies`)."""

from __future__ import annotations

import argparse
import json

from cjik.exceptions import InvalidInputError

NAME = "rates"
HELP = "opening error against control rate: velocity-level vs discrete-time constraint"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rates", default="40,10", help="control rates [Hz], comma-separated")
    p.add_argument("--solvers", default="cj,qp", help="solvers, comma-separated")
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def execute(args: argparse.Namespace) -> int:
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
