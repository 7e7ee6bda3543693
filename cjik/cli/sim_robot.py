"""``cjik sim-robot [TASK] --domain N --duration S --metrics PATH``: the task's scene as a robot.

The MuJoCo scene (physics, 1 kHz, paced to the wall clock) on the ROS 2 wire: it publishes
``/joint_states`` at 100 Hz and executes ``/joint_trajectory_controller/joint_trajectory``
(:mod:`cjik.sim.ros_robot`), so ``cjik bridge`` can drive it as it would drive the real robot.
The flipper goes on the wire as ROSI's four revolute flipper joints (angle α = arccos(h/l_f),
α̇ = −ḣ/(l_f sin α)), named by ``--flipper-joints a,b,c,d`` (default ``flipper_front_left,
flipper_front_right, flipper_rear_left, flipper_rear_right``; the bridge then needs the same
``flipper_joints`` in its ``--config``), or, with ``--flipper-height``, as the model's slide
joint ``flipper_height`` [m].
All DDS traffic stays on 127.0.0.1 (the loopback configuration). At the end a one-line summary
and, with ``--metrics``, the metrics as JSON.
"""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "sim-robot"
HELP = "the task's simulated scene as a ROS 2 robot (joint states out, trajectories in), loopback"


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
    flippers = p.add_mutually_exclusive_group()
    flippers.add_argument(
        "--flipper-joints",
        default="flipper_front_left,flipper_front_right,flipper_rear_left,flipper_rear_right",
        metavar="A,B,C,D",
        help="the four flipper joints' names on the wire, angles [rad] (default "
        "flipper_front_left,flipper_front_right,flipper_rear_left,flipper_rear_right)",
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
    from cjik.ros.transport import Participant, domain_from_env, loopback_config
    from cjik.sim.ros_robot import SimRobot

    check_duration_flag(args.duration)
    if not (math.isfinite(args.hold_after) and args.hold_after > 0):
        raise InvalidInputError(f"--hold-after must be > 0 s, got {args.hold_after!r}")
    flippers: tuple[str, ...] = ()
    if not args.flipper_height:
        flippers = tuple(n.strip() for n in args.flipper_joints.split(","))
        if len(flippers) != 4 or len(set(flippers)) != 4 or not all(flippers):
            raise InvalidInputError(
                f"--flipper-joints must be 4 distinct comma-separated names, got "
                f"{args.flipper_joints!r}"
            )
    loop = build_loop(load_task(args.task), mode="physics", duration=args.duration)
    domain = domain_from_env() if args.domain is None else args.domain
    with Participant(domain, loopback_config()) as dds:
        sim = SimRobot(
            loop.robot,
            loop.scene,
            loop.constraint,
            loop.q0,
            dds,
            hold_after=args.hold_after,
            flipper_joints=flippers,
        )
        metrics = sim.run(args.duration)
    if args.metrics is not None:
        args.metrics.parent.mkdir(parents=True, exist_ok=True)
        args.metrics.write_text(json.dumps(metrics, indent=2, allow_nan=True) + "\n")
    print(
        f"sim-robot: {metrics['physics_steps']} steps, {metrics['commands_received']} commands "
        f"({metrics['commands_rejected']} rejected), max axis distance "
        f"{1e3 * metrics['max_axis_distance']:.4f} mm, {metrics['contact_steps']} contact steps"
    )
    return 0
