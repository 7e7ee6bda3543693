"""A robot computer's install: the core and ``[ros]`` only (no MuJoCo, matplotlib, tqdm).

``cjik bridge``, ``cjik tasks`` and ``cjik operator`` run in a subprocess where those
packages cannot be imported (a meta-path finder in a ``sitecustomize`` on PYTHONPATH, as
tests/test_layout.py blocks the optional packages); the task file's head
(:mod:`cjik.experiments.taskhead`) is what they read, checked against the full reader and
the loop builder here. DDS on loopback (127.0.0.1, multicast off), on a random domain.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cjik.exceptions import TaskFileError
from cjik.experiments.taskhead import build_controller, load_task_head, shipped_tasks

BLOCKED = ("mujoco", "matplotlib", "tqdm")

#: a sitecustomize: importing a blocked package raises ImportError; every attempt is listed
#: on stderr at exit ("blocked imports: [...]"), so a caught ImportError is seen too
SITECUSTOMIZE = textwrap.dedent(
    """
    import atexit, importlib.abc, sys

    BLOCKED = {blocked!r}
    tried = []

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                tried.append(name)
                raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, Block())
    atexit.register(lambda: print(f"blocked imports: {{sorted(set(tried))}}", file=sys.stderr))
    """
)


@pytest.fixture(scope="module")
def robot_computer(tmp_path_factory):
    """Runs ``cjik ARGS`` as on a robot computer: (exit status, stdout, stderr)."""
    pytest.importorskip("cyclonedds")
    from cjik.ros import loopback_config

    site = tmp_path_factory.mktemp("site")
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE.format(blocked=BLOCKED))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [env.get("PYTHONPATH")])])
    env["ROS_DOMAIN_ID"] = str(random.randint(1, 232))  # nobody else's joint states
    env["CYCLONEDDS_URI"] = loopback_config()
    env.pop("MPLBACKEND", None)

    def run(*args: str) -> tuple[int, str, str]:
        done = subprocess.run(
            [sys.executable, "-m", "cjik.cli", *args],
            capture_output=True, text=True, timeout=120, check=False, env=env, cwd=site,
        )  # fmt: skip
        return done.returncode, done.stdout, done.stderr

    return run


def _attempts(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("blocked imports: ")]
    assert lines, f"the blocker did not run: {err}"
    return lines[-1]


def test_the_bridge_runs_its_cycles_without_the_simulator(robot_computer):
    code, out, err = robot_computer("bridge", "--duration", "2")
    print(out, err)
    lines = out.splitlines()
    assert lines[0].startswith("bridge start: paper_sine_x (rosi_gen3, solver qp) at 40 Hz")
    assert any(line.startswith("bridge 1.0 s: ") for line in lines)
    summary = lines[-1]
    assert summary.startswith("bridge: ") and "final status STALE (no joint states yet)" in summary
    cycles = int(summary.split()[1])
    assert 40 <= cycles <= 81  # 2 s at 40 Hz (no bar on speed: only that it cycled)
    assert code == 4 and "cjik: bridge: never commanded the arm" in err  # the documented 4
    assert _attempts(err) == "blocked imports: []"  # nothing even tried to import them


def test_tasks_lists_every_shipped_task_without_the_simulator(robot_computer):
    code, out, err = robot_computer("tasks")
    assert code == 0, err
    assert [line.split()[0] for line in out.splitlines()] == shipped_tasks()
    assert _attempts(err) == "blocked imports: []"


def test_operator_help_and_its_errors_without_the_simulator(robot_computer, tmp_path):
    code, out, err = robot_computer("operator", "--help")
    assert code == 0 and "--device" in out and "--repeat-delay" in out, err
    path = tmp_path / "nan.csv"
    path.write_text("t,vx,vy,vz,wx,wy,wz,deadman\n0,nan,0,0,0,0,0,1\n")
    code, out, err = robot_computer("operator", "--device", "csv", str(path))
    assert code == 1 and "cjik: error: device file" in err and "Traceback" not in err
    assert _attempts(err) == "blocked imports: []"


def test_the_sim_robot_names_the_extra_it_needs(robot_computer):
    code, out, err = robot_computer("sim-robot", "--duration", "1")
    assert code == 1 and "Traceback" not in err
    first = err.splitlines()[0]
    assert first.startswith("cjik: error: ") and 'pip install "cjik[sim]"' in first


# -- the head of a task file -----------------------------------------------------------------
def test_the_head_is_what_the_full_reader_reads():
    pytest.importorskip("mujoco")
    from cjik.experiments.taskfile import load_task

    for name in shipped_tasks():
        head, task = load_task_head(name), load_task(name)
        for field in ("path", "name", "description", "robot", "start", "kind", "body", "point",
                      "axes"):  # fmt: skip
            assert getattr(head, field) == getattr(task, field), (name, field)


def _task(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "t.toml"
    path.write_text('[trajectory]\ntype = "hold"\n' + text)
    return path


def test_the_head_checks_its_tables_and_the_top_level_keys(tmp_path):
    with pytest.raises(TaskFileError, match=r"insertion.kind: must be one of point, opening"):
        load_task_head(_task(tmp_path, '[insertion]\nkind = "hole"\n'))
    with pytest.raises(TaskFileError, match=r"unknown key 'robto' — did you mean 'robot'"):
        load_task_head(_task(tmp_path, '[robto]\nname = "rosi_gen3"\n'))
    with pytest.raises(TaskFileError, match=r"robot.start: no keyframe 'nope'"):
        build_controller(load_task_head(_task(tmp_path, '[robot]\nstart = "nope"\n')))
    with pytest.raises(TaskFileError, match="task file not found"):
        load_task_head("no_such_task")
    # the simulator's tables are load_task's to check: the head reads past them
    head = load_task_head(_task(tmp_path, '[sim]\nmode = "warp"\n'))
    assert head.kind == "point"


@pytest.mark.parametrize("kind", ["point", "opening"])
def test_the_controller_is_the_loops(tmp_path, kind):
    pytest.importorskip("mujoco")
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task

    path = _task(tmp_path, f'[insertion]\nkind = "{kind}"\naxes = "xy"\n')
    robot, q0, constraint = build_controller(load_task_head(path))
    loop = build_loop(load_task(path), mode="kinematic", duration=1.0)
    assert type(constraint) is type(loop.constraint)
    assert np.array_equal(q0, loop.q0)
    for c in (constraint, loop.constraint):
        c.engage(q0)  # (as the bridge does at the first joint state; opening: its centre kept)
    assert np.allclose(constraint.opening, loop.constraint.opening, atol=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = q0 + rng.normal(scale=0.02, size=robot.nv)
        assert constraint.axis_distance(q) == pytest.approx(loop.constraint.axis_distance(q))
        assert np.allclose(constraint.jacobian(q), loop.constraint.jacobian(q))
