"""``cjik sim-robot [TASK] --domain N --duration S --metrics PATH``: the task's scene as a robot.

The MuJoCo scene (physics, 1 kHz, paced to the wall clock) on the ROS 2 wire: it publishes
``/joint_states`` at 100 Hz and executes ``/joint_trajectory_controller/joint_trajectory``
(:mod:`cjik.sim.ros_robot`), so ``cjik bridge`` can drive it as it would drive the real robot.
The flipper goes on the wire as ROSI's four revolute flipper joints (angle α = arccos(h/l_f),
α̇ = −ḣ/(l_f sin α)), named by ``--flipper-joints a,b,c,d`` (default ``flipper_front_left,
flipper_front_right, flipper_rear_left, flipper_rear_right``; the bridge then needs the same
``flipper_joints`` in its ``--config``), or, with ``--flipper-height``, as the model's slide
joint ``flipper_height`` [m].
``--command-type position|velocity`` takes std_msgs/Float64MultiArray commands instead, as
ros2_control's forward position / velocity controllers do
(``/forward_position_controller/commands``, ``/forward_velocity_controller/commands``).
``--config FILE`` reads the bridge's TOML configuration, so both ends agree: its
``command_type``, ``topics.joint_states``, ``topics.command``, ``qos``, ``joint_names`` and
(unless ``--flipper-joints`` or ``--flipper-height`` is given) ``flipper_joints`` (none: the
slide joint ``flipper_height``), and its ``[security]``. ``--enclave DIR``: DDS Security with
an SROS2 enclave.
All DDS traffic stays on 127.0.0.1 (the loopback configuration). At the end a one-line summary
and, with ``--metrics``, the metrics as JSON.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cjik.cli.wire import add_wire_arguments

NAME = "sim-robot"
HELP = "the task's simulated scene as a ROS 2 robot (joint states out, commands in), loopback"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", nargs="?", default="paper_sine_x", help="task file or shipped name")
    p.add_argument(
        "--domain", type=int, help="DDS domain (ROS_DOMAIN_ID; default: the environment's or 0)"
    )
    p.add_argument("--duration", type=float, default=10.0, help="run length [s] (default 10)")
    p.add_argument("--metrics", type=Path, help="write the metrics JSON here")
    p.add_argument(
        "--hold-after", type=float, default=0.1, help="robot-side watchdog [s] (default 0.1)"
    )
    p.add_argument(
        "--config", type=Path, help="the bridge's configuration (TOML), for the same wire"
    )
    add_wire_arguments(p)
    flippers = p.add_mutually_exclusive_group()
    flippers.add_argument(
        "--flipper-joints",
        metavar="A,B,C,D",
        help="the four flipper joints' names on the wire, angles [rad] (default: --config's "
        "flipper_joints, else flipper_front_left,flipper_front_right,flipper_rear_left,"
        "flipper_rear_right)",
    )
    flippers.add_argument(
        "--flipper-height",
        action="store_true",
        help="publish the flipper as its slide joint flipper_height [m] instead",
    )


def execute(args: argparse.Namespace) -> int:
    import json
    import math

    from cjik.cli.run import check_duration_flag
    from cjik.exceptions import InvalidInputError
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task
    from cjik.ros.bridge import BridgeConfig
    from cjik.ros.messages import DEFAULT_QOS, SENSOR_QOS
    from cjik.ros.transport import Participant, Security, domain_from_env, loopback_config
    from cjik.sim.ros_robot import FLIPPER_JOINTS, SimRobot

    check_duration_flag(args.duration)
    if not (math.isfinite(args.hold_after) and args.hold_after > 0):
        raise InvalidInputError(f"--hold-after must be > 0 s, got {args.hold_after!r}")
    overrides: dict = {}
    if args.command_type is not None:
        overrides["command_type"] = args.command_type
    if args.enclave is not None:
        try:
            overrides["security"] = Security.from_enclave(args.enclave)
        except InvalidInputError as exc:
            raise InvalidInputError(f"--enclave: {exc}") from None
    if args.config is None:
        config = BridgeConfig(**overrides)
        flippers: tuple[str, ...] = FLIPPER_JOINTS
    else:
        config = BridgeConfig.from_toml(args.config, **overrides)
        flippers = config.flipper_joints
    if args.flipper_height:
        flippers = ()
    elif args.flipper_joints is not None:
        flippers = tuple(n.strip() for n in args.flipper_joints.split(","))
        if len(flippers) != 4 or len(set(flippers)) != 4 or not all(flippers):
            raise InvalidInputError(
                f"--flipper-joints must be 4 distinct comma-separated names, got "
                f"{args.flipper_joints!r}"
            )
    qos = {"default": DEFAULT_QOS, "sensor": SENSOR_QOS}
    loop = build_loop(load_task(args.task), mode="physics", duration=args.duration)
    domain = args.domain
    if domain is None:
        domain = config.domain if config.domain is not None else domain_from_env()
    with Participant(domain, loopback_config(security=config.security)) as dds:
        sim = SimRobot(
            loop.robot,
            loop.scene,
            loop.constraint,
            loop.q0,
            dds,
            hold_after=args.hold_after,
            flipper_joints=flippers,
            command_type=config.command_type,
            state_topic=config.topics["joint_states"],
            command_topic=config.topics["command"],
            joint_names=config.joint_names,
            state_qos=qos[config.qos["joint_states"]],
            command_qos=qos[config.qos["command"]],
        )
        metrics = sim.run(args.duration)
    if args.metrics is not None:
        args.metrics.parent.mkdir(parents=True, exist_ok=True)
        args.metrics.write_text(json.dumps(metrics, indent=2, allow_nan=True) + "\n")
    if metrics["rejections"]:
        import sys

        for reason in metrics["rejections"]:
            print(f"sim-robot: rejected a command: {reason}", file=sys.stderr)
    print(
        f"sim-robot: {metrics['physics_steps']} steps, {metrics['commands_received']} "
        f"{config.command_type} commands "
        f"({metrics['commands_rejected']} rejected), max axis distance "
        f"{1e3 * metrics['max_axis_distance']:.4f} mm, {metrics['contact_steps']} contact steps"
    )
    return 0
