"""The discrete-time constraint form: the opening error no longer grows with the period."""

from __future__ import annotations

import pytest

from cjik.experiments.studies import FORMS, MOVES, axis_distance_run, rate_study, rate_table


@pytest.mark.parametrize("solver", ["cj", "qp"])
@pytest.mark.parametrize("rate", [40.0, 10.0])
@pytest.mark.parametrize("move", list(MOVES))
def test_discrete_form_holds_the_opening_at_any_rate(solver, rate, move):
    trajectory, duration = MOVES[move]
    distance, statuses = axis_distance_run(
        solver, trajectory, duration, rate, FORMS["discrete, k = 10/s"]
    )
    assert distance < 0.01e-3  # 0.01 mm
    # each step: |c(q⁺) − (1 − k dt) c(q)| ≤ discrete_tol per component, so |c| stays under
    # discrete_tol / min(k dt, 1) per component, √2 times that for the lateral distance
    assert distance <= 2**0.5 * 5e-8 / min(10.0 / rate, 1.0)
    assert "singular" not in statuses and "infeasible" not in statuses


def test_velocity_form_drifts_more_at_lower_rate_on_the_figure_eight():
    trajectory, duration = MOVES["figure-eight 3 cm"]
    velocity = FORMS["velocity, k = 10/s"]
    fast, _ = axis_distance_run("cj", trajectory, duration, 40.0, velocity)
    slow, _ = axis_distance_run("cj", trajectory, duration, 10.0, velocity)
    paper, _ = axis_distance_run("cj", trajectory, duration, 40.0, FORMS["paper (k = 0)"])
    assert 0.05e-3 < fast < slow  # the velocity-level law leaves tenths of a mm
    assert paper > 10 * fast  # and without feedback the link drifts off by millimetres


def test_rate_table_formats_every_cell():
    trajectory, duration = MOVES["along the axis 4 cm"]
    results = rate_study(rates=(40.0,), solvers=("cj",), moves={"m": (trajectory, 2.0)})
    table = rate_table(results)
    assert table.count("\n| m |") == len(FORMS) and "cj @ 40 Hz" in table


@pytest.mark.parametrize("solver", ["cj", "qp"])
def test_sliding_point_keeps_the_opening_5cm_deeper_and_back(solver):
    from cjik.experiments.studies import SLIDING_FORMS, SLIDING_MOVES, sliding_run

    for move in SLIDING_MOVES.values():
        kind, options = SLIDING_FORMS["sliding point, discrete"]
        assert sliding_run(kind, solver, move, options) < 0.01e-3
    # beside it, the paper's material point: the link pivots about F_r, 5 cm from the opening
    kind, options = SLIDING_FORMS["paper: material F_r, k = 0"]
    assert (
        sliding_run(kind, solver, SLIDING_MOVES["5 cm deeper and back, 2 cm swing"], options) > 1e-3
    )
