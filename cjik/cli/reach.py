"""``cjik reach [TASK] [--at q|keyframe] [--solver NAME] [--json] [--figure PATH]``: how far
the operator can drive the end effector from a posture before a bound stops it.

From the task's start posture (``--at``: a keyframe of the robot's MJCF, or nv
comma-separated joint values), along +x … −z and about +x … −z (world axes), with the task's
robot, constraint and solver and the teleoperation controller's defaults
(:func:`cjik.teleop.reach.posture_reach`: a kinematic closed loop of :class:`cjik.Teleop`,
2 cm/s and 0.1 rad/s, until the arm stops progressing or reaches 0.25 m / 90°). One line per
direction — the reach and the bound that ended it — or strict JSON; ``--figure`` writes a
chart of both (:mod:`cjik.experiments.reach_figure`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

from cjik.exceptions import InvalidInputError

NAME = "reach"
HELP = "how far the end effector can move and turn from a posture before a bound stops it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", nargs="?", default="teleop", help="task file or shipped name")
    p.add_argument(
        "--at",
        metavar="q|KEYFRAME",
        help="the posture: a keyframe of the robot's MJCF, or nv comma-separated joint values "
        "(default: the task's start; write --at=-0.1,... when the first value is negative)",
    )
    p.add_argument("--solver", help="solver name (default: the task's)")
    p.add_argument(
        "--margin",
        type=float,
        default=5.0,
        help="end a reach where the arm comes within this of the structure [mm] (5)",
    )
    p.add_argument("--json", action="store_true", help="print the reaches as JSON")
    p.add_argument("--figure", type=Path, metavar="PATH", help="write a PNG chart of the reaches")


def posture_flag(spec: str, robot: Any) -> str | tuple[float, ...]:
    """``--at``: a keyframe name of ``robot`` (checked), or its nv finite joint values
    inside the joint ranges, as a task file's ``robot.start`` takes them."""
    text = spec.strip()
    parts = [x.strip() for x in text.split(",")]
    try:
        values = [float(x) for x in parts]
    except ValueError:
        values = None
    if values is None:
        if "," in text or not text:
            raise InvalidInputError(
                f"--at: {spec!r} is neither a keyframe name nor {robot.nv} comma-separated numbers"
            )
        if text not in robot.keyframes:
            keys = ", ".join(robot.keyframes) or "none"
            raise InvalidInputError(
                f"--at: no keyframe {text!r} in {robot.mjcf_path.name} (keyframes: {keys})"
            )
        return text
    if len(values) != robot.nv:
        raise InvalidInputError(
            f"--at: needs {robot.nv} joint values ({', '.join(robot.joint_names)}), "
            f"got {len(values)}"
        )
    if not all(math.isfinite(x) for x in values):
        raise InvalidInputError(f"--at: the joint values must be finite, got {spec!r}")
    lower, upper = robot.position_limits
    for name, x, lo, hi in zip(robot.joint_names, values, lower, upper, strict=True):
        if not lo - 1e-9 <= x <= hi + 1e-9:
            raise InvalidInputError(f"--at: {name} = {x:g} is outside its range [{lo:g}, {hi:g}]")
    return tuple(values)


def execute(args: argparse.Namespace) -> int:
    from cjik.cli.run import check_solver_flag
    from cjik.experiments.build import build_loop
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.taskfile import load_task
    from cjik.model.robot import load_robot
    from cjik.teleop.controller import Teleop
    from cjik.teleop.reach import posture_reach

    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    if not (math.isfinite(args.margin) and args.margin >= 0.0):
        raise InvalidInputError(f"--margin must be a finite number >= 0 [mm], got {args.margin}")
    task = load_task(args.task)
    if args.at is not None:
        task = dataclasses.replace(task, start=posture_flag(args.at, load_robot(task.robot)))
    # the controller of `cjik teleop TASK` (cjik.experiments.teleop.teleop_loop), without
    # running the scene: the task's robot, constraint (opening at the posture) and solver
    base = build_loop(task, args.solver, mode="kinematic")
    teleop = Teleop(base.robot, base.constraint, base.solver, period=base.period)
    # the controller does not see the structure: the scene's clearance ends a reach where
    # the arm would come within --margin of it (the plate's rim, the rollers, the frame)
    result = posture_reach(teleop, base.q0, clearance=_clearance(base), margin=args.margin * 1e-3)
    posture = f"keyframe {task.start!r}" if isinstance(task.start, str) else "the given q"
    if args.figure is not None:
        from cjik.experiments.reach_figure import plot_reach

        plot_reach(result, args.figure, title=f"{task.name}: reach from {posture}")
    if args.json:
        doc = {
            "task": task.name,
            "path": str(task.path),
            "robot": base.robot.name,
            "posture": task.start if isinstance(task.start, str) else list(task.start),
            "solver": base.solver.name,
            **result.as_dict(),
        }
        print(dumps(doc))
        return 0
    print(format_reach(result, f"{task.name} from {posture} [{base.solver.name}]"))
    if args.figure is not None:
        print(f"figure: {args.figure}")
    return 0


def _clearance(base: Any) -> Any:
    """q -> (the arm's distance from the scene's structure [m], the two geoms' names)."""
    import mujoco

    scene = base.scene
    data = mujoco.MjData(scene.model)
    monitor = scene.monitor

    def clearance(q: Any) -> tuple[float, str]:
        data.qpos[scene.qpos_index] = q
        mujoco.mj_kinematics(scene.model, data)
        distance, (a, b) = monitor.clearance(data)
        return distance, f"{a} and {b}" if a else "the structure"

    return clearance


def format_reach(result: Any, title: str) -> str:
    """The reaches, one line per direction, and the smallest of each motion."""
    s = result.settings
    lines = [
        f"reach of {title}: constant command {1e3 * s.linear_speed:g} mm/s, "
        f"{s.angular_speed:g} rad/s, up to {1e3 * s.linear_cap:g} mm, "
        f"{math.degrees(s.angular_cap):g}°"
    ]
    for r in result.of("translation"):
        lines.append(f"  {r.direction.name}        {1e3 * r.reach:6.1f} mm   {r.reason}")
    for r in result.of("rotation"):
        lines.append(f"  about {r.direction.name}  {math.degrees(r.reach):6.1f}°    {r.reason}")
    for motion, unit in (("translation", "mm"), ("rotation", "°")):
        low = result.smallest(motion)
        if low is not None:
            value = 1e3 * low.reach if unit == "mm" else math.degrees(low.reach)
            sep = " " if unit == "mm" else ""
            lines.append(
                f"smallest {motion}: {value:.1f}{sep}{unit} ({low.direction.name}, {low.reason})"
            )
    return "\n".join(lines)
