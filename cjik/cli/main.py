"""Command line: ``cjik COMMAND ...``, one module per command (:data:`COMMANDS`).

A command module (``cjik.cli.tasks``, ``run``, ``compare``, ``bench``, ``rates``,
``stress``) has ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``execute(args) -> exit
status``. Its module level imports nothing heavy: ``add_arguments`` runs only for the
command given (the solver names and the simulation modes it lists cost the solvers and
MuJoCo), and ``execute`` imports the experiments, so ``cjik --help`` stays fast. Add a
command by adding its module to :data:`COMMANDS`.

Exit status: 0 done; 1 a cjik error (a missing or malformed task file, a bad option),
with one line ``cjik: error: ...`` on stderr; 2 a usage error (argparse); 3 ``run``,
``compare``, ``teleop`` or ``replay`` finished but a check of the metrics failed (``cjik:
checks failed: ...`` on stderr; ``--no-check`` exits 0); 4 ``bridge``, ``sim-robot`` or
``operator`` ran but never commanded the arm (the operator: never heard the bridge) or
ended in ERROR (:data:`cjik.cli.wire.WIRE_FAILED`; ``cjik: ...`` on stderr says which); 130
interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

from cjik.cli import (
    bench,
    bridge,
    calibrate,
    compare,
    console,
    operator,
    rates,
    reach,
    render,
    replay,
    run,
    sim_robot,
    stress,
    tasks,
    teleop,
)
from cjik.exceptions import CjikError

#: The subcommands, in the order ``cjik --help`` lists them.
COMMANDS: tuple[ModuleType, ...] = (
    tasks, run, compare, teleop, reach, replay, render, bench, rates, stress, calibrate, bridge,
    sim_robot, operator, console,
)  # fmt: skip


class _CommandParser(argparse.ArgumentParser):
    """A subcommand's parser, whose arguments are added the first time it is used."""

    pending: Callable[[argparse.ArgumentParser], None] | None = None

    def _complete(self) -> None:
        if self.pending is not None:
            add, self.pending = self.pending, None
            add(self)

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        self._complete()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._complete()
        return super().format_usage()

    def format_help(self) -> str:
        self._complete()
        return super().format_help()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cjik", description="Constrained differential IK: closed-loop runs of task files."
    )
    sub = p.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=_CommandParser
    )
    for cmd in COMMANDS:
        sp = sub.add_parser(cmd.NAME, help=cmd.HELP, description=cmd.HELP)
        sp.pending = cmd.add_arguments
        sp.set_defaults(execute=cmd.execute)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cjik`` script; returns the exit status."""
    try:
        args = parser().parse_args(argv)
        return int(args.execute(args))
    except CjikError as exc:
        print(f"cjik: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("cjik: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `cjik ... | head`: stop quietly
        sys.stdout = open(os.devnull, "w")  # the interpreter flushes stdout at exit
        return 0


if __name__ == "__main__":  # pragma: no cover - prefer `python -m cjik.cli` (no runpy warning)
    sys.exit(main())
