"""Batch evaluation agrees with the per-configuration analysis and solver."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_configurations

import cjik
from cjik.analysis.batch import evaluate, jacobians
from cjik.analysis.jacobians import task_space
from cjik.solvers import kernel


@pytest.mark.parametrize("name", ["rosi_gen3", "rosi_gen3_10dof"])
def test_batch_matches_single(name, rng):
    robot = cjik.load_robot(name)
    c = cjik.InsertionConstraint(robot)
    qs = np.array(random_configurations(robot, rng, 60))
    twists = rng.normal(size=(60, 6)) * 0.05
    res = evaluate(robot, c, qs, twists)
    solver = cjik.make_solver("cj", robot, c, drift_gain=0.0, discrete=False, on_limit="report")
    checked = 0
    for i, q in enumerate(qs):
        ts = task_space(robot, c, q)
        assert np.allclose(res.sigma[i], ts.singular_values, rtol=0.0, atol=1e-10)  # (seen: 3e-12)
        assert res.rank[i] == ts.rank
        if res.solved[i] and res.condition[i] < 1e3:
            c.reset()
            sol = solver.solve(q, twists[i], 0.025)
            assert np.allclose(res.qdot[i], sol.qdot, rtol=1e-7, atol=1e-10)
            checked += 1
    assert checked > 20


def test_batch_bad_input(robot, constraint):
    with pytest.raises(cjik.InvalidInputError, match="qs"):
        evaluate(robot, constraint, np.zeros((3, 7)))
    with pytest.raises(cjik.InvalidInputError, match="twists"):
        evaluate(robot, constraint, np.zeros((3, 8)), np.zeros((2, 6)))
    with pytest.raises(cjik.InvalidInputError, match="qs"):
        evaluate(robot, constraint, np.full((3, 8), np.nan))


@pytest.mark.skipif(not kernel.available(), reason=kernel.status())
@pytest.mark.parametrize("name", ["rosi_gen3", "rosi_gen3_10dof"])
def test_compiled_batch_equals_the_numpy_path(name, rng):
    """The kernel's batch (threads, GIL released) against the stacked-NumPy one: the same
    singular values and ranks, the same θ̇ where J_r is well conditioned; one thread or two,
    the same numbers bit for bit."""
    robot = cjik.load_robot(name)
    c = cjik.InsertionConstraint(robot)
    qs = np.array(random_configurations(robot, rng, 400))
    twists = rng.normal(size=(400, 6)) * 0.05
    a = evaluate(robot, c, qs, twists)
    b = evaluate(robot, c, qs, twists, compiled=False)
    one = evaluate(robot, c, qs, twists, threads=1)
    assert np.array_equal(a.sigma, one.sigma) and np.array_equal(a.qdot, one.qdot)
    assert np.allclose(a.sigma, b.sigma, rtol=0.0, atol=1e-10)  # (seen: 3e-11, both from J_r J_rᵀ)
    assert np.array_equal(a.rank, b.rank) and np.array_equal(a.constraint_rank, b.constraint_rank)
    assert np.array_equal(a.solved, b.solved)
    good = a.solved & (a.condition < 1e3)
    assert good.sum() > 300
    # θ̇ against an SVD minimum-norm solution of [J_e; A] θ̇ = [ū; 0] (the NumPy path's
    # normal equations on the 10-DOF platform square the condition number: 1e-9 there)
    J_e, A = jacobians(robot, c, qs[good])
    M = np.concatenate([J_e, A], axis=1)
    rhs = np.concatenate([twists[good], np.zeros((good.sum(), c.r))], axis=1)
    exact = np.einsum("nij,nj->ni", np.linalg.pinv(M), rhs)
    scale = max(1.0, float(np.abs(exact).max()))  # (speeds up to ~40 rad/s near cond 1e3)
    assert np.abs(a.qdot[good] - exact).max() <= 1e-12 * scale
    assert np.abs(b.qdot[good] - exact).max() <= 1e-9 * scale
    assert np.allclose(a.condition[good], b.condition[good], rtol=1e-8)
    assert evaluate(robot, c, qs[:0]).sigma.shape == (0, 6)
    with pytest.raises(cjik.InvalidInputError, match="threads"):
        evaluate(robot, c, qs, threads=0)
