"""Command-line options and helpers the ROS 2 commands (``cjik bridge``, ``cjik sim-robot``,
``cjik operator``) share, so every end of the wire is described alike. (No DDS import at
module level: ``cjik --help`` stays fast.)

Exit status :data:`WIRE_FAILED` (4): the command ran to its end but did nothing useful —
the bridge never commanded the arm (no valid, fresh joint states ever came) or its last
status was ERROR; the sim-robot never received a valid command; the operator never heard
the bridge, or the bridge's last status it heard was ERROR. A line ``cjik: ...`` on stderr
says which.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

#: cjik.ros.bridge.COMMAND_TYPES (repeated so the parser need not import cyclonedds)
COMMAND_TYPES = ("trajectory", "position", "velocity")
#: cjik.ros.bridge.FLIPPER_JOINTS (repeated for the same reason; a test checks they agree)
FLIPPER_JOINTS = (
    "flipper_front_left",
    "flipper_front_right",
    "flipper_rear_left",
    "flipper_rear_right",
)
#: exit status of a ROS 2 command that ran but never commanded (or heard) the other end
WIRE_FAILED = 4


def add_wire_arguments(p: argparse.ArgumentParser) -> None:
    """``--command-type`` and ``--enclave``."""
    p.add_argument(
        "--command-type",
        choices=COMMAND_TYPES,
        help="JointTrajectory, or Float64MultiArray positions / velocities for a forward "
        "controller (default: --config's, trajectory)",
    )
    add_enclave_argument(p)


def add_enclave_argument(p: argparse.ArgumentParser) -> None:
    """``--enclave DIR``: DDS Security with an SROS2 enclave."""
    p.add_argument(
        "--enclave",
        type=Path,
        metavar="DIR",
        help="DDS Security with this SROS2 enclave (cert.pem, key.pem, identity_ca.cert.pem, "
        "permissions_ca.cert.pem, governance.p7s, permissions.p7s); default: --config's "
        "[security], or none",
    )


def add_flipper_arguments(p: argparse.ArgumentParser) -> None:
    """``--flipper-joints A,B,C,D`` | ``--flipper-height``: how the flipper goes on the wire
    (the same flags, and the same default, on both ends)."""
    flippers = p.add_mutually_exclusive_group()
    flippers.add_argument(
        "--flipper-joints",
        metavar="A,B,C,D",
        help="the four flipper joints' names on the wire, angles [rad] (default: --config's "
        f"flipper_joints, else {','.join(FLIPPER_JOINTS)})",
    )
    flippers.add_argument(
        "--flipper-height",
        action="store_true",
        help="the flipper as its slide joint flipper_height [m] instead of four angles",
    )


def add_dds_arguments(p: argparse.ArgumentParser) -> None:
    """``--loopback`` | ``--dds-config FILE``."""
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


def add_record_argument(p: argparse.ArgumentParser, what: str) -> None:
    """``--record FILE.mcap``: a ROS 2 bag of the run (:mod:`cjik.ros.bag`)."""
    p.add_argument(
        "--record",
        type=Path,
        metavar="FILE.mcap",
        help=f"record {what} as a ROS 2 bag (MCAP; ros2 bag, rosbags, Foxglove open it)",
    )


def open_recorder(path: Path | None, command: str, task_path: Path, **metadata: object) -> Any:
    """A :class:`cjik.ros.bag.Recorder` writing ``path`` (None: no recording, None back),
    with the ``cjik`` metadata of ``command`` and its task; a path that is not ``.mcap`` or
    cannot be written is a one-line error, before anything runs."""
    if path is None:
        return None
    from cjik.ros.bag import Recorder, bag_metadata, check_bag_path

    check_bag_path(path)
    return Recorder(path, metadata=bag_metadata(command, path, task_path, **metadata))


def wire_config(args: argparse.Namespace, **overrides: Any) -> Any:
    """The :class:`cjik.ros.bridge.BridgeConfig` of ``--config`` (or the defaults) with the
    flags that override it: ``--command-type``, ``--enclave``, ``--flipper-joints`` /
    ``--flipper-height`` (when the command has them) and ``overrides``."""
    from cjik.exceptions import InvalidInputError
    from cjik.ros.bridge import BridgeConfig
    from cjik.ros.transport import Security

    if getattr(args, "command_type", None) is not None:
        overrides["command_type"] = args.command_type
    if getattr(args, "enclave", None) is not None:
        try:
            overrides["security"] = Security.from_enclave(args.enclave)
        except InvalidInputError as exc:
            raise InvalidInputError(f"--enclave: {exc}") from None
    if getattr(args, "flipper_height", False):
        overrides["flipper_joints"] = ()
    elif getattr(args, "flipper_joints", None) is not None:
        names = tuple(n.strip() for n in args.flipper_joints.split(","))
        if len(names) != 4 or len(set(names)) != 4 or not all(names):
            raise InvalidInputError(
                f"--flipper-joints must be 4 distinct comma-separated names, got "
                f"{args.flipper_joints!r}"
            )
        overrides["flipper_joints"] = names
    if getattr(args, "config", None) is None:
        return BridgeConfig(**overrides)
    return BridgeConfig.from_toml(args.config, **overrides)


def dds_settings(args: argparse.Namespace, config: Any) -> tuple[int, str, str]:
    """(domain, Cyclone DDS XML, how it is described) for a command's participant: the
    domain from ``--domain``, else the config's, else ``ROS_DOMAIN_ID``, else 0; the XML of
    ``--dds-config`` (when the command has it) or the loopback configuration, with the
    config's DDS Security added."""
    from cjik.exceptions import InvalidInputError
    from cjik.ros.transport import domain_from_env, loopback_config, with_security

    dds_file = getattr(args, "dds_config", None)
    if dds_file is not None:
        try:
            xml = dds_file.read_text()
        except OSError as exc:
            raise InvalidInputError(f"--dds-config: cannot read {dds_file}: {exc}") from None
        if config.security is not None:
            xml = with_security(xml, config.security)
        where = f"Cyclone DDS configuration {dds_file}"
    else:
        xml = loopback_config(security=config.security)
        where = "loopback 127.0.0.1, multicast off"
    if config.security is not None:
        where += ", DDS Security on"
    domain = args.domain
    if domain is None:
        domain = config.domain if config.domain is not None else domain_from_env()
    return domain, xml, where


def flipper_text(flipper_joints: tuple[str, ...]) -> str:
    """How the flipper goes on the wire, for a start line."""
    if not flipper_joints:
        return "flipper as flipper_height [m]"
    return f"flipper as 4 angles {','.join(flipper_joints)}"


def failed(message: str) -> int:
    """Print ``cjik: message`` on stderr; returns :data:`WIRE_FAILED`."""
    print(f"cjik: {message}", file=sys.stderr, flush=True)
    return WIRE_FAILED


def mm(value: float) -> str:
    """A distance [m] in mm for a status line ("–" when not finite)."""
    import math

    return f"{1e3 * value:.4f} mm" if math.isfinite(value) else "–"
