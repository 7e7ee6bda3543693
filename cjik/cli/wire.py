"""Command-line options the ROS 2 commands (``cjik bridge``, ``cjik sim-robot``) share, so both
ends of the wire are described alike. (No DDS import here: ``cjik --help`` stays fast.)"""

from __future__ import annotations

import argparse
from pathlib import Path

#: cjik.ros.bridge.COMMAND_TYPES (repeated so the parser need not import cyclonedds)
COMMAND_TYPES = ("trajectory", "position", "velocity")


def add_wire_arguments(p: argparse.ArgumentParser) -> None:
    """``--command-type`` and ``--enclave``."""
    p.add_argument(
        "--command-type",
        choices=COMMAND_TYPES,
        help="JointTrajectory, or Float64MultiArray positions / velocities for a forward "
        "controller (default: --config's, trajectory)",
    )
    p.add_argument(
        "--enclave",
        type=Path,
        metavar="DIR",
        help="DDS Security with this SROS2 enclave (cert.pem, key.pem, identity_ca.cert.pem, "
        "permissions_ca.cert.pem, governance.p7s, permissions.p7s); default: --config's "
        "[security], or none",
    )
