"""``cjik teleop [TASK] --device mouse|spacemouse|FILE ...``: teleoperate the task's scene.

With a window: the conveyor scene in MuJoCo's passive viewer, paced to real time, MuJoCo
physics as in ``cjik run``, the opening, the link axis and the reference drawn, an overlay
with the controller's state, the solver's status, the opening's distance from the axis,
σ_min(J_r) and the speed scale. ``--headless`` runs the same loop without a window, as fast
as it can (a FILE device; for tests and batch use). Every run writes ``metrics.json`` (the
keys of ``cjik run``'s, its ``checks`` the operator's, plus ``teleop``: what slowed or
stopped the arm), ``trajectory.npz`` and the figures to ``--out``; ``--record PATH`` writes
what :mod:`cjik.cli.replay` needs to run it again: a ``.json`` recording (the device stream
and the controller's options, replayed exactly), or with a ``.mcap`` path a ROS 2 bag of the
run's samples on the wire's topics and ``/tf`` (:func:`cjik.ros.bag.record_run`), whose
operator stream ``cjik replay`` plays again.

A task with ``[sensing] enabled = true`` (and physics) gives the controller contact sensing
and its reaction, fed every physics step from the scene's torque sensors (``[sensors]``):
the thresholds are the file ``[sensing] thresholds`` names, else a calibration run of the
task first (said on stderr); ``metrics.json`` then has its ``sensing`` block.

While it runs, a status on stderr says what the controller does and why (:class:`LiveStatus`):
on a terminal one line, redrawn, with the simulated time, the state, the speed scale and
every limit that slows or stops the arm; otherwise (a log, a pipe) one line per change. The
end-of-run summary names each limit (which joint or bound, how close, from when, for how
long). Exit status :data:`cjik.cli.run.CHECKS_FAILED` (3) when an operator's check failed
(:func:`cjik.experiments.teleop.operator_checks`), unless ``--no-check``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from cjik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from cjik.sim.log import RunLog
    from cjik.sim.teleop import TeleopLoop
    from cjik.teleop.controller import TeleopStep

NAME = "teleop"
HELP = "teleoperate a task's scene (viewer or headless), record the operator's stream"
DEVICES = ("keyboard", "mouse", "spacemouse")

#: what the teleop CLI prints, explained (``cjik teleop --help``; the README's table)
STATUSES = """\
states (the controller):
  following   following the operator's twist (slowed by the limits named)
  halting     the stream is stale or the deadman released: the twist ramps to zero
              over halt_time (0.15 s)
  idle        no operator motion: theta_dot = 0, the drives hold
  stopped     the supervisor stopped the arm (its ramp, then zero) until reset
  contact     the joint torques felt the rim ([sensing] enabled): the operator is not
              followed, the link backs off (or the opening is re-registered), then
              theta_dot = 0 until reset
solver statuses (each control step):
  ok                  tracked, the constraint's promise met, inside the bounds
  limited             a speed bound is active: tracking reduced, constraint and bounds kept
  correction_limited  the bounds keep the step from the promised decay of the opening error
  singular            J_r (or A) near singular: damped / least-squares / zero output
  limits_exceeded     the law's output leaves the bounds (literal laws only)
  constraint_violated the output does not meet the constraint
  infeasible          the constraint cannot be held here: zero output
  failed              the backend failed: zero output
  skipped             no solve this step: idle or stopped (theta_dot = 0, or the
                      supervisor's ramp)
limits (what slowed or stopped the arm):
  range end, insertion depth, singularity, speed bound, acceleration, operator speed,
  stale command, no command, deadman, supervisor stop, solver, contact
checks: ok (kept), FAIL (exit status 3 unless --no-check), n/a (no samples to judge)
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from cjik.sim.options import MODES
    from cjik.teleop.controller import FRAMES

    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = STATUSES
    p.add_argument("task", nargs="?", default="paper_sine_x", help="task file or shipped name")
    p.add_argument(
        "--device",
        required=True,
        help="mouse (the viewer's target sphere), spacemouse, or a CSV file "
        "(t,vx,vy,vz,wx,wy,wz,deadman); the keyboard drives the arm in `cjik console`",
    )
    p.add_argument("--solver", help="solver name (default: the task's)")
    p.add_argument("--frame", choices=FRAMES, default="world", help="the device's frame")
    p.add_argument(
        "--record",
        type=Path,
        help="write a recording for `cjik replay`: FILE.json the device stream (replayed "
        "exactly), FILE.mcap a ROS 2 bag (the topics of the wire and /tf)",
    )
    p.add_argument("--out", type=Path, help="output folder (default: runs/<task>/teleop/)")
    p.add_argument("--headless", action="store_true", help="no window, as fast as possible")
    p.add_argument("--duration", type=float, help="run length [s] (default: the task's)")
    p.add_argument("--mode", choices=MODES, help="override the simulation mode")
    p.add_argument("--screenshot", type=Path, help="a PNG of the scene at the end (offscreen)")
    output_arguments(p, "teleop.mp4")


def output_arguments(p: argparse.ArgumentParser, video_name: str) -> None:
    """The output flags ``teleop`` and ``replay`` share."""
    from cjik.cli.run import CHECKS_FAILED

    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument(
        "--video",
        nargs="?",
        const="",
        metavar="PATH",
        help=f"also write an MP4 of the run (q replayed); PATH default: <out>/{video_name}",
    )
    p.add_argument("--no-progress", action="store_true", help="no live status on stderr")
    p.add_argument(
        "--no-check",
        action="store_true",
        help=f"exit with status 0 even when a check fails (default: {CHECKS_FAILED})",
    )


def execute(args: argparse.Namespace) -> int:
    from cjik.cli.run import check_duration_flag, check_solver_flag, check_video_flag
    from cjik.experiments.taskfile import load_task
    from cjik.experiments.teleop import Recording, teleop_loop

    if args.solver is not None:
        check_solver_flag("--solver", args.solver)
    check_duration_flag(args.duration)
    check_video_flag(args.video)
    bag = args.record is not None and args.record.suffix.lower() == ".mcap"
    device = _device(args.device, args.headless)
    task = load_task(args.task)
    _say_calibration(task, args)
    loop = teleop_loop(
        task, device, solver=args.solver, frame=args.frame, duration=args.duration,
        mode=args.mode,
    )  # fmt: skip
    recorder = None
    if bag:
        from cjik.cli.wire import open_recorder

        recorder = open_recorder(
            args.record, "teleop", task.path, solver=loop.solver.name, rate=1.0 / loop.period,
            clock="simulation", frame=loop.frame, duration=loop.duration,
            mode=loop.options.mode,
        )  # fmt: skip
    with recorder if recorder is not None else contextlib.nullcontext():
        with LiveStatus.of(args, loop):
            if args.headless:
                log = loop.run()
            else:
                from cjik.sim.viewer import run_in_viewer

                log = run_in_viewer(loop, device)
        if recorder is not None:
            from cjik.ros.bag import record_run

            record_run(recorder, log, loop.robot, loop.constraint, readings=loop.readings,
                       frame=loop.frame)  # fmt: skip
    if recorder is not None:
        print(f"teleop record: {recorder.summary()}", file=sys.stderr)
    elif args.record is not None:
        Recording.of(loop, task).save(args.record)
    out = args.out or Path("runs") / task.name / "teleop"
    return report(args, task.name, loop, log, out, video_name="teleop.mp4")


def _say_calibration(task: Any, args: argparse.Namespace) -> None:
    """Say on stderr that the loop's builder will calibrate the contact detector first (a
    task with ``[sensing] enabled``, physics and no thresholds file: the builder runs
    :func:`cjik.experiments.build.task_thresholds`)."""
    if not task.sensing.enabled or task.sensing.thresholds is not None:
        return
    if (args.mode or task.sim.mode) != "physics":
        return  # (the builder says that sensing needs physics)
    print(
        f"cjik teleop: {task.name}: [sensing] names no thresholds file: calibrating the "
        "contact detector on the task's contact-free run (cjik calibrate-contact writes "
        "one to name)",
        file=sys.stderr,
        flush=True,
    )


def report(
    args: argparse.Namespace,
    name: str,
    loop: TeleopLoop,
    log: RunLog,
    out: Path,
    video_name: str = "teleop.mp4",
) -> int:
    """Metrics (with the operator's checks and the ``teleop`` summary), trajectory and
    figures of a teleoperation run (also for ``cjik replay``); the exit status."""
    from cjik.cli.format import format_teleop
    from cjik.cli.run import exit_status, save_run, write_video
    from cjik.exceptions import CjikError
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.teleop import operator_checks, teleop_summary

    result = save_run(log, loop.scene.model, out, title=f"{name} [{log.solver}, teleop]")
    flipper = loop.robot.flipper
    limit = 45.0 if flipper is None else math.degrees(flipper.speed_limit)
    metrics = {
        **result.metrics,
        "checks": operator_checks(result.metrics, result.series, limit),
        "teleop": teleop_summary(loop, log),
    }
    text = dumps(metrics)
    try:
        (out / "metrics.json").write_text(text + "\n")
    except OSError as exc:
        raise CjikError(f"cannot write results to {out}: {exc.strerror or exc}") from exc
    if getattr(args, "screenshot", None) is not None:
        from cjik.sim.render import save_png
        from cjik.sim.viewer import operator_picture

        # what the operator sees: the opening's view with the status written on it
        save_png(operator_picture(loop, log.q[-1]), args.screenshot)
    if args.json:
        print(text)
    else:
        print(format_teleop(metrics))
        print(f"figures: {out}/; metrics: {out / 'metrics.json'}")
    if args.video is not None:
        write_video(log, Path(args.video) if args.video else out / video_name, args)
    return exit_status(args, {log.solver: metrics})


class LiveStatus:
    """The controller's status while a run goes on, on ``stream`` (stderr).

    On a terminal: one line, redrawn at most every ``refresh`` seconds of wall time —
    simulated time, state, speed scale and every limit that applies, with when it began
    (simulated time). Otherwise one line per change: a state entered (with the
    controller's message), a limit begun (its sentence), a limit over (after ``settle``
    seconds of simulated time without it, so that a limit flickering on and off at a
    bound makes one line, not one a cycle).

    Args:
        loop: the teleoperation loop (its ``history`` gives the limits' start times).
        stream: where to write; tty: whether it is a terminal (default: ask it).
        refresh: wall-clock seconds between redraws on a terminal.
        settle: simulated seconds a limit must be absent to count as over.
    """

    def __init__(
        self,
        loop: TeleopLoop,
        stream: TextIO | None = None,
        tty: bool | None = None,
        refresh: float = 0.1,
        settle: float = 0.25,
    ) -> None:
        self.loop = loop
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(self.stream.isatty()) if tty is None else tty
        self.refresh, self.settle = refresh, settle
        self._drawn = -math.inf
        self._state = ""
        self._shown: dict[tuple[str, str], tuple[str, float]] = {}  # key → (label, began)
        self._gone: dict[tuple[str, str], float] = {}  # key → when it was last absent from

    @classmethod
    def of(cls, args: argparse.Namespace, loop: TeleopLoop) -> LiveStatus | _Off:
        """The live status the flags ask for (none with --no-progress)."""
        return _Off() if getattr(args, "no_progress", False) else cls(loop)

    def __enter__(self) -> LiveStatus:
        self.loop.observer = self
        return self

    def __exit__(self, *exc: object) -> None:
        self.loop.observer = None
        if self.tty and math.isfinite(self._drawn):
            self.stream.write("\r\x1b[K")  # the summary starts on a clean line
            self.stream.flush()

    def __call__(self, t: float, step: TeleopStep) -> None:
        if self.tty:
            now = time.monotonic()
            if now - self._drawn >= self.refresh or step.state.value != self._state:
                self._drawn, self._state = now, step.state.value
                self._draw(t, step)
        else:
            self._changes(t, step)

    def line(self, t: float, step: TeleopStep) -> str:
        """The terminal's line: "t 0.93/3 s  following  scale 0.61  flipper_height at
        4.1 % of its range from its upper end (12.3 mm) [from 0.82 s]"."""
        started = {e.first.key: e.start for e in self.loop.history.active()}
        why = "; ".join(
            f"{limit.text or limit.label} [from {started.get(limit.key, t):.2f} s]"
            for limit in step.limits
        )
        return (
            f"t {t:.2f}/{self.loop.duration:g} s  {step.state.value}  scale {step.scale:.2f}"
            f"  {why or ('following freely' if step.state.value == 'following' else '')}"
        ).rstrip()

    def _draw(self, t: float, step: TeleopStep) -> None:
        width = shutil.get_terminal_size((120, 20)).columns - 1
        self.stream.write("\r\x1b[K" + self.line(t, step)[:width])
        self.stream.flush()

    def _changes(self, t: float, step: TeleopStep) -> None:
        out = []
        if step.state.value != self._state:
            self._state = step.state.value
            out.append(
                f"t={t:.3f} s: {self._state}" + (f" — {step.message}" if step.message else "")
            )
        current = {limit.key: limit for limit in step.limits}
        for key, limit in current.items():
            self._gone.pop(key, None)
            if key not in self._shown:
                self._shown[key] = (limit.label, t)
                out.append(f"t={t:.3f} s: {limit.label}: {limit.text}")
        for key in [k for k in self._shown if k not in current]:
            gone = self._gone.setdefault(key, t)
            if t - gone >= self.settle - 1e-9:
                label, began = self._shown.pop(key)
                del self._gone[key]
                out.append(f"t={gone:.3f} s: {label} over (since {began:.3f} s)")
        for text in out:
            self.stream.write(f"teleop {text}\n")
        if out:
            self.stream.flush()


class _Off:
    """No live status (--no-progress)."""

    def __enter__(self) -> _Off:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def _device(spec: str, headless: bool) -> Any:
    from cjik.teleop.devices import FileDevice, MouseDevice, SpaceMouse

    if spec == "keyboard":
        # MuJoCo's viewer hands over key presses only (no release) and keeps its own
        # shortcuts on the letters: held keys and a held deadman need the browser console
        raise InvalidInputError(
            "--device keyboard: the keyboard drives the arm in the browser console, where keys "
            "work while held: cjik console TASK (the viewer is a developer's window)"
        )
    if spec == "mouse":
        if headless:
            raise InvalidInputError(f"--device {spec} needs the viewer (drop --headless)")
        return MouseDevice()
    if spec == "spacemouse":
        return SpaceMouse()
    path = Path(spec)
    if not path.is_file():
        raise InvalidInputError(f"--device: {spec!r} is neither {' nor '.join(DEVICES)} nor a file")
    return FileDevice(path)
