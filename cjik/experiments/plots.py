"""PNG figures of a run, as the seed paper's Figs 6-10, plus the opening's axis distance.

Figures are built with matplotlib's object API (``matplotlib.figure.Figure``) and
written by its Agg renderer, without pyplot: no display is needed and the global
backend is left alone (a notebook importing cjik keeps its inline backend). Each figure
is drawn from :class:`cjik.experiments.metrics.Series` (MuJoCo's numbers), with the paper's reported
bound as dashed lines where the paper gives one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cjik.experiments.metrics import OUR_BAR, PAPER, Series

FIGURES = (
    "fig6_position_error.png",
    "fig7_orientation_error.png",
    "fig8_lateral_velocity.png",
    "fig9_joint_commands.png",
    "fig10_flipper_command.png",
    "axis_distance.png",
)


def _figure(title: str) -> tuple[Figure, Axes]:
    fig = Figure(figsize=(7.0, 3.6), layout="constrained")
    ax = fig.subplots()
    ax.set_title(title)
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    return fig, ax


def _bound(ax: Axes, value: float, label: str) -> None:
    ax.axhline(value, color="k", ls="--", lw=0.8, label=label)
    ax.axhline(-value, color="k", ls="--", lw=0.8)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)  # PNG through the Agg renderer
    return path


def plot_run(
    s: Series, joint_names: tuple[str, ...], flipper_index: int, out: str | Path, title: str = ""
) -> list[Path]:
    """Write the six PNGs into ``out`` and return their paths (names: :data:`FIGURES`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prefix = f"{title}: " if title else ""
    paths = []

    fig, ax = _figure(prefix + "end-effector position error p_d − p (Fig. 6)")
    for i, axis in enumerate("xyz"):
        ax.plot(s.t, s.position_error_mm[:, i], label=f"e_{axis}")
    _bound(ax, PAPER["position_error_mm"], "paper: ±0.4 mm")
    ax.set_ylabel("[mm]")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out / FIGURES[0]))

    fig, ax = _figure(prefix + "orientation error, ZYZ Euler angles (Fig. 7)")
    for i, name in enumerate(("α", "β", "γ")):
        ax.plot(s.t, s.orientation_zyz_deg[:, i], label=f"Δ{name}")
    ax.plot(s.t, s.orientation_angle_deg, "k", lw=0.8, alpha=0.6, label="angle of RᵀR_d")
    _bound(ax, PAPER["orientation_error_deg"], "paper: 0.01°")
    ax.set_ylabel("[deg]")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out / FIGURES[1]))

    fig, ax = _figure(prefix + "lateral velocity at the insertion point, F_r axes (Fig. 8)")
    ax.plot(s.t, s.lateral_velocity_mm_s[:, 0], label="V_x")
    ax.plot(s.t, s.lateral_velocity_mm_s[:, 1], label="V_y")
    _bound(ax, PAPER["lateral_speed_mm_s"], "paper: ±4 mm/s")
    ax.set_ylabel("[mm/s]")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out / FIGURES[2]))

    fig, ax = _figure(prefix + "joint speed commands (Fig. 9)")
    for i, name in enumerate(joint_names):
        if i != flipper_index:
            ax.plot(s.t, s.joint_command_deg_s[:, i], label=name)
    ax.set_ylabel("[deg/s]")
    ax.legend(loc="upper right", fontsize=7, ncol=4)
    paths.append(_save(fig, out / FIGURES[3]))

    fig, ax = _figure(prefix + "flipper speed command α̇, mean over the period (Fig. 10)")
    ax.plot(s.t, s.flipper_command_deg_s, label="α̇")
    _bound(ax, PAPER["flipper_speed_deg_s"], "limit: ±45°/s")
    ax.set_ylabel("[deg/s]")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out / FIGURES[4]))

    fig, ax = _figure(prefix + "distance of the opening's centre from the link axis")
    ax.plot(s.t, s.axis_distance_mm, label="distance")
    ax.axhline(OUR_BAR["axis_distance_mm"], color="k", ls="--", lw=0.8, label="bar: 0.1 mm")
    ax.set_ylabel("[mm]")
    ax.set_yscale("symlog", linthresh=1e-4)
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out / FIGURES[5]))
    return paths


def plot_comparison(series: dict[str, Series], out: str | Path, title: str = "") -> Path:
    """One figure comparing solvers: position error norm, lateral speed, axis distance."""
    fig = Figure(figsize=(7.0, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for name, s in series.items():
        axes[0].plot(s.t, np.linalg.norm(s.position_error_mm, axis=1), label=name)
        axes[1].plot(s.t, np.linalg.norm(s.lateral_velocity_mm_s, axis=1), label=name)
        axes[2].plot(s.t, s.axis_distance_mm, label=name)
    axes[0].set_ylabel("|e_p| [mm]")
    axes[1].set_ylabel("|V_xy| [mm/s]")
    axes[2].set_ylabel("axis distance [mm]")
    axes[2].set_yscale("symlog", linthresh=1e-4)
    axes[2].set_ylim(bottom=0)
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{title}: solvers compared" if title else "solvers compared")
    path = Path(out) / "compare.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, path)
