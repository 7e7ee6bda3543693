"""Shared fixtures: the shipped robot, the paper's default constraint, a seeded RNG."""

from __future__ import annotations

import numpy as np
import pytest

import cjik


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
