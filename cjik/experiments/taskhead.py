"""A task file's head — its name, description, robot and insertion — read and built
without the simulator.

The robot-side commands (``cjik bridge``, ``cjik operator``, ``cjik tasks``) need a task's
robot and insertion constraint only, and a robot computer installs neither MuJoCo nor
matplotlib: this module imports the core alone. :func:`load_task_head` checks the top
level's keys and the ``[robot]`` and ``[insertion]`` tables exactly as
:func:`cjik.experiments.taskfile.load_task` does (the same code); the other tables are
read by ``load_task``, which needs the ``[sim]`` extra. :func:`build_controller` gives the
robot, the start posture and the constraint a task's closed loop would control with (no
faults: those are the simulator's).

Also here, for both readers: the value checks (:class:`_Reader`), the shipped tasks and
how a name resolves to a file, and the rule of a run's duration.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import numpy as np

from cjik.constraints.insertion import InsertionConstraint, parse_axes
from cjik.constraints.opening import OpeningConstraint
from cjik.exceptions import CjikError, TaskFileError, UnknownNameError, did_you_mean
from cjik.model.limits import DEFAULT_PROFILE, check_profile
from cjik.model.robot import Robot, data_dir, load_robot

__all__ = [
    "INSERTION_KINDS",
    "TOP_KEYS",
    "TaskHead",
    "build_controller",
    "duration_problem",
    "load_task_head",
    "read_head",
    "read_toml",
    "resolve_task",
    "shipped_tasks",
    "start_posture",
]

_NUMBER = (int, float)
INSERTION_KINDS = ("point", "opening")
_VECTOR = "list of numbers"

#: the tables and keys of a task file's top level
TOP_KEYS = (
    "name", "description", "robot", "insertion", "trajectory", "solver", "gains", "control",
    "sim", "limits", "faults", "supervisor", "scene", "clearance", "sensors", "sensing",
)  # fmt: skip


def duration_problem(value: object) -> str | None:
    """What is wrong with a run's duration [s] (it must be > 0 and finite), or None: the
    one rule of a task file's ``control.duration`` and of the ``--duration`` flags."""
    shown = value
    if _is_number(value):
        try:
            shown = float(value)  # type: ignore[arg-type]  # the flag's form: 0 as 0.0
        except OverflowError:  # an integer beyond any float
            pass
        else:
            if math.isfinite(shown) and shown > 0:
                return None
    return f"must be > 0 and finite [s], got {shown!r}"


def _typename(value: object) -> str:
    return {
        bool: "boolean",
        int: "integer",
        float: "number",
        str: "string",
        list: "array",
        dict: "table",
    }.get(type(value), type(value).__name__)


class _Reader:
    """Checks one table of the file and reports problems as ``file: key: problem``.

    ``seen`` collects the keys read (the valid keys: :meth:`done` rejects the others);
    ``keys``, when a table with a required key gives them, are every key it may hold, so
    that a misspelt one is reported before the required key is (:meth:`check_misspelt`).
    """

    def __init__(
        self, path: Path, table: dict[str, Any], prefix: str, keys: Iterable[str] = ()
    ) -> None:
        self.path, self.table, self.prefix = path, table, prefix
        self.seen: set[str] = set()
        self.keys = set(keys)

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, problem: str) -> TaskFileError:
        return TaskFileError(f"{self.path}: {self.key(name)}: {problem}")

    def get(self, name: str, kind: str, default: Any = dataclasses.MISSING) -> Any:
        """The value of ``name`` checked against ``kind`` (a key of :data:`_KINDS`), or
        ``default`` when absent (no default: required). Numbers come back as floats."""
        self.seen.add(name)
        if name not in self.table:
            if default is dataclasses.MISSING:
                self.check_misspelt(name)
                raise self.fail(name, "missing (required)")
            return default
        value = self.table[name]
        accepts, want = _KINDS[kind]
        if not accepts(value):
            raise self.fail(name, f"must be {want}, got {_typename(value)} {value!r}")
        try:
            if _is_number(value) and kind != "int":
                value = float(value)
            elif isinstance(value, list) and kind not in _TEXT_KINDS:
                value = [float(x) for x in value]
        except OverflowError:  # an integer beyond any float
            raise self.fail(name, f"must be finite, got {value!r}") from None
        numbers = value if isinstance(value, list) else [value] if isinstance(value, float) else []
        if kind not in _TEXT_KINDS and not all(math.isfinite(x) for x in numbers):
            raise self.fail(name, f"must be finite, got {value!r}")
        return value

    def positive(
        self, name: str, default: Any = dataclasses.MISSING, allow_zero: bool = False
    ) -> Any:
        value = self.get(name, "number", default)
        if name in self.table and (value < 0 or (value == 0 and not allow_zero)):
            raise self.fail(name, f"must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
        return value

    def duration(self, name: str, default: float) -> float:
        """A run's duration [s]: > 0 and finite (:func:`duration_problem`)."""
        if name in self.table and _is_number(self.table[name]):
            problem = duration_problem(self.table[name])
            if problem is not None:
                raise self.fail(name, problem)
        return self.get(name, "number", default)

    def unknown_key(self, key: str, valid: Iterable[str]) -> TaskFileError:
        """``key: unknown key 'key' — did you mean 'x'?``, or, when no valid key is close,
        ``key: unknown key (valid keys here: ...)``."""
        valid = sorted(valid)
        hint = did_you_mean(key, valid)
        if hint:
            return self.fail(key, f"unknown key {key!r}{hint}")
        return self.fail(key, f"unknown key (valid keys here: {', '.join(valid)})")

    def check_misspelt(self, missing: str) -> None:
        """Before ``missing`` is reported missing: raise for a key of the table that is a
        misspelling of it or of another valid key (read so far, or in :attr:`keys`)."""
        valid = self.seen | self.keys | {missing}
        unknown = sorted(set(self.table) - valid)
        for key in sorted(unknown, key=lambda k: not did_you_mean(k, [missing])):
            if did_you_mean(key, valid):
                raise self.unknown_key(key, valid)

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.seen)
        if unknown:
            misspelt = [k for k in unknown if did_you_mean(k, self.seen)]
            raise self.unknown_key((misspelt or unknown)[0], self.seen)

    def sub(self, name: str, required: bool = False, keys: Iterable[str] = ()) -> _Reader:
        table = self.get(name, "table", dataclasses.MISSING if required else {})
        return _Reader(self.path, table, self.key(name), keys)


def _is_number(value: object) -> bool:
    return isinstance(value, _NUMBER) and not isinstance(value, bool)


def _is_vector(value: object) -> bool:
    return isinstance(value, list) and len(value) > 0 and all(_is_number(x) for x in value)


def _is_string_list(value: object) -> bool:
    return isinstance(value, list) and all(isinstance(x, str) for x in value)


#: The value kinds of a task file: (accepts, what the message says is wanted).
_KINDS = {
    "number": (_is_number, "a number"),
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "string": (lambda v: isinstance(v, str), "a string"),
    "table": (lambda v: isinstance(v, dict), "a table"),
    "vector3": (lambda v: _is_vector(v) and len(v) == 3, "a list of 3 numbers"),
    "number_or_vector": (lambda v: _is_number(v) or _is_vector(v), f"a number or a {_VECTOR}"),
    "string_or_vector": (lambda v: isinstance(v, str) or _is_vector(v), f"a string or a {_VECTOR}"),
    "string_list": (_is_string_list, "a list of strings"),
    "string_or_string_list": (
        lambda v: isinstance(v, str) or _is_string_list(v),
        "a string or a list of strings",
    ),
}
#: the kinds whose lists hold strings (not converted to floats)
_TEXT_KINDS = ("string_list", "string_or_string_list")


def shipped_tasks() -> list[str]:
    """Names of the task files shipped in ``tasks/``."""
    return sorted(p.stem for p in data_dir("tasks").glob("*.toml"))


def resolve_task(name_or_path: str | Path) -> Path:
    """The file of a task given by path, or by the name of a shipped task."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = data_dir("tasks") / f"{name_or_path}.toml"
    if not path.suffix and shipped.is_file():
        return shipped
    raise TaskFileError(
        f"{path}: task file not found (shipped tasks: {', '.join(shipped_tasks())})"
    )


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file's table, or a one-line TaskFileError (not TOML, not UTF-8, unreadable)."""
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise TaskFileError(f"{path}: not a valid TOML file: {exc}") from None
    except UnicodeDecodeError as exc:  # tomllib decodes the bytes itself
        raise TaskFileError(
            f"{path}: not a valid TOML file: not UTF-8 text ({exc.reason})"
        ) from None
    except OSError as exc:
        raise TaskFileError(f"{path}: cannot read: {exc.strerror}") from None


def _one_line(exc: Exception) -> str:
    """The message of ``exc`` on one line (MuJoCo's compiler errors span several)."""
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def _construct(path: Path, key: str, cls: type, kwargs: dict[str, Any]) -> Any:
    try:
        return cls(**kwargs)
    except CjikError as exc:
        raise TaskFileError(f"{path}: {key}: {_one_line(exc)}") from None


@dataclass(frozen=True)
class TaskHead:
    """The robot side of a task file (the fields of :class:`cjik.experiments.taskfile.Task`
    of the same names: path, name, description, robot, start, kind, body, point, axes,
    limits).

    ``limits`` is ``[robot] limits``, the robot's limit profile
    (:func:`cjik.model.limits.limit_profiles`), or None where the file gives none (then
    :attr:`limit_profile` is the default, ``"urdf"``; ``cjik bridge`` takes its controller's).
    """

    path: Path
    name: str
    description: str
    robot: str
    start: str | tuple[float, ...]
    kind: str
    body: str
    point: tuple[float, float, float]
    axes: str | tuple[str, ...]
    limits: str | None

    @property
    def limit_profile(self) -> str:
        """The limit profile the task's robot is loaded with (``limits``, else "urdf")."""
        return DEFAULT_PROFILE if self.limits is None else self.limits


def read_head(top: _Reader) -> dict[str, Any]:
    """Read ``name``, ``description``, ``[robot]`` and ``[insertion]`` from the top-level
    reader of a task file; returns :class:`TaskHead`'s fields (the keys read are marked
    seen, so ``top.done()`` checks the rest)."""
    path = top.path
    name = top.get("name", "string", path.stem)
    description = top.get("description", "string", "")

    r = top.sub("robot")
    robot = r.get("name", "string", "rosi_gen3")
    if robot.endswith(".xml"):
        robot = str((path.parent / robot).resolve())
    start = r.get("start", "string_or_vector", "home")
    limits = r.get("limits", "string", None)
    if limits is not None:
        try:
            check_profile(limits)
        except UnknownNameError as exc:
            raise r.fail("limits", f"{exc}{did_you_mean(limits, exc.valid)}") from None
    r.done()

    ins = top.sub("insertion")
    kind = ins.get("kind", "string", "point")
    if kind not in INSERTION_KINDS:
        raise ins.fail("kind", f"must be one of {', '.join(INSERTION_KINDS)}, got {kind!r}")
    body = ins.get("body", "string", "spherical_wrist_1_link")
    point = tuple(ins.get("point", "vector3", [0.0, 0.0, -0.05]))
    axes_value = ins.get("axes", "string_or_string_list", "xy")
    try:
        parse_axes(axes_value)
    except CjikError as exc:
        raise ins.fail("axes", str(exc)) from None
    ins.done()
    return dict(
        path=path,
        name=name,
        description=description,
        robot=robot,
        start=start if isinstance(start, str) else tuple(start),
        kind=kind,
        body=body,
        point=point,
        axes=axes_value if isinstance(axes_value, str) else tuple(axes_value),
        limits=limits,
    )


def load_task_head(name_or_path: str | Path) -> TaskHead:
    """Read a task file's head (a path, or the name of a shipped task): the top level's
    keys must be known and ``[robot]``, ``[insertion]`` valid; the other tables are not
    read (:func:`cjik.experiments.taskfile.load_task` reads them). Raises a one-line
    :class:`cjik.TaskFileError`."""
    path = resolve_task(name_or_path)
    doc = read_toml(path)
    top = _Reader(path, doc, "", TOP_KEYS)
    fields = read_head(top)
    top.seen.update(TOP_KEYS)  # the other tables are load_task's to check
    top.done()
    return TaskHead(**fields)


def start_posture(task: TaskHead | Any, robot: Robot) -> np.ndarray:
    """The start posture of a task (a :class:`TaskHead` or a ``Task``): its ``robot.start``
    keyframe, or its joint values, checked against ``robot``."""
    if isinstance(task.start, str):
        if task.start in robot.keyframes:
            return robot.check_q(robot.keyframes[task.start])
        keys = list(robot.keyframes)
        raise TaskFileError(
            f"{task.path}: robot.start: no keyframe {task.start!r} in {robot.mjcf_path.name} "
            f"(keyframes: {', '.join(keys) or 'none'})"
        )
    if len(task.start) != robot.nv:
        raise TaskFileError(
            f"{task.path}: robot.start: needs {robot.nv} joint values, got {len(task.start)}"
        )
    return robot.check_q(task.start)


def build_controller(
    task: TaskHead | Any, limits: str | None = None
) -> tuple[Robot, np.ndarray, InsertionConstraint]:
    """The robot, the start posture q0 and the insertion constraint of a task (a
    :class:`TaskHead` or a ``Task``), as :func:`cjik.experiments.build.build_loop` makes
    them without faults: ``"point"``: the material point F_r (:class:`cjik.InsertionConstraint`);
    ``"opening"``: :class:`cjik.OpeningConstraint` centred where F_r is at q0 (where the
    scene puts the opening). The constraint is not engaged. ``limits``: the robot's limit
    profile instead of the task's (:attr:`TaskHead.limit_profile`). Raises a one-line
    :class:`cjik.TaskFileError`."""
    try:
        robot = load_robot(task.robot, limits=task.limit_profile if limits is None else limits)
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: robot.name: {_one_line(exc)}") from exc
    q0 = start_posture(task, robot)
    try:
        axes = parse_axes(task.axes)
        constraint = InsertionConstraint(robot, task.body, task.point, axes)
        if task.kind == "opening":
            centre = np.array(constraint.pose(q0).translation)
            constraint = OpeningConstraint(
                robot,
                task.body,
                centre=centre,
                axes=axes,  # type: ignore[arg-type]  # OpeningConstraint checks set(axes)
            )
    except CjikError as exc:
        raise TaskFileError(f"{task.path}: insertion: {_one_line(exc)}") from exc
    return robot, q0, constraint
