"""Teleoperation runs on a task's scene, their recordings and deterministic replays.

:func:`teleop_loop` builds a :class:`cjik.sim.teleop.TeleopLoop` from a task file (its robot,
constraint, scene, start posture, simulation options) and a device. A
:class:`Recording` holds everything needed to reproduce a run: the task, the solver and
its options, the frame, the controller's options, the start posture, the duration, and
every device reading with the control time it was delivered at. :func:`replay` runs it
again headless: with the same solver its metrics equal the live run's (the simulation
is deterministic), with another solver it is the side-by-side comparison an incident
review asks for.

A recording names its task portably: a shipped task by its name (``"paper_sine_x"``), a
task file by its path relative to the recording's own directory, so the recording and the
task copied together (or a clone of the repository elsewhere) replay; recordings of
version 1 (absolute paths, or paths relative to the working directory then) still load
when that file exists.

:func:`operator_checks` are a teleoperation run's checks (the operator's bar, not the
paper's tracking figures) and :func:`teleop_summary` what slowed or stopped the arm.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cjik.exceptions import InvalidInputError
from cjik.experiments.build import build_loop
from cjik.experiments.jsonio import json_ready
from cjik.experiments.metrics import OUR_BAR
from cjik.experiments.taskfile import Task, load_task
from cjik.model.robot import data_dir
from cjik.safety.supervisor import SupervisorOptions
from cjik.sensing.detector import Thresholds
from cjik.sim.teleop import TeleopLoop, row_reading
from cjik.teleop.controller import FRAMES, Teleop, TeleopOptions
from cjik.teleop.devices import Device, DeviceReading

if TYPE_CHECKING:
    from cjik.experiments.metrics import Series
    from cjik.sim.log import RunLog

FORMAT = "cjik teleop recording"
#: 2: the task by its shipped name or relative to the recording's directory (1: as given)
VERSION = 2
READABLE_VERSIONS = (1, 2)


def teleop_loop(
    task: Task,
    device: Device,
    *,
    solver: str | None = None,
    frame: str = "world",
    duration: float | None = None,
    mode: str | None = None,
    options: TeleopOptions | None = None,
    sensing: bool | None = None,
    thresholds: Thresholds | None = None,
) -> TeleopLoop:
    """The task's scene under teleoperation by ``device`` (solver default: the task's;
    ``options``: the controller's, default :class:`TeleopOptions`). A task with a
    ``[clearance]`` table (or ``[supervisor] min_clearance``) gives the controller its
    true-clearance model: Teleop's clearance slow-down then runs.

    Contact sensing (``sensing``: on or off, None: as ``[sensing] enabled`` says) gives the
    controller the task's :class:`cjik.sensing.ContactSensing` and
    :class:`cjik.sensing.ContactReaction` (:func:`cjik.experiments.build.build_loop`: on the
    controller's clearance model) and the loop the scene's torque sensors; ``thresholds``
    default: the file ``[sensing] thresholds`` names, else a calibration run
    (:func:`cjik.experiments.build.calibrate_task`)."""
    if frame not in FRAMES:
        raise InvalidInputError(f"unknown frame {frame!r}; valid: {', '.join(FRAMES)}")
    base = build_loop(
        task, solver, duration=duration, mode=mode, sensing=sensing, thresholds=thresholds
    )
    asked = task.clearance_bodies is not None or (
        task.supervisor is not None and task.supervisor.min_clearance is not None
    )  # (the loop builds the model for its log whenever it can)
    teleop = Teleop(
        base.robot,
        base.constraint,
        base.solver,
        period=base.period,
        options=options,
        clearance=base.clearance if asked else None,
        sensing=base.sensing,
        reaction=base.reaction,
    )
    return TeleopLoop(
        base.robot,
        base.scene,
        teleop,
        device,
        frame=frame,
        rate=1.0 / base.period,
        duration=base.duration,
        options=base.options,
        disturbances=base.disturbances[len(base.options.disturbances(base.robot)) :],
        q0=base.q0,
        task=task.name,
        faults=base.faults,
        sensors=base.sensors,
    )


@dataclass
class Recording:
    """A teleoperation run's inputs (module docstring).

    Attributes:
        task: a shipped task's name, or the task file's absolute path (a file is written
        relative to the recording's directory, and read back absolute); solver,
        solver_options: what ran; frame: the readings' frame; duration [s]; mode; options:
        the controller's options (as a dict); q0: the start posture; readings: (control
        time, stamp, vx, vy, vz, wx, wy, wz, deadman) rows.
    """

    task: str
    solver: str
    frame: str
    duration: float
    mode: str
    q0: list[float]
    options: dict[str, Any] = field(default_factory=dict)
    solver_options: dict[str, Any] = field(default_factory=dict)
    readings: list[list[float]] = field(default_factory=list)

    @classmethod
    def of(cls, loop: TeleopLoop, task: Task) -> Recording:
        """The recording of a loop that has run."""
        tel = loop.teleop
        return cls(
            task=task_reference(task.path),
            solver=loop.solver.name,
            frame=loop.frame,
            duration=loop.duration,
            mode=loop.options.mode,
            q0=[float(x) for x in loop.q0],
            options=_options_dict(tel.options),
            solver_options=task.options_for(loop.solver.name),
            readings=[list(row) for row in loop.readings],
        )

    def save(self, path: str | Path) -> Path:
        """Write the recording as strict JSON (no NaN), its task relative to ``path``'s
        directory (a shipped task by name)."""
        path = Path(path)
        doc = {"format": FORMAT, "version": VERSION, **dataclasses.asdict(self)}
        doc["task"] = _relative_task(self.task, path)
        try:
            text = json.dumps(json_ready(doc), indent=1, allow_nan=False)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text + "\n")
        except OSError as exc:
            raise InvalidInputError(f"cannot write the recording {path}: {exc.strerror}") from exc
        return path

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"{path}: not a cjik teleop recording ({exc})") from exc
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise InvalidInputError(f"{path}: not a cjik teleop recording")
        version = doc.get("version")
        if version not in READABLE_VERSIONS:
            raise InvalidInputError(
                f"{path}: recording version {version!r}, expected one of "
                f"{', '.join(map(str, READABLE_VERSIONS))}"
            )
        names = {f.name for f in dataclasses.fields(cls)}
        try:
            recording = cls(**{k: v for k, v in doc.items() if k in names})
            rows = [np.asarray(r, dtype=float) for r in recording.readings]
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{path}: malformed recording ({exc})") from exc
        if any(r.shape not in ((9,), (16,)) or not np.all(np.isfinite(r)) for r in rows):
            raise InvalidInputError(f"{path}: malformed readings (9 or 16 finite numbers each)")
        if not isinstance(recording.task, str) or not recording.task:
            raise InvalidInputError(f"{path}: malformed recording (no task)")
        recording.task = _recorded_task(recording.task, path, int(version))
        return recording


class ReplayDevice:
    """A recording's readings, each delivered at the control time it was read at."""

    def __init__(self, readings: list[list[float]]) -> None:
        self.rows = [np.asarray(r, dtype=float) for r in readings]
        self._next = 0

    def reset(self) -> None:
        self._next = 0

    def read(self, now: float) -> DeviceReading | None:
        k = self._next
        if k >= len(self.rows) or self.rows[k][0] > now + 1e-9:
            return None
        self._next = k + 1
        return row_reading(self.rows[k])


def replay(recording: Recording, solver: str | None = None) -> TeleopLoop:
    """The loop that replays ``recording`` (headless, deterministic); ``solver`` overrides
    the recorded one (for a side-by-side comparison)."""
    task = load_task(recording.task)
    loop = teleop_loop(
        task,
        ReplayDevice(recording.readings),
        solver=solver or recording.solver,
        frame=recording.frame,
        duration=recording.duration,
        mode=recording.mode,
        options=_options_from(recording.options),
    )
    loop.q0 = loop.robot.check_q(recording.q0, "q0")
    return loop


class StreamDevice(ReplayDevice):
    """Rows (control time, stamp, vx, vy, vz, wx, wy, wz, deadman), each due when the clock
    passes its time; a read gives the latest row due and not delivered yet (the earlier
    ones are superseded, as a bridge's cycle takes the latest twist)."""

    def read(self, now: float) -> DeviceReading | None:
        k = self._next
        while k < len(self.rows) and self.rows[k][0] <= now + 1e-6:  # (ns-rounded times)
            k += 1
        if k == self._next:
            return None
        self._next = k
        return row_reading(self.rows[k - 1])


def _twist_frame(frame_id: str, ee_site: str) -> str | None:
    """The Teleop frame of a TwistStamped's ``frame_id``, as the bridge reads it (None:
    unknown)."""
    if frame_id in ("", "world", "universe", "base_link"):
        return "world"
    if frame_id in ("tool", ee_site):
        return "tool"
    return "insertion" if frame_id == "insertion" else None


def replay_bag(path: str | Path, solver: str | None = None, task: str | None = None) -> TeleopLoop:
    """The loop that replays a ROS 2 bag's operator stream (``/cjik/twist``,
    ``/cjik/enable``; :func:`cjik.ros.bag.read_operator_stream`) on its task's scene,
    headless: each twist is delivered at its log time (the simulated time of a ``cjik
    teleop`` bag; for a bag on the wall clock, e.g. ``cjik bridge``'s, the time since the
    stream's first message), with the deadman the last enable before it; a release
    without a twist is a zero twist. The task, solver, mode and duration are the bag's
    (its ``cjik`` metadata; ``task``/``solver`` override them; a bag cjik did not write
    needs ``task``), the rate and the controller's options the task's; the duration of a
    wall-clock bag is its stream's span and 1 s more.
    The twists' ``frame_id`` must name one frame (world, tool or the end-effector frame,
    insertion)."""
    from cjik.ros.bag import read_operator_stream

    path = Path(path)
    stream = read_operator_stream(path)
    meta = stream.metadata
    topics = (meta.get("twist_topic", "/cjik/twist"), meta.get("enable_topic", "/cjik/enable"))
    if topics != ("/cjik/twist", "/cjik/enable"):  # a bridge configured with other topics
        stream = read_operator_stream(path, *topics)
    name = task or meta.get("task")
    if not name:
        raise InvalidInputError(
            f"{path}: the bag does not name its task (cjik did not write it): give --task"
        )
    loaded = load_task(name if task is not None else _recorded_task(name, path, 2))
    simulated = meta.get("clock") == "simulation"
    times = [t for t, *_ in stream.twists] + [t for t, _ in stream.enables]
    origin = 0 if simulated else min(times)
    events = sorted(
        [(t, 1, k) for k, (t, *_) in enumerate(stream.twists)]
        + [(t, 0, k) for k, (t, _) in enumerate(stream.enables)]
    )  # at one log time the enable first (the operator writes it before its twist)
    rows: list[list[float]] = []
    deadman = False
    frame_ids: set[str] = set()
    for t_ns, kind, k in events:
        t = (t_ns - origin) * 1e-9
        if kind == 0:
            released = deadman and not stream.enables[k][1]
            deadman = stream.enables[k][1]
            if released:
                rows.append([t, t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            continue
        _, frame_id, twist, stamp = stream.twists[k]
        frame_ids.add(frame_id)
        stamp = t if stamp == 0.0 else stamp - origin * 1e-9
        rows.append([t, min(stamp, t), *map(float, twist), float(deadman)])
    if simulated and "duration" in meta:
        duration = float(meta["duration"])
    else:
        duration = max(t for t, *_ in rows) + 1.0 if rows else 1.0
    loop = teleop_loop(
        loaded,
        StreamDevice(rows),
        solver=solver or meta.get("solver") or None,
        duration=duration,
        mode=meta.get("mode") or None,
    )
    frames = {_twist_frame(f, loop.robot.ee_site) for f in frame_ids}
    if None in frames or len(frames) > 1:
        raise InvalidInputError(
            f"{path}: the twists' frame_id must name one frame (world, tool, "
            f"{loop.robot.ee_site}, insertion), got {sorted(frame_ids)}"
        )
    loop.frame = frames.pop() if frames else "world"
    return loop


def _options_dict(options: TeleopOptions) -> dict[str, Any]:
    out = dataclasses.asdict(options)
    sup = options.supervisor
    out["supervisor"] = dataclasses.asdict(sup) if isinstance(sup, SupervisorOptions) else bool(sup)
    out["max_lead"], out["locks"] = list(options.max_lead), list(options.locks)
    return out


def _options_from(values: dict[str, Any]) -> TeleopOptions:
    values = dict(values)
    sup = values.get("supervisor", True)
    if isinstance(sup, dict):
        sup = dataclasses.replace(
            SupervisorOptions(),
            **{k: (tuple(v) if isinstance(v, list) else v) for k, v in sup.items()},
        )
    values["supervisor"] = sup
    for key in ("max_lead", "locks"):
        if key in values:
            values[key] = tuple(values[key])
    try:
        return TeleopOptions(**values)
    except TypeError as exc:
        raise InvalidInputError(f"malformed teleop options in the recording: {exc}") from exc


# -- the task, portably ------------------------------------------------------------------------
def task_reference(path: Path) -> str:
    """A shipped task's name when ``path`` is that shipped file, else its absolute path."""
    path = Path(path).resolve()
    shipped = data_dir("tasks") / f"{path.stem}.toml"
    if path.suffix == ".toml" and shipped.is_file() and shipped.resolve() == path:
        return path.stem
    return str(path)


def _is_name(task: str) -> bool:
    """A shipped task's name (no folder, no suffix), not a path."""
    return not any(c in task for c in "/\\") and not Path(task).suffix


def _relative_task(task: str, recording: Path) -> str:
    """What a recording at ``recording`` writes for ``task``: a name as it is, a path
    relative to the recording's directory (absolute where there is none: another drive)."""
    if _is_name(task):
        return task
    try:
        return Path(os.path.relpath(Path(task).resolve(), recording.parent.resolve())).as_posix()
    except ValueError:
        return str(Path(task).resolve())


def _recorded_task(task: str, recording: Path, version: int) -> str:
    """The task a recording at ``recording`` names: a shipped name as it is, else the
    file's absolute path (version 2: relative to the recording's directory; version 1: as
    it was given, relative to the working directory, else to the recording's)."""
    if _is_name(task) and (data_dir("tasks") / f"{task}.toml").is_file():
        return task
    given = Path(task)
    if given.is_absolute():
        candidates = [given]
    else:
        beside = recording.parent / given
        candidates = [beside] if version >= 2 else [given, beside]
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate.resolve())
    raise InvalidInputError(
        f"{recording}: its task {task!r} is not found (looked for "
        f"{', '.join(str(c) for c in candidates)}); copy the task file there, or record again"
    )


# -- the operator's checks and the summary of a run --------------------------------------------
def operator_checks(
    metrics: dict[str, Any], series: Series, flipper_limit_deg_s: float = 45.0
) -> dict[str, dict[str, Any]]:
    """The checks of a teleoperation run (``value``, ``bound``, ``ok``; ``detail`` where
    a number does not say it): what an operator's run must keep, whatever the operator
    commanded. Not the paper's tracking figures (position error ≤ 0.4 mm, ...): those are
    for the paper's sine experiment; here the reference is the operator's, and the
    slow-downs deliberately leave it behind at a bound.

    - ``axis_distance_mm``: the opening's largest distance from the link axis over the run
      (MuJoCo's true state) ≤ our bar, 0.1 mm;
    - ``contacts``: robot–structure contacts (samples + physics steps) = 0;
    - ``speed_limits_use``: the commanded θ̇ of every joint over its step bound (rated
      speed, range end; the flipper height's from 45 °/s of the flipper angle), max ≤ 1
      (up to 1e-9);
    - ``flipper_command_deg_s``: the flipper angle's speed the commanded ḣ asks for, the
      mean over a control period [°/s], max ≤ ``flipper_limit_deg_s`` (up to 1e-9);
    - ``supervisor_stop``: the supervisor did not stop the arm (value 1 when it did).

    What is not checked, and why: the flipper's *measured* speed (whole_run
    ``speed_limits.max_flipper_deg_s``, shown in the table). The solver keeps the command
    on the 45 °/s bound; the simulated position servo (τ = k_p (q_ref − q) + k_v (θ̇ − q̇))
    answers a command that rides the bound with a transient overshoot of a fraction of a
    percent, largest near α = 0 where a millimetre of height is most angle (45.21 °/s
    measured for 45 °/s commanded in the README's push). That is the drive's response to a
    command inside the limits — nothing the operator or the controller can change, and the
    real drive enforces its own limit — so it is reported, not failed.

    Args:
        metrics: :func:`cjik.experiments.metrics.compute`'s dict; series: its Series.
        flipper_limit_deg_s: the flipper's α̇_max [°/s].
    """

    def row(value: float, bound: float, rtol: float = 0.0) -> dict[str, Any]:
        ok = None if math.isnan(value) else bool(value <= bound * (1.0 + rtol))
        return {"value": value, "bound": bound, "ok": ok}

    whole = metrics["whole_run"]
    flipper = np.abs(np.asarray(series.flipper_command_deg_s, dtype=float))
    flipper_max = float(np.nanmax(flipper)) if np.any(np.isfinite(flipper)) else math.nan
    sup = metrics.get("supervisor") or {}
    stopped = bool(sup.get("stopped"))
    stop = row(float(stopped), 0.0)
    if stopped:
        stop["detail"] = f"{sup.get('stop_rule')} at {float(sup.get('stop_time_s', math.nan)):g} s"
    return {
        "axis_distance_mm": row(whole["axis_distance_mm"]["max"], OUR_BAR["axis_distance_mm"]),
        "contacts": row(
            whole["contacts"]["samples_with_contact"]
            + whole["contacts"]["physics_steps_with_contact"],
            OUR_BAR["contacts"],
        ),
        "speed_limits_use": row(whole["speed_limits"]["max_use"], 1.0, rtol=1e-9),
        "flipper_command_deg_s": row(flipper_max, flipper_limit_deg_s, rtol=1e-9),
        "supervisor_stop": stop,
    }


def teleop_summary(loop: TeleopLoop, log: RunLog) -> dict[str, Any]:
    """What a teleoperation run did (JSON-ready): ``readings`` and ``rejected_commands``;
    ``states`` (control steps per controller state) and ``skipped`` (the steps without a
    solve, by state); ``limits`` (:meth:`cjik.teleop.reasons.LimitHistory.summary`: what
    slowed or stopped the arm, from when, for how long, how close); ``active_at_end``
    (the labels of the limits still applying at the end); ``commanded_mm`` (the path the
    operator's twist asked for, ∫‖v‖ dt of the twist after deadband, scaling and
    smoothing, before the slow-downs [mm]) and ``moved_mm`` (the path the tool point
    travelled [mm], MuJoCo's q)."""
    states, counts = np.unique(np.asarray(log.controller_state, dtype=str), return_counts=True)
    skipped = np.asarray(log.status, dtype=str) == "skipped"
    idle_states, idle_counts = np.unique(
        np.asarray(log.controller_state, dtype=str)[skipped], return_counts=True
    )
    speed = np.linalg.norm(np.asarray(log.twist_des, dtype=float)[:, :3], axis=1)
    commanded = float(np.nansum(speed[:-1]) * loop.period) if len(speed) > 1 else 0.0
    tool = np.array([loop.robot.ee_pose(q).translation for q in log.q])
    moved = float(np.sum(np.linalg.norm(np.diff(tool, axis=0), axis=1))) if len(tool) > 1 else 0.0
    return json_ready(
        {
            "readings": len(loop.readings),
            "rejected_commands": list(loop.rejected),
            "states": {str(k): int(v) for k, v in zip(states, counts, strict=True)},
            "skipped": {str(k): int(v) for k, v in zip(idle_states, idle_counts, strict=True)},
            "limits": loop.history.summary(),
            "active_at_end": [e.first.label for e in loop.history.active()],
            "commanded_mm": 1e3 * commanded,
            "moved_mm": 1e3 * moved,
        }
    )
