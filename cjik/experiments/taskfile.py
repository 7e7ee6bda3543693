"""Task files: one TOML file describes a closed-loop experiment (format in the README).

:func:`load_task` reads and validates every entry and raises :class:`cjik.TaskFileError`
with a one-line message ``<file>: <key>: <problem>`` for a missing file, a file that is
not TOML, an unknown key (``unknown key 'amplitdue' — did you mean 'amplitude'?``, reported
before a missing key), a wrong type or a bad value. The reader builds nothing:
:func:`cjik.experiments.build.build_loop` turns a :class:`Task` into a ready
:class:`cjik.sim.loop.ClosedLoop` (robot, constraint, scene, solver, pose law, and the
faults and supervisor of the ``[faults]`` and ``[supervisor]`` tables). It needs the
``[sim]`` extra (the ``[sim]``, ``[faults]`` and ``[scene]`` tables are read into the
simulator's records); the head — name, description, ``[robot]``, ``[insertion]`` — is read
by :mod:`cjik.experiments.taskhead`, which needs only the core.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cjik.control.trajectories import TRAJECTORIES, Trajectory
from cjik.exceptions import SolverNotFound, TaskFileError, did_you_mean
from cjik.experiments.taskhead import (  # noqa: F401 (some re-exported for the loop builder)
    _VECTOR,
    TOP_KEYS,
    TaskHead,
    _construct,
    _is_vector,
    _one_line,
    _Reader,
    _typename,
    duration_problem,
    read_head,
    read_toml,
    resolve_task,
    shipped_tasks,
)
from cjik.safety.supervisor import SupervisorOptions
from cjik.sensing.contact import SensingOptions
from cjik.sensing.reaction import ReactionOptions
from cjik.sim.faults import Faults, Stall
from cjik.sim.options import SimOptions
from cjik.sim.scene import ConveyorSpec
from cjik.sim.torques import SensorOptions
from cjik.solvers import available_solvers, solver_options, unknown_option

#: keys of [solver.secondary] (each a gain >= 0 [1/s]; 0 or absent: off)
SECONDARY_OBJECTIVES = ("joint_limits", "posture", "manipulability")


@dataclass(frozen=True)
class Task(TaskHead):
    """A validated task file: its head (:class:`cjik.experiments.taskhead.TaskHead`: path,
    name, description, robot, start, kind, body, point, axes) and the simulator's tables.

    Attributes:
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
        clearance_bodies: the bodies of the controller's true-clearance model
            (``[clearance] bodies``; None: the inserted body, its parent and the bodies
            below it, :func:`cjik.constraints.clearance.default_bodies`). The hole and the
            plate come from ``[scene]`` (:attr:`cjik.ConveyorSpec.opening`), shared by the
            scene and the controller; the capsules' radii from the robot's MJCF geoms.
        sensors: the simulated joint torque sensors' errors (``[sensors]``).
        sensing, reaction: contact sensing and its reaction (``[sensing]``; off by
            default).
    """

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
    clearance_bodies: tuple[str, ...] | None = None
    sensors: SensorOptions = field(default_factory=SensorOptions)
    sensing: SensingOptions = field(default_factory=SensingOptions)
    reaction: ReactionOptions = field(default_factory=ReactionOptions)

    secondary: tuple[tuple[str, float], ...] = ()  # [solver.secondary]: (objective, gain)

    def options_for(self, solver: str) -> dict[str, Any]:
        """Keyword options of ``solver``: drift_gain plus its [solver.options.<name>] table."""
        return {"drift_gain": self.drift_gain, **self.solver_options.get(solver, {})}


def load_task(name_or_path: str | Path) -> Task:
    """Read and validate a task file (a path, or the name of a shipped task)."""
    path = resolve_task(name_or_path)
    doc = read_toml(path)
    top = _Reader(path, doc, "", TOP_KEYS)
    head = read_head(top)  # name, description, [robot], [insertion]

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
    clearance_bodies = _clearance(top)
    sensors = _sensors(top)
    sensing, reaction = _sensing(top)
    top.done()

    return Task(
        **head,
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
        clearance_bodies=clearance_bodies,
        sensors=sensors,
        sensing=sensing,
        reaction=reaction,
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
    stop_time [s], stop_on (statuses), min_clearance [m] (absent: the clearance rule is
    off); None when enabled = false."""
    r = top.sub("supervisor")
    enabled = r.get("enabled", "bool", True)
    defaults = SupervisorOptions()
    kwargs: dict[str, Any] = dict(
        stop_distance=r.positive("stop_distance", defaults.stop_distance),
        warn_distance=r.positive("warn_distance", defaults.warn_distance),
        stop_time=r.positive("stop_time", defaults.stop_time, allow_zero=True),
        stop_on=tuple(r.get("stop_on", "string_list", list(defaults.stop_on))),
        min_clearance=r.get("min_clearance", "number", defaults.min_clearance),
    )
    r.done()
    options = _construct(r.path, "supervisor", SupervisorOptions, kwargs)
    return options if enabled else None


def _clearance(top: _Reader) -> tuple[str, ...] | None:
    """``[clearance]``: ``bodies``, a non-empty list of distinct body names whose colliding
    MJCF geoms make the controller's true-clearance model (checked against the robot by the
    loop builder); None when absent (the default bodies)."""
    r = top.sub("clearance")
    if "bodies" not in r.table:
        r.seen.add("bodies")
        r.done()
        return None
    bodies = r.get("bodies", "string_list")
    if not bodies:
        raise r.fail("bodies", "must name at least one body")
    repeated = sorted({b for b in bodies if bodies.count(b) > 1})
    if repeated:
        raise r.fail("bodies", f"repeated body {repeated[0]!r}")
    r.done()
    return tuple(bodies)


def _per_joint(reader: _Reader, name: str, allow_negative: bool) -> float | tuple[float, ...]:
    """A number or a list of numbers (one per sensed joint) [N·m or N·m/s]."""
    value = reader.get(name, "number_or_vector", 0.0)
    values = value if isinstance(value, list) else [value]
    if not values:
        raise reader.fail(name, "must be a number or a non-empty list")
    if not allow_negative and any(x < 0 for x in values):
        raise reader.fail(name, f"must be >= 0, got {value!r}")
    return tuple(values) if isinstance(value, list) else float(value)


def _sensors(top: _Reader) -> SensorOptions:
    """``[sensors]``: the simulated joint torque sensors' torque_noise (σ, N·m),
    torque_offset (N·m), torque_drift (N·m/s) — each a number or one per arm joint — and
    seed."""
    r = top.sub("sensors")
    kwargs: dict[str, Any] = dict(
        torque_noise=_per_joint(r, "torque_noise", allow_negative=False),
        torque_offset=_per_joint(r, "torque_offset", allow_negative=True),
        torque_drift=_per_joint(r, "torque_drift", allow_negative=True),
        seed=_seed(r),
    )
    r.done()
    return _construct(r.path, "sensors", SensorOptions, kwargs)


def _sensing(top: _Reader) -> tuple[SensingOptions, ReactionOptions]:
    """``[sensing]``: enabled (default false), gain K_O [1/s], margin, release, floor
    [N·m], offset_time [s] (0: off), rule, estimate_gain K_E [1/s], thresholds (a file of ``cjik
    calibrate-contact``, relative to the task file), and the reaction: reaction ("stop",
    "reregister", "none"), backoff, max_backoff [m], speed [m/s], min_force [N], reflex
    [rad/(N·m·s)], reflex_speed [rad/s], probe (bool), probe_speed [m/s], max_shift [m]."""
    r = top.sub("sensing")
    s, a = SensingOptions(), ReactionOptions()
    thresholds = r.get("thresholds", "string", None)
    if thresholds is not None and not Path(thresholds).is_absolute():
        thresholds = str((r.path.parent / thresholds).resolve())
    offset_time = r.positive("offset_time", s.offset_time, allow_zero=True)
    sensing_kwargs: dict[str, Any] = dict(
        enabled=r.get("enabled", "bool", False),
        gain=r.positive("gain", s.gain),
        margin=r.positive("margin", s.margin),
        release=r.positive("release", s.release, allow_zero=True),
        floor=r.positive("floor", s.floor, allow_zero=True),
        offset_time=None if not offset_time else offset_time,
        rule=r.get("rule", "string", s.rule),
        estimate_gain=r.positive("estimate_gain", s.estimate_gain),
        thresholds=thresholds,
    )
    reaction_kwargs: dict[str, Any] = dict(
        mode=r.get("reaction", "string", a.mode),
        backoff=r.positive("backoff", a.backoff),
        max_backoff=r.positive("max_backoff", a.max_backoff),
        speed=r.positive("speed", a.speed),
        min_force=r.positive("min_force", a.min_force, allow_zero=True),
        reflex=r.positive("reflex", a.reflex, allow_zero=True),
        reflex_speed=r.positive("reflex_speed", a.reflex_speed),
        probe=r.get("probe", "bool", a.probe),
        probe_speed=r.positive("probe_speed", a.probe_speed),
        max_shift=r.positive("max_shift", a.max_shift),
    )
    r.done()
    return (
        _construct(r.path, "sensing", SensingOptions, sensing_kwargs),
        _construct(r.path, "sensing", ReactionOptions, reaction_kwargs),
    )
