"""Batch evaluation agrees with the per-configuration analysis and solver."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_configurations

import cjik
from cjik.analysis.batch import evaluate
from cjik.analysis.jacobians import task_space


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
        assert np.allclose(res.sigma[i], ts.singular_values, rtol=1e-6, atol=1e-9)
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
