"""``cjik render TASK [--out DIR] [--width W --height H] [--figures]``: pictures of a task's
scene at its start posture (:mod:`cjik.sim.render`): ``scene.png`` (the robot reaching
through the opening) and ``opening.png`` (the close-up of the link in the hole, with the
opening's centre and the link axis drawn), in DIR (default ``runs/<task>/``).

``--figures`` also simulates the task as ``cjik run`` does (physics, the task's solver),
copies its ``fig6_position_error.png`` and ``axis_distance.png`` next to the pictures and
adds ``opening_tilted.png``, the close-up at the instant the link is tilted most; the run's
other outputs are discarded (``cjik run`` keeps them). So
``cjik render paper_sine_x --out docs/images --figures`` makes every picture the README
shows.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from cjik.exceptions import CjikError, InvalidInputError

NAME = "render"
HELP = "pictures of a task's scene (robot through the opening, close-up); --figures adds plots"

#: the figures of a run that --figures copies
FIGURES = ("fig6_position_error.png", "axis_distance.png")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", help="task file, or the name of a shipped task (e.g. paper_sine_x)")
    p.add_argument("--out", type=Path, help="output folder (default: runs/<task>/)")
    p.add_argument("--width", type=int, default=960, help="scene picture width (default 960)")
    p.add_argument(
        "--height",
        type=int,
        default=600,
        help="scene picture height, and the square close-up's side (default 600)",
    )
    p.add_argument(
        "--figures",
        action="store_true",
        help=f"also run the task (physics) and copy {' and '.join(FIGURES)}, "
        "plus the close-up at the largest tilt (opening_tilted.png)",
    )
    p.add_argument("--solver", help="solver for --figures (default: the task's)")
    p.add_argument("--duration", type=float, help="override the task's duration for --figures [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar for --figures")


def render_task(
    task_name: str | Path,
    out: Path | None = None,
    *,
    width: int = 960,
    height: int = 600,
    figures: bool = False,
    solver: str | None = None,
    duration: float | None = None,
    progress: bool = False,
) -> list[Path]:
    """Write the task's pictures (and with ``figures`` its run's plots) into ``out``.

    Args:
        task_name: a task file or the name of a shipped task.
        out: the folder (default ``runs/<task>/``).
        width, height: the scene picture's size; the close-up is height × height.
        figures: also simulate the task (physics) and copy :data:`FIGURES`, and draw the
            close-up at the largest tilt of the link from the plate's normal.
        solver, duration: override the task's, for the run.
        progress: a progress bar for the run.

    Returns the files written, in the order: scene.png, opening.png[, opening_tilted.png,
    the copied figures].
    """
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task
    from cjik.sim.render import SceneRenderer, save_png

    task = load_task(task_name)
    out = Path("runs") / task.name if out is None else Path(out)
    loop = build_loop(task, mode="kinematic", duration=1.0)  # the scene and q0 only
    written = []
    with SceneRenderer(loop.scene, width, height, link=loop.constraint) as r:
        written.append(save_png(r.render(loop.q0, "scene"), out / "scene.png"))
    with SceneRenderer(loop.scene, height, height, link=loop.constraint) as r:
        written.append(save_png(r.render(loop.q0, "opening"), out / "opening.png"))
    if not figures:
        return written

    from cjik.cli.run import run_task

    with tempfile.TemporaryDirectory(prefix="cjik-render-") as tmp:
        result = run_task(task, solver, Path(tmp), duration=duration, progress=progress)
        log = result.log
        with SceneRenderer(log, height, height) as r:
            k = max(range(len(log.q)), key=lambda i: r.link_tilt(log.q[i]))
            written.append(save_png(r.render(log.q[k], "opening"), out / "opening_tilted.png"))
        for name in FIGURES:
            source = Path(tmp) / name
            if not source.exists():
                raise CjikError(f"the run wrote no {name} (figures: {', '.join(FIGURES)})")
            try:
                written.append(Path(shutil.copyfile(source, out / name)))
            except OSError as exc:
                raise CjikError(f"cannot write {out / name}: {exc.strerror or exc}") from exc
    return written


def execute(args: argparse.Namespace) -> int:
    from cjik.cli.run import check_duration_flag, check_solver_flag

    if args.width < 16 or args.height < 16:
        raise InvalidInputError("--width and --height must be at least 16 pixels")
    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    check_duration_flag(args.duration)
    written = render_task(
        args.task,
        args.out,
        width=args.width,
        height=args.height,
        figures=args.figures,
        solver=args.solver,
        duration=args.duration,
        progress=args.figures and not args.no_progress,
    )
    folder = written[0].parent
    print(f"pictures: {folder}/ ({', '.join(p.name for p in written)})")
    return 0
