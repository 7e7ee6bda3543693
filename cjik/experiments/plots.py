"""PNG figures of a run, as the seed paper's Figs 6-10, plus the opening's axis distance,
and a figure comparing solvers.

Figures are built with matplotlib's object API (``matplotlib.figure.Figure``) and
written by its Agg renderer, without pyplot: no display is needed and the global
backend is left alone (a notebook importing cjik keeps its inline backend). Each figure
is drawn from :class:`cjik.experiments.metrics.Series` (MuJoCo's numbers) in the look of
:mod:`cjik.experiments.style`: axes scaled to the data, legends right of the axes, and
the paper's bounds drawn where they are in view of the data, else named in the legend
(off scale) next to the maxima the metrics report, named as ``cjik run`` prints them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from cjik.optional import require

require("matplotlib", "sim", "cjik.experiments.plots (the figures)")

import numpy as np  # noqa: E402
from matplotlib.artist import Artist  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from cjik.experiments import style  # noqa: E402
from cjik.experiments.metrics import CONVERGED_AFTER, OUR_BAR, PAPER, Series  # noqa: E402

FIGURES = (
    "fig6_position_error.png",
    "fig7_orientation_error.png",
    "fig8_lateral_velocity.png",
    "fig9_joint_commands.png",
    "fig10_flipper_command.png",
    "axis_distance.png",
)

Entry = tuple[Artist, str]


def _peak(s: Series, values: np.ndarray, start: float = 0.0) -> float:
    """The largest |value| over the samples with t ≥ ``start`` (NaN: none)."""
    values = np.abs(np.asarray(values, dtype=float)[s.t >= start - 1e-12])
    return float(np.nanmax(values)) if values.size and not np.all(np.isnan(values)) else math.nan


def _g(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.4g}"  # as cjik run / compare print them


def _maxima(s: Series, values: np.ndarray, name: str, unit: str) -> Entry:
    """A legend note: ``name``'s maximum after convergence and over the whole run."""
    after, whole = _peak(s, values, CONVERGED_AFTER), _peak(s, values)
    unit = unit if unit == "°" else f" {unit}"
    text = f"{name}:\n{_g(after)}{unit} (t ≥ {CONVERGED_AFTER:g} s)\n{_g(whole)}{unit} (whole run)"
    return style.blank(), text


def _lateral(v: np.ndarray) -> np.ndarray:
    """max(|V_x|, |V_y|) per sample: the per-component maximum the metrics report."""
    return np.max(np.abs(v), axis=1)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=style.DPI)  # PNG through the Agg renderer
    return path


def _position(s: Series, prefix: str) -> Figure:
    fig, (ax,) = style.figure(1, prefix + "end-effector position error p_d − p (paper Fig. 6)")
    for i, axis in enumerate("xyz"):
        ax.plot(s.t, s.position_error_mm[:, i], label=f"e_{axis}")
    ax.set_ylabel("position error [mm]")
    style.legend_outside(
        ax,
        [
            style.converging(ax, s.t[0], CONVERGED_AFTER),
            style.bound(
                ax,
                PAPER["position_error_mm"],
                f"paper: ±{PAPER['position_error_mm']:g} mm",
                _peak(s, s.position_error_mm),
            ),
            _maxima(s, s.position_error_mm, "position error max, max |e_i|", "mm"),
        ],
    )
    return fig


def _orientation(s: Series, prefix: str) -> Figure:
    fig, (ax,) = style.figure(1, prefix + "orientation error, ZYZ Euler angles (paper Fig. 7)")
    for i, name in enumerate(("α", "β", "γ")):
        ax.plot(s.t, s.orientation_zyz_deg[:, i], label=f"Δ{name}")
    ax.plot(s.t, s.orientation_angle_deg, color="0.35", lw=0.9, label="angle of RᵀR_d")
    ax.set_ylabel("orientation error [deg]")
    peak = max(_peak(s, s.orientation_zyz_deg), _peak(s, s.orientation_angle_deg))
    limit = PAPER["orientation_error_deg"]
    style.legend_outside(
        ax,
        [
            style.converging(ax, s.t[0], CONVERGED_AFTER),
            style.bound(ax, limit, f"paper: ±{limit:g}°", peak),
            _maxima(s, s.orientation_zyz_deg, "ZYZ max, max |Δ·|", "°"),
            _maxima(s, s.orientation_angle_deg, "angle max", "°"),
        ],
    )
    return fig


def _lateral_velocity(s: Series, prefix: str) -> Figure:
    fig, (top, bottom) = style.figure(2, prefix + "lateral velocity, F_r axes (paper Fig. 8)")
    limit = PAPER["lateral_speed_mm_s"]
    top.set_title("at the insertion point F_r (the paper's Fig. 8)", loc="left", fontsize="medium")
    bottom.set_title(
        "at F_r and at the link's point in the opening (log scale)", loc="left", fontsize="medium"
    )
    top.plot(s.t, s.lateral_velocity_mm_s[:, 0], label="V_x at F_r")
    top.plot(s.t, s.lateral_velocity_mm_s[:, 1], label="V_y at F_r")
    top.set_ylabel("[mm/s]")
    paper = f"paper: ±{limit:g} mm/s"
    top_bound = style.bound(top, limit, paper, _peak(s, s.lateral_velocity_mm_s))
    style.legend_outside(top, [style.converging(top, s.t[0], CONVERGED_AFTER), top_bound])

    at_fr = _lateral(s.lateral_velocity_mm_s)
    in_opening = _lateral(s.opening_lateral_velocity_mm_s)
    bottom.plot(s.t, style.floored(at_fr), color="0.35", lw=1.0, label="F_r (the paper's point)")
    bottom.plot(
        s.t,
        style.floored(in_opening),
        color=style.PALETTE[3],
        label="the link's point in the opening\n(what the structure feels)",
    )
    floor = style.log_axis(bottom, [at_fr, in_opening], unit="mm/s")
    bottom.set_ylabel("max(|V_x|, |V_y|) [mm/s]")
    style.legend_outside(
        bottom,
        [
            style.converging(bottom, s.t[0], CONVERGED_AFTER),
            style.bound(
                bottom, limit, f"paper: {limit:g} mm/s", limit, symmetric=False, always=True
            ),
            *floor,
            _maxima(s, at_fr, "lateral speed at F_r max", "mm/s"),
            _maxima(s, in_opening, "— in the opening", "mm/s"),
        ],
    )
    return fig


def _rated_deg_s(s: Series, i: int) -> float:
    """Joint i's speed bound [°/s] as the metrics used it: |θ̇_cmd| / use (NaN: no bound
    or no command; constant for an arm joint, its rated speed)."""
    cmd, use = np.abs(s.joint_command_deg_s[:, i]), s.speed_use[:, i]
    ok = np.isfinite(use) & (use > 0.0) & (cmd > 0.0)
    return float(np.median(cmd[ok] / use[ok])) if np.any(ok) else math.nan


def _names(names: Sequence[str]) -> str:
    """'joint_1, 2, 3' for names sharing the prefix 'joint_'."""
    if len(names) > 1 and all(n.startswith("joint_") for n in names):
        return ", ".join([names[0], *(n.removeprefix("joint_") for n in names[1:])])
    return ", ".join(names)


def _joint_commands(
    s: Series, joint_names: tuple[str, ...], flipper_index: int, prefix: str
) -> Figure:
    fig, (top, bottom) = style.figure(
        2, prefix + "joint speed commands (paper Fig. 9) and the use of their bounds"
    )
    arm = [i for i in range(len(joint_names)) if i != flipper_index]
    colours = {i: style.PALETTE[k % (len(style.PALETTE) - 1)] for k, i in enumerate(arm)}
    colours[flipper_index] = style.PALETTE[-1]
    for i in arm:
        top.plot(s.t, s.joint_command_deg_s[:, i], color=colours[i], label=joint_names[i])
    top.set_ylabel("arm joints [deg/s]")
    peak = _peak(s, s.joint_command_deg_s[:, arm]) if arm else math.nan
    groups: dict[float, list[str]] = {}
    for i in arm:
        rated = _rated_deg_s(s, i)
        if math.isfinite(rated):
            groups.setdefault(round(rated, 2), []).append(joint_names[i])
    extra = []
    for k, (rated, names) in enumerate(sorted(groups.items(), reverse=True)):
        shade = ("k", "0.55", "0.75")[k % 3]
        label = f"rated ±{rated:g} °/s:\n{_names(names)}"
        extra.append(style.bound(top, rated, label, peak, color=shade))
    style.legend_outside(top, extra)

    use = 100.0 * s.speed_use
    for i in arm:
        bottom.plot(s.t, use[:, i], color=colours[i], lw=1.1)
    if 0 <= flipper_index < len(joint_names):
        bottom.plot(
            s.t,
            use[:, flipper_index],
            color=colours[flipper_index],
            lw=1.1,
            label=f"{joint_names[flipper_index]}\n(bound: α̇ ≤ {PAPER['flipper_speed_deg_s']:g} °/s over the step)",
        )
    bottom.set_ylabel("|θ̇_cmd| / bound [%]")
    finite = np.where(np.isfinite(use), use, np.nan)  # (inf: a command past a zero bound)
    peak = _peak(s, finite)
    bottom.set_ylim(0.0, 110.0 if math.isnan(peak) else max(110.0, 1.05 * peak))
    worst = np.nanmax(use, axis=0) if use.size else np.zeros(0)
    note = "speed-limit use max: n/a"
    if worst.size and not np.all(np.isnan(worst)):
        joint = joint_names[int(np.nanargmax(worst))]
        note = f"speed-limit use max:\n{_g(float(np.nanmax(worst)))} % ({joint})"
    style.legend_outside(
        bottom,
        [
            style.bound(bottom, 100.0, "100 %: on the bound", 100.0, symmetric=False),
            (style.blank(), note),
        ],
    )
    return fig


def _flipper(s: Series, prefix: str) -> Figure:
    fig, (ax,) = style.figure(
        1, prefix + "flipper speed command α̇, mean over the period (paper Fig. 10)"
    )
    ax.plot(s.t, s.flipper_command_deg_s, label="α̇ commanded")
    ax.set_ylabel("α̇ [deg/s]")
    limit = PAPER["flipper_speed_deg_s"]
    style.legend_outside(
        ax,
        [
            style.bound(ax, limit, f"limit: ±{limit:g} °/s", _peak(s, s.flipper_command_deg_s)),
            (style.blank(), f"max |α̇| commanded: {_g(_peak(s, s.flipper_command_deg_s))} °/s"),
            (
                style.blank(),
                f"flipper speed max\n(simulated): {_g(_peak(s, s.flipper_speed_deg_s))} °/s",
            ),
        ],
    )
    return fig


def _axis_distance(s: Series, prefix: str) -> Figure:
    fig, (ax,) = style.figure(1, prefix + "distance of the opening's centre from the link axis")
    ax.plot(s.t, style.floored(s.axis_distance_mm), label="axis distance")
    floor = style.log_axis(ax, [s.axis_distance_mm])
    ax.set_ylabel("[mm]")
    bar = OUR_BAR["axis_distance_mm"]
    style.legend_outside(
        ax,
        [
            style.bound(ax, bar, f"our bar: {bar:g} mm", bar, symmetric=False, always=True),
            *floor,
            (
                style.blank(),
                f"axis distance max:\n{_g(_peak(s, s.axis_distance_mm))} mm (whole run)",
            ),
        ],
    )
    return fig


def run_figures(
    s: Series, joint_names: tuple[str, ...], flipper_index: int, title: str = ""
) -> dict[str, Figure]:
    """The figures of one run, by file name (:data:`FIGURES`); make them inside
    :func:`cjik.experiments.style.context`."""
    prefix = f"{title}: " if title else ""
    figures = (
        _position(s, prefix),
        _orientation(s, prefix),
        _lateral_velocity(s, prefix),
        _joint_commands(s, joint_names, flipper_index, prefix),
        _flipper(s, prefix),
        _axis_distance(s, prefix),
    )
    return dict(zip(FIGURES, figures, strict=True))


def plot_run(
    s: Series, joint_names: tuple[str, ...], flipper_index: int, out: str | Path, title: str = ""
) -> list[Path]:
    """Write the six PNGs into ``out`` and return their paths (names: :data:`FIGURES`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with style.context():
        figures = run_figures(s, joint_names, flipper_index, title)
        return [_save(fig, out / name) for name, fig in figures.items()]


#: The panels of the comparison: (title, y label, per-sample values, from t, log axis);
#: each title names the maximum as ``cjik compare``'s table does.
_PANELS = (
    (
        "position error max: max(|e_x|, |e_y|, |e_z|)",
        "[mm]",
        lambda s: np.max(np.abs(s.position_error_mm), axis=1),
        CONVERGED_AFTER,
        False,
    ),
    (
        "lateral speed at F_r max: max(|V_x|, |V_y|)",
        "[mm/s]",
        lambda s: _lateral(s.lateral_velocity_mm_s),
        CONVERGED_AFTER,
        False,
    ),
    (
        "lateral speed of the link's point in the opening: max(|V_x|, |V_y|)",
        "[mm/s]",
        lambda s: _lateral(s.opening_lateral_velocity_mm_s),
        CONVERGED_AFTER,
        True,
    ),
    ("axis distance: opening centre to link axis", "[mm]", lambda s: s.axis_distance_mm, 0.0, True),
)
_PANEL_BOUNDS = (
    (PAPER["position_error_mm"], "paper: {:g} mm"),
    (PAPER["lateral_speed_mm_s"], "paper: {:g} mm/s"),
    (PAPER["lateral_speed_mm_s"], "paper (F_r): {:g} mm/s"),
    (OUR_BAR["axis_distance_mm"], "our bar: {:g} mm"),
)


def comparison_figure(series: dict[str, Series], title: str = "") -> Figure:
    """The comparison of solvers (:func:`plot_comparison`); make it inside
    :func:`cjik.experiments.style.context`."""
    fig, axes = style.figure(
        len(_PANELS), f"{title}: solvers compared" if title else "solvers compared", height=2.0
    )
    curves = {name: [panel[2](s) for panel in _PANELS] for name, s in series.items()}
    t0 = min((float(s.t[0]) for s in series.values() if len(s.t)), default=0.0)
    for p, (ax, (name, unit, _, start, log)) in enumerate(zip(axes, _PANELS, strict=True)):
        extra: list[Entry] = []
        if p == 0:  # the solvers (in the top legend only) and those that coincide
            extra += [
                (style.blank(), style.identical_label(*g)) for g in style.coincident_groups(curves)
            ]
        if start > 0.0:  # shaded in each panel, said once
            span = style.converging(ax, t0, start)
            extra += [span] if p == 0 else []
        lines = {n: (series[n].t, v[p]) for n, v in curves.items()}
        style.draw_solvers(ax, lines, floor=style.FLOOR_MM if log else None, labelled=p == 0)
        if log:
            extra += style.log_axis(ax, [v[p] for v in curves.values()], unit=unit.strip("[]"))
        ax.set_title(name, loc="left", fontsize="medium")
        ax.set_ylabel(unit)
        value, label = _PANEL_BOUNDS[p]
        peak = max((_peak(series[n], v[p]) for n, v in curves.items()), default=math.nan)
        extra.append(style.bound(ax, value, label.format(value), peak, symmetric=False, always=log))
        when = f"t ≥ {start:g} s" if start > 0.0 else "whole run"
        peaks = [f"{n} {_g(_peak(series[n], v[p], start))}" for n, v in curves.items()]
        extra.append((style.blank(), f"max ({when}):\n" + "\n".join(peaks)))
        style.legend_outside(ax, extra)
    return fig


def plot_comparison(series: dict[str, Series], out: str | Path, title: str = "") -> Path:
    """One figure comparing solvers: position error, lateral speeds, axis distance (the
    maxima as the compare table names them; solvers that coincide are labelled so)."""
    path = Path(out) / "compare.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    with style.context():
        return _save(comparison_figure(series, title), path)
