"""Shared fixtures: the shipped robot, the paper's default constraint, a seeded RNG; the
system parts some tests need (offscreen OpenGL, a virtual X server)."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cjik

#: set by .ci/run: a test whose system part (Xvfb, EGL, the DDS Security build...) is missing
#: fails instead of being skipped, so CI cannot pass without it
REQUIRE_SYSTEM = os.environ.get("CJIK_REQUIRE_SYSTEM", "").strip() not in ("", "0")


def require_system(ok: bool, what: str) -> None:
    """Skip the test, naming what is missing (``what``), unless ``ok``; fail instead where
    the environment requires the system parts (``CJIK_REQUIRE_SYSTEM``)."""
    if ok:
        return
    if REQUIRE_SYSTEM:
        pytest.fail(f"{what} (CJIK_REQUIRE_SYSTEM is set: this machine must have it)")
    pytest.skip(what)


@pytest.fixture(scope="session")
def offscreen_gl() -> None:
    """An offscreen OpenGL context can be made (EGL with Mesa on a machine without a GPU)."""
    mujoco = pytest.importorskip("mujoco")
    from cjik.exceptions import CjikError
    from cjik.sim.render import make_renderer

    try:
        make_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 16, 16).close()
    except CjikError as exc:
        require_system(False, f"no offscreen OpenGL: {exc}")


@pytest.fixture(scope="session")
def robot() -> cjik.Robot:
    return cjik.load_robot("rosi_gen3")


@pytest.fixture
def constraint(robot: cjik.Robot) -> cjik.InsertionConstraint:
    return cjik.InsertionConstraint(robot)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


def random_configurations(
    robot: cjik.Robot, rng: np.random.Generator, n: int, margin: float = 0.05
):
    """n configurations inside the joint ranges (flipper angle away from 0 and 90 deg)."""
    qs = []
    for _ in range(n):
        q = robot.random_configuration(rng, margin=margin)
        qs.append(q)
    return qs


_MJ_MODELS: dict = {}


def mj_model(robot: cjik.Robot):
    """MuJoCo's compiled model of the robot's MJCF file alone (the core itself needs none)."""
    import mujoco

    key = str(robot.mjcf_path)
    if key not in _MJ_MODELS:
        _MJ_MODELS[key] = mujoco.MjModel.from_xml_path(key)
    return _MJ_MODELS[key]


def assert_promise(sol: cjik.Solution, velocity_tol: float = 1e-9, discrete_tol: float = 5e-8):
    """The solver kept its constraint promise: A θ̇ = −k c at the velocity level
    (``constraint_residual``), c(q + θ̇T) = g in the discrete-time form (``discrete_residual``,
    the default 50 nm)."""
    if np.isnan(sol.discrete_residual):
        assert sol.constraint_residual <= velocity_tol, sol.message
    else:
        assert sol.discrete_residual <= discrete_tol, sol.message


class Procs:
    """Processes of this interpreter with their output in files (NAME.out, NAME.err in
    ``folder``), none living past ``bound`` seconds; every one killed at close."""

    def __init__(self, folder: Path, env: dict[str, str], bound: float) -> None:
        self.folder, self.env, self.bound = folder, env, bound
        self.procs: dict[str, subprocess.Popen] = {}
        self.started: dict[str, float] = {}

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        with (self.folder / f"{name}.out").open("w") as out:
            with (self.folder / f"{name}.err").open("w") as err:
                proc = subprocess.Popen(
                    [sys.executable, *args], stdout=out, stderr=err, env=self.env, cwd=self.folder
                )
        self.procs[name] = proc
        self.started[name] = time.monotonic()
        return proc

    def out(self, name: str) -> str:
        return (self.folder / f"{name}.out").read_text()

    def err(self, name: str) -> str:
        return (self.folder / f"{name}.err").read_text()

    def wait(self, name: str, timeout: float | None = None) -> int:
        """Its exit code, within ``timeout`` (default: what is left of the bound)."""
        if timeout is None:
            timeout = max(0.1, self.bound - (time.monotonic() - self.started[name]))
        try:
            return self.procs[name].wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{name} still running after {timeout:.1f} s") from None

    def line(self, name: str, prefix: str, timeout: float) -> str:
        """The first line of its output that starts with ``prefix``, within ``timeout``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in self.out(name).splitlines():
                if line.startswith(prefix):
                    return line
            if self.procs[name].poll() is not None:
                break
            time.sleep(0.01)
        raise AssertionError(f"{name}: no {prefix!r} line: {self.out(name)} {self.err(name)}")

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
        for proc in self.procs.values():
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:  # pragma: no cover
                pass


DDS_WAIT = 5.0  #: [s] the longest a DDS exchange on loopback may take


@pytest.fixture
def dds():
    """A DDS participant on a random domain (1–200), its traffic on loopback only."""
    pytest.importorskip("cyclonedds")
    from cjik.ros import Participant, loopback_config

    with Participant(random.randint(1, 200), loopback_config()) as participant:
        yield participant


def until(predicate, timeout: float = DDS_WAIT) -> None:  # type: ignore[no-untyped-def]
    """Wait until ``predicate()`` holds, polling every 5 ms; AssertionError after ``timeout``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.005)
    raise AssertionError(f"not within {timeout} s")
