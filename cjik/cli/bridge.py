"""``cjik bridge [TASK] ...``: :class:`cjik.ros.bridge.Bridge` for the task's robot and constraint.

The task gives the robot and the insertion constraint (engaged at the first valid joint
state); the bridge runs :class:`cjik.Teleop` on the ROS 2 topics of
:mod:`cjik.ros.bridge` at ``--rate`` until ``--duration`` has passed or SIGINT/SIGTERM, then
publishes a halt and prints one summary line (cycles, commands published, final status, and
the latency from an operator twist's stamp to the command computed from it).

DDS: in this version the bridge talks over the loopback interface only (127.0.0.1,
multicast off) unless ``--dds-config FILE`` gives a Cyclone DDS XML configuration for the
robot's network. ``--enclave DIR`` (or the config's ``[security]``) turns DDS Security on
with an SROS2 enclave's certificate, key, CAs and signed documents (it needs a Cyclone DDS
with the security plugins: ``docs/ros-security.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cjik.cli.wire import add_wire_arguments

NAME = "bridge"
HELP = "run the ROS 2 teleoperation bridge for a task's robot (DDS on loopback by default)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from cjik.solvers import available_solvers

    p.add_argument("task", nargs="?", default="paper_sine_x", help="task file or shipped name")
    p.add_argument(
        "--domain",
        type=int,
        help="DDS domain (ROS_DOMAIN_ID); default: --config's, else the environment's, else 0",
    )
    p.add_argument("--solver", help=f"solver name ({', '.join(available_solvers())}; default qp)")
    p.add_argument("--rate", type=float, help="control rate [Hz] (default: --config's, 40)")
    p.add_argument("--config", type=Path, help="bridge configuration (TOML: topics, QoS, names)")
    add_wire_arguments(p)
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: never)")
    net = p.add_mutually_exclusive_group()
    net.add_argument(
        "--loopback",
        action="store_true",
        help="DDS on 127.0.0.1 only, multicast off (the default in this version)",
    )
    net.add_argument(
        "--dds-config",
        type=Path,
        metavar="FILE",
        help="a Cyclone DDS XML configuration instead of loopback (a real robot's network)",
    )


class _Timed:
    """Wraps a Bridge's spin_once: the latency from a twist's stamp to its command's publish."""

    def __init__(self, bridge) -> None:  # type: ignore[no-untyped-def]
        import time

        self.bridge, self._clock = bridge, time.time
        self.latencies: list[float] = []
        self._spin = bridge.spin_once
        bridge.spin_once = self.spin_once

    def spin_once(self, now: float):  # type: ignore[no-untyped-def]
        before = self.bridge.operator_command
        step = self._spin(now)
        after = self.bridge.operator_command
        if step is not None and after is not None and after is not before:
            self.latencies.append(self._clock() - after[1])
        return step


def execute(args: argparse.Namespace) -> int:
    import math

    from cjik.cli.run import check_duration_flag, check_solver_flag
    from cjik.exceptions import InvalidInputError
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task
    from cjik.ros import messages as m
    from cjik.ros.bridge import Bridge, BridgeConfig
    from cjik.ros.transport import (
        Participant,
        Security,
        domain_from_env,
        loopback_config,
        with_security,
    )

    solver = "qp" if args.solver is None else check_solver_flag("--solver", args.solver)
    check_duration_flag(args.duration)
    if args.rate is not None and not (math.isfinite(args.rate) and 0 < args.rate <= 10_000):
        raise InvalidInputError(f"--rate must be in (0, 10000] Hz, got {args.rate!r}")
    overrides: dict = {}
    if args.rate is not None:
        overrides["rate"] = float(args.rate)
    if args.command_type is not None:
        overrides["command_type"] = args.command_type
    if args.enclave is not None:
        try:
            overrides["security"] = Security.from_enclave(args.enclave)
        except InvalidInputError as exc:
            raise InvalidInputError(f"--enclave: {exc}") from None
    if args.config is None:
        config = BridgeConfig(**overrides)
    else:
        config = BridgeConfig.from_toml(args.config, **overrides)
    rate = config.rate
    if args.dds_config is not None:
        try:
            dds_config = args.dds_config.read_text()
        except OSError as exc:
            raise InvalidInputError(f"--dds-config: cannot read {args.dds_config}: {exc}") from None
        if config.security is not None:
            dds_config = with_security(dds_config, config.security)
    else:
        dds_config = loopback_config(security=config.security)
    domain = args.domain
    if domain is None:
        domain = config.domain if config.domain is not None else domain_from_env()
    loop = build_loop(load_task(args.task), mode="kinematic", duration=args.duration)
    with Participant(domain, dds_config) as dds:
        bridge = Bridge(loop.robot, loop.constraint, dds, config=config, solver=solver)
        timed = _Timed(bridge)
        cycles = bridge.run(rate, args.duration)
    level = {
        m.DiagnosticStatus.OK: "OK",
        m.DiagnosticStatus.WARN: "WARN",
        m.DiagnosticStatus.ERROR: "ERROR",
        m.DiagnosticStatus.STALE: "STALE",
    }.get(bridge.level, str(bridge.level))
    lat = sorted(timed.latencies)
    latency = (
        f", twist->command latency median {1e3 * lat[len(lat) // 2]:.1f} ms max "
        f"{1e3 * lat[-1]:.1f} ms ({len(lat)} twists)"
        if lat
        else ""
    )
    secure = ", DDS Security on" if config.security is not None else ""
    print(
        f"bridge: {cycles} cycles at {rate:g} Hz{secure}, {bridge.commands_published} commands "
        f"published, final status {level} ({bridge.message}){latency}",
        flush=True,
    )
    return 0
