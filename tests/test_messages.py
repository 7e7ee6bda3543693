"""The messages a new user meets, pinned: misspelt keys and options, flags named in their
errors, one rule for durations, the hint's punctuation, the forms of ``axes``, the exit
status of failed checks, the supervisor's line, ``cjik tasks``, and the mink setup."""

from __future__ import annotations

import json
import re
import textwrap

import pytest

import cjik
import cjik.solvers
from cjik.cli.format import failed_checks, supervisor_line
from cjik.cli.main import COMMANDS, main
from cjik.cli.run import CHECKS_FAILED
from cjik.constraints.insertion import parse_axes
from cjik.exceptions import UnknownNameError
from cjik.experiments.build import build_loop
from cjik.experiments.stress import load_grid
from cjik.experiments.taskfile import load_task, shipped_tasks

SINE = """
    [trajectory]
    type = "sine"
    amplitude = 0.01
    period = 4.0
"""


def _solvers() -> str:
    """The valid names as the messages list them (other tests may register more)."""
    return ", ".join(sorted(cjik.available_solvers()))


def _write(tmp_path, text: str, name: str = "task.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _load_error(path) -> str:
    with pytest.raises(cjik.TaskFileError) as info:
        load_task(path)
    return str(info.value)


def _cli(capsys, *args: str) -> tuple[int, str, str]:
    status = main(list(args))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


# -- 1. a misspelt key: "did you mean", before "missing" ----------------------------------
@pytest.mark.parametrize(
    "text, key, wanted",
    [
        (  # a required key misspelt: not "trajectory.amplitude: missing"
            "[trajectory]\ntype = 'sine'\namplitdue = 0.05\nperiod = 40.0\n",
            "trajectory.amplitdue",
            "unknown key 'amplitdue' — did you mean 'amplitude'?",
        ),
        (  # an optional one misspelt, reported before another key's "missing"
            "[trajectory]\ntype = 'sine'\nperiod = 4.0\nfram = 'world'\n",
            "trajectory.fram",
            "unknown key 'fram' — did you mean 'frame'?",
        ),
        (  # the required key of a trajectory type not yet read
            "[trajectory]\ntpye = 'sine'\namplitude = 0.01\nperiod = 4.0\n",
            "trajectory.tpye",
            "unknown key 'tpye' — did you mean 'type'?",
        ),
        (
            "[trajectroy]\ntype = 'sine'\n",
            "trajectroy",
            "unknown key 'trajectroy' — did you mean 'trajectory'?",
        ),
        (
            SINE + "[faults.stall]\njiont = 'joint_3'\n",
            "faults.stall.jiont",
            "unknown key 'jiont' — did you mean 'joint'?",
        ),
        (SINE + "[control]\nrte = 40\n", "control.rte", "unknown key 'rte' — did you mean 'rate'?"),
        (SINE + "[sim]\nnoize = 0.1\n", "sim.noize", "unknown key 'noize' — did you mean 'noise'?"),
        (
            SINE + "[solver.secondary]\njoint_limit = 1.0\n",
            "solver.secondary.joint_limit",
            "unknown key 'joint_limit' — did you mean 'joint_limits'?",
        ),
        (
            "[trajectory]\ntype = 'sien'\n",
            "trajectory.type",
            "unknown trajectory type 'sien'; valid: hold, sine, bump, circle, figure8, wobble, "
            "twist_stream — did you mean 'sine'?",
        ),
        (
            SINE + "colour = 'red'\n",
            "trajectory.colour",
            "unknown key (valid keys here: amplitude, ",
        ),
    ],
)
def test_misspelt_keys(tmp_path, text, key, wanted):
    path = _write(tmp_path, text)
    message = _load_error(path)
    assert message.startswith(f"{path}: {key}: {wanted}")
    if "did you mean" in wanted:
        assert message == f"{path}: {key}: {wanted}"  # the whole line


def test_misspelt_key_from_the_command_line(tmp_path, capsys):
    path = _write(tmp_path, "[trajectory]\ntype = 'sine'\namplitdue = 0.05\nperiod = 40.0\n")
    status, out, err = _cli(capsys, "run", str(path), "--out", str(tmp_path))
    assert status == 1 and out == ""
    assert err == (
        f"cjik: error: {path}: trajectory.amplitdue: unknown key 'amplitdue' — "
        "did you mean 'amplitude'?\n"
    )


def test_misspelt_key_in_a_stress_grid(tmp_path):
    """The stress grid's cases are read by the task-file reader: the same message."""
    path = _write(tmp_path, "[[case]]\nname = 'a'\ndorp = 0.1\n", "grid.toml")
    with pytest.raises(cjik.TaskFileError) as info:
        load_grid(path)
    assert str(info.value) == f"{path}: case[0].dorp: unknown key 'dorp' — did you mean 'drop'?"


# -- 2. solver options checked by name -----------------------------------------------------
def _valid(message: str) -> list[str]:
    return re.fullmatch(r".*\(valid: ([a-z_, ]+)\)", message).group(1).split(", ")


def test_make_solver_names_the_misspelt_option(robot):
    c = cjik.InsertionConstraint(robot)
    with pytest.raises(cjik.InvalidInputError) as info:
        cjik.make_solver("cj", robot, c, onlimit="report")
    message = str(info.value)
    assert re.fullmatch(
        r"solver 'cj': unknown option 'onlimit' — did you mean 'on_limit'\? \(valid: .+\)",
        message,
    )
    valid = _valid(message)
    assert valid == sorted(valid)
    # the class's own keywords and those of Solver.__init__, reached through **options
    assert {"on_limit", "max_damping", "drift_gain", "discrete", "task", "fast"} <= set(valid)
    settings = r"^solver 'qp': unknown option 'setings' — did you mean 'settings'\? \(valid: "
    with pytest.raises(cjik.InvalidInputError, match=settings):
        cjik.make_solver("qp", robot, c, setings={})
    with pytest.raises(cjik.InvalidInputError, match=r"^solver 'qp': unknown option 'bogus' \("):
        cjik.make_solver("qp", robot, c, bogus=1)
    assert cjik.solvers.solver_options("qp") == tuple(sorted(cjik.solvers.solver_options("qp")))


@pytest.fixture
def registered():
    """Register solvers for one test and remove them afterwards."""
    names: list[str] = []

    def register(name, factory):
        cjik.register_solver(name, factory)
        names.append(name)

    yield register
    for name in names:
        cjik.solvers._REGISTRY.pop(name, None)


def test_user_factories(robot, registered):
    """A subclass's keywords are read along its MRO; a factory taking **kwargs keeps the
    TypeError of the call."""

    class Mine(cjik.solvers.QPSolver):
        def __init__(self, robot, constraint, *, colour="red", **options):
            super().__init__(robot, constraint, **options)
            self.colour = colour

    def loose(robot, constraint, **options):
        return cjik.solvers.QPSolver(robot, constraint, **options)

    registered("test-mine", Mine)
    registered("test-loose", loose)
    assert {"colour", "backend", "drift_gain"} <= set(cjik.solvers.solver_options("test-mine"))
    assert cjik.solvers.solver_options("test-loose") is None
    c = cjik.InsertionConstraint(robot)
    colour = r"^solver 'test-mine': unknown option 'color' — did you mean 'colour'\? \(valid: "
    with pytest.raises(cjik.InvalidInputError, match=colour):
        cjik.make_solver("test-mine", robot, c, color="blue")
    assert cjik.make_solver("test-mine", robot, c, colour="blue").colour == "blue"
    with pytest.raises(cjik.InvalidInputError, match="^solver 'test-loose': .*'color'"):
        cjik.make_solver("test-loose", robot, c, color="blue")


def test_task_file_checks_option_names(tmp_path, capsys):
    path = _write(tmp_path, SINE + "[solver.options.cj]\nonlimit = 'scale'\n")
    message = _load_error(path)
    prefix = (
        f"{path}: solver.options.cj.onlimit: unknown option 'onlimit' — "
        "did you mean 'on_limit'? (valid: "
    )
    assert message.startswith(prefix) and _valid(message) == list(cjik.solvers.solver_options("cj"))
    status, out, err = _cli(capsys, "run", str(path), "--out", str(tmp_path))
    assert status == 1 and err == f"cjik: error: {message}\n"


# -- 3. a flag's error names the flag ------------------------------------------------------
def test_unknown_solver_flag(capsys, tmp_path):
    status, out, err = _cli(
        capsys, "run", "paper_sine_x", "--solver", "foo", "--out", str(tmp_path)
    )
    assert status == 1 and out == ""
    assert err == f"cjik: error: --solver: unknown solver 'foo'; valid names: {_solvers()}\n"
    assert {"cj", "cj-paper", "qp"} <= set(cjik.available_solvers())
    status, out, err = _cli(
        capsys, "compare", "paper_sine_x", "--solvers", "cj,foo", "--out", str(tmp_path)
    )
    assert status == 1 and out == ""
    assert err == f"cjik: error: --solvers: unknown solver 'foo'; valid names: {_solvers()}\n"
    assert not (tmp_path / "cj").exists()  # checked before anything runs


def test_unknown_solver_in_the_file_blames_the_file(tmp_path):
    path = _write(tmp_path, SINE + "[solver]\nname = 'foo'\n")
    assert _load_error(path) == (
        f"{path}: solver.name: unknown solver 'foo'; valid names: {_solvers()}"
    )


# -- 4. one rule for durations -------------------------------------------------------------
@pytest.mark.parametrize(
    "value, shown", [("0", "0.0"), ("-1", "-1.0"), ("inf", "inf"), ("nan", "nan")]
)
def test_duration_rule(tmp_path, capsys, value, shown):
    problem = f"must be > 0 and finite [s], got {shown}"
    status, out, err = _cli(
        capsys, "run", "along_axis", "--duration", value, "--out", str(tmp_path)
    )
    assert status == 1 and err == f"cjik: error: --duration: {problem}\n"
    status, out, err = _cli(
        capsys, "compare", "along_axis", "--duration", value, "--out", str(tmp_path)
    )
    assert status == 1 and err == f"cjik: error: --duration: {problem}\n"
    path = _write(tmp_path, SINE + f"[control]\nduration = {value}\n")
    assert _load_error(path) == f"{path}: control.duration: {problem}"


def test_duration_rule_in_build_loop():
    task = load_task("along_axis")
    with pytest.raises(cjik.InvalidInputError, match=r"^duration: must be > 0 and finite \[s\], "):
        build_loop(task, duration=0.0, mode="kinematic")


# -- 5. the hint's punctuation ---------------------------------------------------------------
def test_unknown_robot_message():
    with pytest.raises(cjik.UnknownNameError) as info:
        cjik.load_robot("foo")
    assert str(info.value) == (
        "unknown robot 'foo'; valid names: rosi_gen3, rosi_gen3_10dof; "
        "or give the path of an MJCF file"
    )
    with pytest.raises(cjik.ModelError, match=r"^MJCF file not found: nowhere\.xml$"):
        cjik.load_robot("nowhere.xml")


def test_hint_joins():
    assert str(UnknownNameError("thing", "x", ["b", "a"], hint="or make one")) == (
        "unknown thing 'x'; valid names: a, b; or make one"
    )
    assert str(UnknownNameError("thing", "x", ["a"], hint="Install more with pip.")) == (
        "unknown thing 'x'; valid names: a. Install more with pip."
    )


# -- 6. the forms of axes; the QP's settings from a file ------------------------------------
@pytest.mark.parametrize(
    "axes, names",
    [
        ("xy", ("x", "y")),
        ("xyrxry", ("x", "y", "rx", "ry")),
        ("x,y,rx,ry", ("x", "y", "rx", "ry")),
        ("x, y", ("x", "y")),
        ("x y", ("x", "y")),
        ("rz", ("rz",)),
        (["x", "y", "rx", "ry"], ("x", "y", "rx", "ry")),
        (("z",), ("z",)),
    ],
)
def test_axes_forms(axes, names):
    assert parse_axes(axes) == names


VALID_AXES = (
    'valid axes: x, y, z, rx, ry, rz (a list such as ["x", "y", "rx"], or a string: '
    '"x,y,rx", "x y rx" or "xyrx")'
)


@pytest.mark.parametrize(
    "axes, message",
    [
        ("xq", f"unknown constraint axis 'q' in 'xq'; {VALID_AXES}"),
        ("x,w", f"unknown constraint axis 'w' in 'x,w'; {VALID_AXES}"),
        (["x", "yy"], f"unknown constraint axis 'yy'; {VALID_AXES}"),
        ("", "the constraint needs at least one axis (H is empty)"),
        ("xyx", "repeated constraint axes in x, y, x"),
        (3, "axes must be a string or a sequence of axis names, got int"),
    ],
)
def test_axes_errors(axes, message):
    with pytest.raises(cjik.ConstraintDefinitionError) as info:
        parse_axes(axes)
    assert str(info.value) == message


@pytest.mark.parametrize("axes", ['["x", "y", "rx", "ry"]', '"x,y,rx,ry"', '"xyrxry"'])
def test_r4_constraint_from_a_task_file(tmp_path, axes):
    path = _write(
        tmp_path,
        SINE
        + f"[insertion]\naxes = {axes}\n"
        + "[solver.options.qp.settings]\nprimal_tol = 1e-11\n",
    )
    task = load_task(path)
    assert task.solver_options["qp"] == {"settings": {"primal_tol": 1e-11}}
    loop = build_loop(task, "qp", duration=0.1, mode="kinematic")
    assert loop.solver.constraint.r == 4 and loop.solver.constraint.axes == ("x", "y", "rx", "ry")
    assert loop.solver.settings["primal_tol"] == 1e-11


def test_bad_axes_in_a_task_file(tmp_path):
    path = _write(tmp_path, SINE + "[insertion]\naxes = ['x', 'q']\n")
    assert _load_error(path) == f"{path}: insertion.axes: unknown constraint axis 'q'; {VALID_AXES}"
    path = _write(tmp_path, SINE + "[insertion]\naxes = [1, 2]\n")
    assert _load_error(path) == (
        f"{path}: insertion.axes: must be a string or a list of strings, got array [1, 2]"
    )
    path = _write(tmp_path, SINE + "[solver.options.qp.settings.deep]\nx = 1\n")
    assert _load_error(path) == (
        f"{path}: solver.options.qp.settings.deep: must be a number, string, boolean or a "
        "list of numbers"
    )


# -- 7. failed checks: exit status 3 ---------------------------------------------------------
SLOW = SINE.replace("0.01", "0.05") + "[gains]\nkp = 0.1\nko = 0.1\n[control]\nduration = 2.5\n"


def test_failed_checks_exit_3(tmp_path, capsys):
    path = _write(tmp_path, SLOW + "[sim]\nmode = 'kinematic'\n")
    args = ["run", str(path), "--out", str(tmp_path / "a"), "--no-progress"]
    status, out, err = _cli(capsys, *args)
    assert status == CHECKS_FAILED == 3
    assert re.fullmatch(
        r"cjik: checks failed: position_error_mm [0-9.]+ > 0\.4(, \w+ [0-9.e+-]+ > [0-9.e+-]+)*\n",
        err,
    ), err
    assert "position_error_mm FAIL" in out
    status, out, err = _cli(capsys, *args, "--json")
    assert status == 3 and json.loads(out)["checks"]["position_error_mm"]["ok"] is False
    assert err.startswith("cjik: checks failed: position_error_mm ")
    status, out, err = _cli(capsys, *args, "--no-check")
    assert status == 0 and err == ""
    compare = ["compare", str(path), "--solvers", "cj,qp", "--out", str(tmp_path / "c")]
    status, out, err = _cli(capsys, *compare, "--no-progress")
    assert status == 3
    assert re.fullmatch(
        r"cjik: checks failed: cj: position_error_mm .+; qp: position_error_mm .+\n", err
    )


def test_failed_checks_line():
    def run(**oks):
        return {"checks": {k: {"value": v, "bound": 1.0, "ok": ok} for k, (v, ok) in oks.items()}}

    ok = run(a=(0.5, True), b=(float("nan"), None))
    bad = run(a=(2.0, False), b=(3.25, False), c=(0.1, True))
    assert failed_checks({"cj": ok}) is None  # n/a is not a failure
    assert failed_checks({"cj": bad}) == "checks failed: a 2 > 1, b 3.25 > 1"
    assert failed_checks({"cj": ok, "qp": bad, "x": bad}) == (
        "checks failed: qp: a 2 > 1, b 3.25 > 1; x: a 2 > 1, b 3.25 > 1"
    )


# -- 8. the supervisor's line ----------------------------------------------------------------
def test_supervisor_line_formats():
    def sup(**kw):
        return {"supervisor": {"enabled": True, "stopped": False, "warnings": 0, **kw}}

    assert supervisor_line({"supervisor": {"enabled": False}}) is None
    assert supervisor_line(sup(warnings=17)) == "supervisor: 17 warnings, no stop"
    assert supervisor_line(sup(warnings=1)) == "supervisor: 1 warning, no stop"
    assert (
        supervisor_line(
            sup(warnings=2, stopped=True, stop_rule="axis_distance", stop_time_s=12.325)
        )
        == "supervisor: 2 warnings, stop: axis_distance at 12.325 s"
    )


@pytest.mark.parametrize(
    "faults, line",
    [
        ("opening_error = [0.0004, 0.0, 0.0]", "supervisor: 1 warning, no stop"),
        (  # joint_2 stops at 0.5 s: the opening leaves the axis, the supervisor stops the arm
            "stall = { joint = 'joint_2', time = 0.5, fraction = 0.0 }",
            "supervisor: 0 warnings, stop: axis_distance at 0.525 s",
        ),
    ],
)
def test_supervised_run_prints_the_supervisor(tmp_path, capsys, faults, line):
    path = _write(
        tmp_path,
        SINE.replace("0.01", "0.05")
        + "[control]\nduration = 1.5\n[sim]\nmode = 'kinematic'\n"
        + f"[faults]\n{faults}\n"
        + "[supervisor]\nstop_distance = 0.0005\nwarn_distance = 0.0001\n",
    )
    status, out, err = _cli(capsys, "run", str(path), "--out", str(tmp_path), "--no-progress")
    assert line in out.splitlines()
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["supervisor"]["stopped"] == ("no stop" not in line)
    short = ["--duration", "0.5", "--mode", "kinematic", "--out", str(tmp_path), "--no-progress"]
    status, out, err = _cli(capsys, "run", "along_axis", *short)
    assert status == 0 and "supervisor:" not in out  # no supervisor: no line


# -- 9. cjik tasks ---------------------------------------------------------------------------
def test_tasks_command(capsys):
    assert "tasks" in [c.NAME for c in COMMANDS]
    status, out, err = _cli(capsys, "tasks")
    names = shipped_tasks()
    width = max(map(len, names))
    assert status == 0 and err == ""
    assert out.splitlines() == [f"{n:<{width}}  {load_task(n).description}".rstrip() for n in names]
    assert "paper_sine_x" in names and "faulty_sine_x" in names
    status, out, err = _cli(capsys, "tasks", "--json")
    rows = json.loads(out)
    assert status == 0 and [r["name"] for r in rows] == names
    assert rows[0] == {
        "name": names[0],
        "description": load_task(names[0]).description,
        "path": str(load_task(names[0]).path),
    }


# -- 10. the mink setup of cjik.integrations.mink's docstring runs ------------------------------
def test_mink_usage_runs():
    pytest.importorskip("mink")
    import numpy as np

    import cjik.integrations.mink as cm

    block = cm.__doc__.split("the opening held)::\n", 1)[1]
    lines = []
    for line in block.splitlines():
        if line and not line.startswith(" "):
            break
        lines.append(line)
    namespace: dict[str, object] = {}
    exec(compile(textwrap.dedent("\n".join(lines)), "mink usage", "exec"), namespace)
    robot, constraint = namespace["robot"], namespace["constraint"]
    q = namespace["configuration"].q
    moved = robot.ee_pose(q).translation - namespace["start"].translation
    assert abs(moved[0] - 0.01) < 1e-3 and np.all(np.abs(moved[1:]) < 1e-4)  # 1 cm along x
    assert np.max(np.abs(constraint.error(q))) < 1e-4  # the opening held (velocity level)


#: the README's mink snippet (section "Using it"), as it is to be pasted there
README_MINK = """
import mink, mujoco, cjik
from cjik.integrations.mink import InsertionTask, StepBoundsLimit, TwistTask

robot = cjik.load_robot("rosi_gen3")
model = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))  # the same MJCF, in MuJoCo
q = robot.q_home
configuration = mink.Configuration(model, q)
dt, k, damping = 1 / 40, 10.0, 1e-10                 # step [s], drift_gain k [1/s], λ
constraint = cjik.InsertionConstraint(robot)
insertion = InsertionTask(constraint, gain=k * dt)  # A Δq = −k dt c, i.e. A θ̇ = −k c
law, target = cjik.PoseLaw(kp=5.0, ko=5.0), robot.ee_pose(q)
twist = TwistTask(robot).set_twist(law(robot.ee_pose(q), target, [0.01, 0, 0]), dt)
qdot = mink.solve_ik(configuration, [twist, insertion], dt, "daqp", damping=damping,
                     limits=[StepBoundsLimit(robot)], constraints=[insertion],
                     primal_tol=1e-12)              # θ̇ of make_solver("qp", ..., discrete=False)
configuration.integrate_inplace(qdot, dt)           # the next step starts at configuration.q
"""


def test_readme_mink_snippet_runs():
    pytest.importorskip("mink")
    import numpy as np

    namespace: dict[str, object] = {}
    exec(compile(README_MINK, "README mink snippet", "exec"), namespace)
    robot, q, qdot = namespace["robot"], namespace["q"], namespace["qdot"]
    c = cjik.InsertionConstraint(robot)
    qp = cjik.make_solver("qp", robot, c, drift_gain=10.0, damping=1e-10, discrete=False)
    law, target = namespace["law"], namespace["target"]
    expected = qp.solve(q, law(robot.ee_pose(q), target, [0.01, 0, 0]), 1 / 40).qdot
    assert np.max(np.abs(qdot - expected)) <= 1e-9 * max(1.0, np.max(np.abs(expected)))
    assert not np.allclose(namespace["configuration"].q, q)
