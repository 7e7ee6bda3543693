"""Teleoperation runs on a task's scene, their recordings and deterministic replays.

:func:`teleop_loop` builds a :class:`cjik.sim.teleop.TeleopLoop` from a task file (its robot,
constraint, scene, start posture, simulation options) and a device. A
:class:`Recording` holds everything needed to reproduce a run: the task, the solver and
its options, the frame, the controller's options, the start posture, the duration, and
every device reading with the control time it was delivered at. :func:`replay` runs it
again headless: with the same solver its metrics equal the live run's (the simulation
is deterministic), with another solver it is the side-by-side comparison an incident
review asks for.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cjik.exceptions import InvalidInputError
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import Task, load_task
from cjik.safety.supervisor import SupervisorOptions
from cjik.sim.teleop import TeleopLoop, row_reading
from cjik.teleop.controller import FRAMES, Teleop, TeleopOptions
from cjik.teleop.devices import Device, DeviceReading

FORMAT = "cjik teleop recording"
VERSION = 1


def teleop_loop(
    task: Task,
    device: Device,
    *,
    solver: str | None = None,
    frame: str = "world",
    duration: float | None = None,
    mode: str | None = None,
    options: TeleopOptions | None = None,
) -> TeleopLoop:
    """The task's scene under teleoperation by ``device`` (solver default: the task's;
    ``options``: the controller's, default :class:`TeleopOptions`)."""
    if frame not in FRAMES:
        raise InvalidInputError(f"unknown frame {frame!r}; valid: {', '.join(FRAMES)}")
    base = build_loop(task, solver, duration=duration, mode=mode)
    teleop = Teleop(base.robot, base.constraint, base.solver, period=base.period, options=options)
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
    )


@dataclass
class Recording:
    """A teleoperation run's inputs (module docstring).

    Attributes:
        task: the task file's path; solver, solver_options: what ran; frame: the readings'
        frame; duration [s]; mode; options: the controller's options (as a dict); q0: the
        start posture; readings: (control time, stamp, vx, vy, vz, wx, wy, wz, deadman) rows.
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
            task=str(task.path),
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
        path = Path(path)
        doc = {"format": FORMAT, "version": VERSION, **dataclasses.asdict(self)}
        try:
            path.write_text(json.dumps(doc, indent=1) + "\n")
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
        if doc.get("version") != VERSION:
            raise InvalidInputError(
                f"{path}: recording version {doc.get('version')!r}, expected {VERSION}"
            )
        names = {f.name for f in dataclasses.fields(cls)}
        try:
            recording = cls(**{k: v for k, v in doc.items() if k in names})
            rows = [np.asarray(r, dtype=float) for r in recording.readings]
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{path}: malformed recording ({exc})") from exc
        if any(r.shape not in ((9,), (16,)) or not np.all(np.isfinite(r)) for r in rows):
            raise InvalidInputError(f"{path}: malformed readings (9 or 16 finite numbers each)")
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
