"""``cjik teleop [TASK] --device keyboard|spacemouse|FILE ...``: teleoperate the task's scene.

With a window: the conveyor scene in MuJoCo's passive viewer, paced to real time, MuJoCo
physics as in ``cjik run``, the opening, the link axis and the reference drawn, an overlay
with the controller's state, the solver's status, the opening's distance from the axis,
σ_min(J_r) and the speed scale. ``--headless`` runs the same loop without a window, as fast
as it can (a FILE device; for tests and batch use). Every run writes ``metrics.json`` (the
keys of ``cjik run``'s), ``trajectory.npz`` and the figures to ``--out``; ``--record PATH``
writes what :mod:`cjik.cli.replay` needs to run it again.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cjik.exceptions import InvalidInputError

NAME = "teleop"
HELP = "teleoperate a task's scene (viewer or headless), record the operator's stream"
DEVICES = ("keyboard", "mouse", "spacemouse")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from cjik.teleop.controller import FRAMES

    p.add_argument("task", nargs="?", default="paper_sine_x", help="task file or shipped name")
    p.add_argument(
        "--device",
        required=True,
        help="keyboard, mouse, spacemouse, or a CSV file (t,vx,vy,vz,wx,wy,wz,deadman)",
    )
    p.add_argument("--solver", help="solver name (default: the task's)")
    p.add_argument("--frame", choices=FRAMES, default="world", help="the device's frame")
    p.add_argument("--record", type=Path, help="write a recording for `cjik replay`")
    p.add_argument("--out", type=Path, help="output folder (default: runs/<task>/teleop/)")
    p.add_argument("--headless", action="store_true", help="no window, as fast as possible")
    p.add_argument("--duration", type=float, help="run length [s] (default: the task's)")
    p.add_argument("--screenshot", type=Path, help="a PNG of the scene at the end (offscreen)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")


def execute(args: argparse.Namespace) -> int:
    from cjik.cli.run import check_duration_flag, check_solver_flag
    from cjik.experiments.taskfile import load_task
    from cjik.experiments.teleop import Recording, teleop_loop

    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    check_duration_flag(args.duration)
    device = _device(args.device, args.headless)
    task = load_task(args.task)
    loop = teleop_loop(task, device, solver=args.solver, frame=args.frame, duration=args.duration)
    if args.headless:
        log = loop.run()
    else:
        from cjik.sim.viewer import run_in_viewer

        log = run_in_viewer(loop, device)
    if args.record is not None:
        Recording.of(loop, task).save(args.record)
    out = args.out or Path("runs") / task.name / "teleop"
    return report(args, task.name, loop, log, out)


def report(args: argparse.Namespace, name: str, loop, log, out: Path) -> int:  # type: ignore[no-untyped-def]
    """Metrics, trajectory and figures of a teleoperation run (also for ``cjik replay``)."""
    from cjik.cli.format import format_run
    from cjik.cli.run import save_run
    from cjik.experiments.jsonio import dumps

    result = save_run(log, loop.scene.model, out, title=f"{name} [{log.solver}, teleop]")
    if getattr(args, "screenshot", None) is not None:
        from cjik.sim.render import render_scene, save_png

        save_png(render_scene(loop.scene, log.q[-1]), args.screenshot)
    extra = {"rejected_commands": list(loop.rejected), "readings": len(loop.readings)}
    if args.json:
        print(dumps({**result.metrics, "teleop": extra}))
    else:
        print(format_run(result.metrics))
        states = sorted(set(log.controller_state.tolist()))
        print(f"teleop: {len(loop.readings)} readings, states {', '.join(states)}, "
              f"{len(loop.rejected)} rejected command(s)")  # fmt: skip
        print(f"figures: {out}/; metrics: {out / 'metrics.json'}")
    return 0


def _device(spec: str, headless: bool):  # type: ignore[no-untyped-def]
    from cjik.teleop.devices import FileDevice, KeyboardDevice, MouseDevice, SpaceMouse

    if spec in ("keyboard", "mouse"):
        if headless:
            raise InvalidInputError(f"--device {spec} needs the viewer (drop --headless)")
        return KeyboardDevice() if spec == "keyboard" else MouseDevice()
    if spec == "spacemouse":
        return SpaceMouse()
    path = Path(spec)
    if not path.is_file():
        raise InvalidInputError(f"--device: {spec!r} is neither {' nor '.join(DEVICES)} nor a file")
    return FileDevice(path)
