"""Task files: one TOML file describes a closed-loop experiment (format in the README).

:func:`load_task` reads and validates every entry and raises :class:`cjik.TaskFileError`
with a one-line message ``<file>: <key>: <problem>`` for a missing file, a file that is
not TOML, an unknown key (``unknown key 'amplitdue' — did you mean 'amplitude'?``, reported
before a missing key), a wrong type or a bad value. The reader knows nothing of the
simulator: :func:`cjik.experiments.build.build_loop` turns a :class:`Task` into a ready
:class:`cjik.sim.loop.ClosedLoop` (robot, constraint, scene, solver, pose law, and the
faults and supervisor of the ``[faults]`` and ``[supervisor]`` tables).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from cjik.constraints.insertion import parse_axes
from cjik.control.trajectories import TRAJECTORIES, Trajectory
from cjik.exceptions import CjikError, SolverNotFound, TaskFileError, did_you_mean
from cjik.model.robot import data_dir
from cjik.safety.supervisor import SupervisorOptions
from cjik.sim.faults import Faults, Stall
from cjik.sim.options import SimOptions
from cjik.sim.scene import ConveyorSpec
from cjik.solvers import available_solvers, solver_options, unknown_option

#: keys of [solver.secondary] (each a gain >= 0 [1/s]; 0 or absent: off)
SECONDARY_OBJECTIVES = ("joint_limits", "posture", "manipulability")

_NUMBER = (int, float)
INSERTION_KINDS = ("point", "opening")
_VECTOR = "list of numbers"

#: the tables and keys of a task file's top level
TOP_KEYS = (
    "name", "description", "robot", "insertion", "trajectory", "solver", "gains", "control",
    "sim", "limits", "faults", "supervisor", "scene",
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


@dataclass(frozen=True)
class Task:
    """A validated task file.

    Attributes:
        path: the file; name: its name (default: the file's stem); description: free text.
        robot: a shipped robot name or an MJCF path; start: keyframe name or joint values.
        kind: "point" (:class:`cjik.InsertionConstraint`, the paper's material point F_r)
            or "opening" (:class:`cjik.OpeningConstraint`, the link's point closest to
            the opening's centre: a sliding F_r).
        body, point, axes: the inserted link, F_r in its frame at t = 0 (it places the
            opening), the constrained axes (as written: a string, or a tuple of names;
            :func:`cjik.constraints.insertion.parse_axes` reads both).
        trajectory: a trajectory record (:mod:`cjik.control.trajectories`).
        solver: default solver name; drift_gain: k [1/s] for every solver;
        solver_options: extra keyword options per solver name.
        secondary: secondary objectives for the redundancy, (name, gain) pairs:
            "joint_limits", "posture" (towards the start posture), "manipulability".
        kp, ko: pose-law gains [1/s] (eq. 21-22).
        rate: control rate [Hz]; duration: run length [s].
        sim: :class:`cjik.sim.options.SimOptions`;
        conveyor: :class:`cjik.sim.scene.ConveyorSpec`.
        faults: :class:`cjik.sim.faults.Faults` (``[faults]``: none by default).
        supervisor: :class:`cjik.safety.supervisor.SupervisorOptions` (``[supervisor]``), or
            None: no supervisor.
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
    trajectory: Trajectory
    solver: str
    drift_gain: float
    solver_options: dict[str, dict[str, Any]]
    kp: float | tuple[float, ...]
    ko: float | tuple[float, ...]
    rate: float
    duration: float
    sim: SimOptions
    conveyor: ConveyorSpec = field(default_factory=ConveyorSpec)
    faults: Faults = field(default_factory=Faults)
    supervisor: SupervisorOptions | None = None

    secondary: tuple[tuple[str, float], ...] = ()  # [solver.secondary]: (objective, gain)

    def options_for(self, solver: str) -> dict[str, Any]:
        """Keyword options of ``solver``: drift_gain plus its [solver.options.<name>] table."""
        return {"drift_gain": self.drift_gain, **self.solver_options.get(solver, {})}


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


def load_task(name_or_path: str | Path) -> Task:
    """Read and validate a task file (a path, or the name of a shipped task)."""
    path = resolve_task(name_or_path)
    doc = read_toml(path)
    top = _Reader(path, doc, "", TOP_KEYS)
    name = top.get("name", "string", path.stem)
    description = top.get("description", "string", "")

    r = top.sub("robot")
    robot = r.get("name", "string", "rosi_gen3")
    if robot.endswith(".xml"):
        robot = str((path.parent / robot).resolve())
    start = r.get("start", "string_or_vector", "home")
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

    trajectory = _trajectory(top.sub("trajectory", required=True, keys=_TRAJECTORY_KEYS))

    s = top.sub("solver")
    solver = s.get("name", "string", "cj")
    _check_solver(s, "name", solver)
    drift_gain = s.positive("drift_gain", 10.0, allow_zero=True)
    opts = s.sub("options")
    solver_options: dict[str, dict[str, Any]] = {}
    for sname in list(opts.table):
        sub = opts.get(sname, "table")
        _check_solver(opts, sname, sname)
        solver_options[sname] = _solver_options(path, opts.key(sname), sname, sub)
    opts.done()
    sec = s.sub("secondary")
    secondary = tuple(
        (name, sec.positive(name, 0.0, allow_zero=True)) for name in SECONDARY_OBJECTIVES
    )  # an absent objective: gain 0, off
    sec.done()
    s.done()

    g = top.sub("gains")
    kp = _gain(g, "kp")
    ko = _gain(g, "ko")
    g.done()

    c = top.sub("control")
    rate = c.positive("rate", 40.0)
    duration = c.duration("duration", 40.0)
    c.done()

    sim_reader = top.sub("sim")
    lim = top.sub("limits")
    sim_kwargs = dict(
        mode=sim_reader.get("mode", "string", "physics"),
        **read_sim_faults(sim_reader),
        seed=_seed(sim_reader),
        saturate=lim.get("saturate", "bool", True),
    )
    sim_reader.done()
    lim.done()
    sim = _construct(path, "sim", SimOptions, sim_kwargs)
    faults = read_faults(top.sub("faults"), seed=sim.seed)
    supervisor = None
    if "supervisor" in doc:
        supervisor = _supervisor(top)
    else:
        top.seen.add("supervisor")

    sc = top.sub("scene")
    conveyor_kwargs = {}
    for f in dataclasses.fields(ConveyorSpec):
        value_kind = "int" if f.type in (int, "int") else "number"
        if f.name in sc.table:
            conveyor_kwargs[f.name] = sc.get(f.name, value_kind)
            largest = _CONVEYOR_MAX.get(f.name)
            if largest is not None and conveyor_kwargs[f.name] > largest:
                raise sc.fail(f.name, f"must be <= {largest}, got {conveyor_kwargs[f.name]!r}")
        else:
            sc.seen.add(f.name)
    sc.done()
    conveyor = _construct(path, "scene", ConveyorSpec, conveyor_kwargs)
    top.done()

    return Task(
        path=path,
        name=name,
        description=description,
        robot=robot,
        start=start if isinstance(start, str) else tuple(start),
        kind=kind,
        body=body,
        point=point,
        axes=axes_value if isinstance(axes_value, str) else tuple(axes_value),
        trajectory=trajectory,
        solver=solver,
        drift_gain=drift_gain,
        solver_options=solver_options,
        secondary=tuple((n, g) for n, g in secondary if g > 0.0),
        kp=kp,
        ko=ko,
        rate=rate,
        duration=duration,
        sim=sim,
        conveyor=conveyor,
        faults=faults,
        supervisor=supervisor,
    )


def _seed(reader: _Reader) -> int:
    seed = reader.get("seed", "int", 0)
    if not 0 <= seed < 2**63:
        raise reader.fail("seed", f"must be an integer in [0, 2^63), got {seed!r}")
    return seed


#: Upper bounds of the structure's counts: beyond them MuJoCo would build millions of geoms.
_CONVEYOR_MAX = {"hole_sides": 360, "rollers": 100}


def _check_solver(reader: _Reader, key: str, name: str) -> None:
    if name not in available_solvers():
        raise reader.fail(key, str(SolverNotFound("solver", name, available_solvers())))


def _option_value_ok(value: object) -> bool:
    return not isinstance(value, (dict, list)) or _is_vector(value)


def _solver_options(path: Path, key: str, solver: str, table: dict[str, Any]) -> dict[str, Any]:
    """A ``[solver.options.<solver>]`` table: option names the solver takes
    (:func:`cjik.solvers.solver_options`), each a number, string, boolean, list of numbers,
    or a table of those (passed as a dict: the QP's ``settings``)."""
    valid = solver_options(solver)
    scalar = f"a number, string, boolean or a {_VECTOR}"
    for option, value in table.items():
        if valid is not None and option not in valid:
            raise TaskFileError(f"{path}: {key}.{option}: {unknown_option(option, valid)}")
        if isinstance(value, dict):
            for name, item in value.items():
                if not _option_value_ok(item):
                    raise TaskFileError(f"{path}: {key}.{option}.{name}: must be {scalar}")
        elif not _option_value_ok(value):
            raise TaskFileError(f"{path}: {key}.{option}: must be {scalar}, or a table of those")
    return dict(table)


def _gain(reader: _Reader, name: str) -> float | tuple[float, ...]:
    value = reader.get(name, "number_or_vector", 2.0)
    values = value if isinstance(value, list) else [value]
    if isinstance(value, list) and len(value) != 3:
        raise reader.fail(name, f"must be a number or a list of 3 numbers, got {value!r}")
    if any(v < 0 for v in values):
        raise reader.fail(name, f"must be >= 0, got {value!r}")
    return tuple(value) if isinstance(value, list) else value


def _init_fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.init]


#: every key of a [trajectory] table, of any type (the misspelt ones before a missing one)
_TRAJECTORY_KEYS = frozenset(
    ["type", *(f.name for cls in TRAJECTORIES.values() for f in _init_fields(cls))]
)


def _trajectory(reader: _Reader) -> Trajectory:
    kind = reader.get("type", "string")
    if kind not in TRAJECTORIES:
        raise reader.fail(
            "type",
            f"unknown trajectory type {kind!r}; valid: {', '.join(TRAJECTORIES)}"
            f"{did_you_mean(kind, TRAJECTORIES)}",
        )
    cls = TRAJECTORIES[kind]
    reader.keys = {"type", *(f.name for f in _init_fields(cls))}
    kwargs: dict[str, Any] = {}
    for f in _init_fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        annotation = str(f.type)
        kind_of = (
            "string" if annotation == "str" else "vector3" if "tuple" in annotation else "number"
        )
        if f.name in reader.table or required:
            value = reader.get(f.name, kind_of)
            if kind_of == "vector3":
                value = tuple(value)
            if f.name == "file":
                value = str((reader.path.parent / value).resolve())
            kwargs[f.name] = value
        else:
            reader.seen.add(f.name)
    reader.done()
    return _construct(reader.path, "trajectory", cls, kwargs)


def _one_line(exc: Exception) -> str:
    """The message of ``exc`` on one line (MuJoCo's compiler errors span several)."""
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def _construct(path: Path, key: str, cls: type, kwargs: dict[str, Any]) -> Any:
    try:
        return cls(**kwargs)
    except CjikError as exc:
        raise TaskFileError(f"{path}: {key}: {_one_line(exc)}") from None


# -- faults and the supervisor ------------------------------------------------------------
def read_sim_faults(reader: _Reader) -> dict[str, Any]:
    """The fault keys of ``[sim]`` (noise, delay, lag) as SimOptions keyword arguments.

    noise: σ [rad, m] (number or per joint), delay: whole control periods (int),
    lag: τ [s] (number or per joint). Absent keys are absent from the result.
    """
    out: dict[str, Any] = {}
    for name in ("noise", "lag"):
        if name in reader.table:
            value = reader.get(name, "number_or_vector")
            values = value if isinstance(value, list) else [value]
            if any(v < 0 for v in values):
                raise reader.fail(name, f"must be >= 0, got {value!r}")
            out[name] = tuple(value) if isinstance(value, list) else value
        else:
            reader.seen.add(name)
    if "delay" in reader.table:
        delay = reader.get("delay", "int")
        if delay < 0:
            raise reader.fail("delay", f"must be >= 0 (control periods), got {delay!r}")
        out["delay"] = delay
    else:
        reader.seen.add("delay")
    return out


#: Keys of ``[faults]``: (value kind, default); ``stall`` is a sub-table.
_FAULT_KEYS: dict[str, tuple[str, Any]] = {
    "drop": ("number", 0.0),
    "slip": ("number", 0.0),
    "slip_observed": ("bool", False),
    "link_scale": ("number", 1.0),
    "flipper_scale": ("number", 1.0),
    "opening_error": ("vector3", [0.0, 0.0, 0.0]),
    "opening_frame": ("string", "world"),
    "rate": ("number", None),
}


def read_faults(reader: _Reader, seed: int = 0, done: bool = True) -> Faults:
    """A ``[faults]`` table (keys: :data:`_FAULT_KEYS` and ``[faults.stall]``) as Faults.

    ``done=False`` leaves unknown keys to the caller (a table that also holds others).
    """
    kwargs: dict[str, Any] = {"seed": seed}
    for name, (kind, default) in _FAULT_KEYS.items():
        value = reader.get(name, kind, default)
        if kind == "number" and value is not None and value < 0:
            raise reader.fail(name, f"must be >= 0, got {value!r}")
        kwargs[name] = tuple(value) if isinstance(value, list) else value
    if "stall" in reader.table:
        st = reader.sub("stall", keys=("joint", "time", "fraction"))
        stall_kwargs = dict(
            joint=st.get("joint", "string"),
            time=st.positive("time", 0.0, allow_zero=True),
            fraction=st.positive("fraction", 0.0, allow_zero=True),
        )
        st.done()
        kwargs["stall"] = _construct(reader.path, st.prefix, Stall, stall_kwargs)
    else:
        reader.seen.add("stall")
    if done:
        reader.done()
    return _construct(reader.path, reader.prefix, Faults, kwargs)


def _supervisor(top: _Reader) -> SupervisorOptions | None:
    """``[supervisor]``: enabled (default true), stop_distance, warn_distance [m],
    stop_time [s], stop_on (statuses); None when enabled = false."""
    r = top.sub("supervisor")
    enabled = r.get("enabled", "bool", True)
    defaults = SupervisorOptions()
    kwargs: dict[str, Any] = dict(
        stop_distance=r.positive("stop_distance", defaults.stop_distance),
        warn_distance=r.positive("warn_distance", defaults.warn_distance),
        stop_time=r.positive("stop_time", defaults.stop_time, allow_zero=True),
        stop_on=tuple(r.get("stop_on", "string_list", list(defaults.stop_on))),
    )
    r.done()
    options = _construct(r.path, "supervisor", SupervisorOptions, kwargs)
    return options if enabled else None
