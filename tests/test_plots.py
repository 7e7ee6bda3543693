"""The figures (cjik.experiments.plots, .style): every PNG written and not blank, solvers
that coincide labelled as identical (and only then), bounds off scale named, log floors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matplotlib.image import imread

import cjik
from cjik.experiments import style
from cjik.experiments.build import build_loop
from cjik.experiments.metrics import compute
from cjik.experiments.plots import (
    FIGURES,
    comparison_figure,
    plot_comparison,
    plot_run,
    run_figures,
)


@pytest.fixture(scope="module")
def runs():
    """2.5 s of the paper's task, kinematic, with the analytic law and the paper's literal
    law: (log, series) by solver."""
    task = cjik.load_task("paper_sine_x")
    out = {}
    for solver in ("cj", "cj-paper"):
        loop = build_loop(task, solver, duration=2.5, mode="kinematic")
        log = loop.run()
        out[solver] = (log, compute(log, loop.scene.model)[1])
    return out


def _not_blank(path):
    image = imread(path)  # float RGBA in [0, 1]
    rgb = image[..., :3]
    assert image.shape[0] > 300 and image.shape[1] > 800, image.shape  # print-sized
    assert rgb.std() > 0.05, f"{path.name} is nearly uniform"
    assert np.mean(rgb < 0.9) > 0.01, f"{path.name} is nearly all white"


def _legend_texts(fig):
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]


def test_every_run_figure_is_written_and_not_blank(runs, tmp_path):
    log, s = runs["cj"]
    paths = plot_run(s, log.joint_names, log.flipper_index, tmp_path, title="paper_sine_x [cj]")
    assert [p.name for p in paths] == list(FIGURES)
    for path in paths:
        _not_blank(path)


def test_comparison_is_written_and_not_blank(runs, tmp_path):
    path = plot_comparison({name: s for name, (_, s) in runs.items()}, tmp_path, "paper_sine_x")
    assert path.name == "compare.png"
    _not_blank(path)


def test_identical_solvers_are_labelled_so(runs):
    _, s = runs["cj"]
    with style.context():
        same = _legend_texts(comparison_figure({"cj": s, "qp": s}))
        different = _legend_texts(comparison_figure({n: s for n, (_, s) in runs.items()}))
    assert "cj = qp (identical)" in same
    assert not any(" = " in text and "identical" in text for text in different)
    assert {"cj", "cj-paper"} <= set(different)


def test_nearly_identical_solvers_say_how_close():
    t = np.linspace(0.0, 1.0, 50)
    y = np.sin(3 * t) + 2.0
    groups = style.coincident_groups({"a": [y], "b": [y * (1 + 3e-7)], "c": [y + 0.1]})
    assert [names for names, _ in groups] == [["a", "b"]]
    label = style.identical_label(*groups[0])
    assert label == "a = b\n(identical to 3e-7 of the peak)"  # 3e-7 / (1 + 3e-7), rounded up
    assert style.coincident_groups({"a": [y], "b": [y + 0.1]}) == []


def test_off_scale_bounds_are_named_and_the_axis_follows_the_data(runs):
    """fig6: the paper's ±0.4 mm is named, not drawn, and the axis fits the data."""
    log, s = runs["cj"]
    with style.context():
        figures = run_figures(s, log.joint_names, log.flipper_index)
    fig6 = figures["fig6_position_error.png"]
    ax = fig6.axes[0]
    low, high = ax.get_ylim()
    peak = np.max(np.abs(s.position_error_mm))
    assert high - low < 4 * peak < 0.4
    assert "paper: ±0.4 mm (off scale)" in _legend_texts(fig6)
    fig10 = figures["fig10_flipper_command.png"]
    assert any(t.startswith("α̇") for t in _legend_texts(fig10))  # α̇, not α
    fig8 = figures["fig8_lateral_velocity.png"]
    assert any("in the opening" in t for t in _legend_texts(fig8))


def test_log_axis_floor():
    values = np.array([0.0, 1e-9, 1e-3, np.nan])
    floored = style.floored(values, 1e-6)
    assert floored[0] == floored[1] == 1e-6 and floored[2] == 1e-3 and np.isnan(floored[3])
    with style.context():
        fig, (ax,) = style.figure(1)
        entries = style.log_axis(ax, [values], 1e-6, "mm")
        assert ax.get_yscale() == "log"
        assert [text for _, text in entries] == ["floor: values < 1e-6 mm\ndrawn at 1e-6 mm"]
        fig, (ax,) = style.figure(1)
        assert style.log_axis(ax, [np.array([2e-3, 5e-3])], 1e-6, "mm") == []  # no floor needed
        assert ax.get_ylim() == (1e-3, 1e-2)  # decades around data within one


def test_solver_styles_differ_in_drawing_order():
    styles = [style.solver_style(name, k) for k, name in enumerate(("cj", "cj-paper", "qp"))]
    keys = [(s["color"], str(s["ls"]), s["lw"], s.get("marker")) for s in styles]
    assert len(set(keys)) == 3
    assert styles[0]["lw"] > styles[1]["lw"] > styles[2]["lw"]  # each drawn over a wider one
    assert style.solver_style("cj", 2)["color"] == styles[0]["color"]  # a colour per solver


def test_series_with_nan_samples_and_infinite_use_still_plot(runs, tmp_path):
    """A run where the controller did not solve at some samples (NaN desired poses) and a
    command went past a zero bound (infinite speed-limit use)."""
    log, s = runs["cj"]
    gaps = np.arange(len(s.t))[:, None] % 7 == 0
    use = s.speed_use.copy()
    use[3, 0] = np.inf
    broken = dataclasses.replace(
        s, position_error_mm=np.where(gaps, np.nan, s.position_error_mm), speed_use=use
    )
    for path in plot_run(broken, log.joint_names, log.flipper_index, tmp_path):
        _not_blank(path)
