"""``cjik console [TASK] [--sim | --domain N] [--host H] [--port P] [--token T]``: the
operator's console, one browser page (:mod:`cjik.console`).

``--sim`` (default) runs the task's MuJoCo scene in this process at real time; ``--domain N``
makes the page an operator of ``cjik bridge`` on DDS domain N. The page, its API and its
live connection need the session's token (generated unless ``--token`` is given; the URL
printed at the start carries it). Binds 127.0.0.1 unless ``--host`` says otherwise (which
prints a warning: anyone who can reach that address and has the token can drive the arm).
The session ends after ``--duration`` seconds (default one hour), on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import ipaddress
import sys

NAME = "console"
HELP = "the operator's console in a browser: the scene, hold to enable, jog, the status"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", nargs="?", default="paper_sine_x", help="task file or shipped name")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--sim", action="store_true", help="the task's MuJoCo scene (default)")
    where.add_argument("--domain", type=int, help="operate `cjik bridge` on this DDS domain")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="port (8765; 0: any free port)")
    p.add_argument("--token", help="the session's token (default: a random one)")
    p.add_argument("--solver", help="solver name (--sim; default: the task's)")
    p.add_argument("--duration", type=float, default=3600.0, help="session length [s] (3600)")


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def execute(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from cjik.cli.run import check_duration_flag, check_solver_flag
    from cjik.exceptions import InvalidInputError
    from cjik.optional import require

    require("websockets", "console", "the console")
    from cjik.console.server import ConsoleServer, new_token

    check_duration_flag(args.duration)
    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    if not 0 <= args.port <= 65535:
        raise InvalidInputError(f"--port must be in [0, 65535], got {args.port}")
    token = args.token if args.token is not None else new_token()
    if len(token) < 8 or not token.isascii() or not token.isprintable() or " " in token:
        raise InvalidInputError("--token must be at least 8 printable ASCII characters, no spaces")
    if not _loopback(args.host):
        print(
            f"cjik: warning: the console listens on {args.host}, not loopback: anyone who can "
            "reach it and has the token can drive the arm",
            file=sys.stderr,
        )
    backend = _backend(args)
    server = ConsoleServer(backend, token, host=args.host, port=args.port)

    async def main() -> None:
        until, started = asyncio.Event(), asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, until.set)
        task = asyncio.create_task(server.serve(until, started))
        await started.wait()
        shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        print(f"console: http://{shown}:{server.port}/?token={token}", flush=True)
        print(f"console: {backend.describe()['task']}, {backend.describe()['backend']}", flush=True)
        backend.start()
        end = loop.time() + args.duration
        while not until.is_set() and not backend.done.is_set() and loop.time() < end:
            await asyncio.sleep(0.1)
        until.set()
        await task

    try:
        asyncio.run(main())
    finally:
        backend.stop()
    print(f"cjik console: ended ({len(server.errors)} refused messages)")
    return 0


def _backend(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from cjik.experiments.taskfile import load_task

    task = load_task(args.task)
    if args.domain is not None:
        from cjik.console.bridge import BridgeBackend

        return BridgeBackend(task, domain=args.domain, duration=args.duration)
    from cjik.console.backends import SimBackend

    return SimBackend(task, duration=args.duration, solver=args.solver)
