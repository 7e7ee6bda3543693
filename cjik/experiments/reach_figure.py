"""The reach from a posture as an operator reads it at a glance (``cjik reach --figure``).

Two panels of horizontal bars, one bar per direction: how far the end effector moves along
+x … −z [mm] and turns about +x … −z [°] before a bound stops it
(:func:`cjik.teleop.reach.posture_reach`), each bar labelled with its value and the bound
that ended it, coloured by that bound (one colour per joint's range end, the insertion
depth, the singularity; grey and an open end where the cap was reached first: the bound is
further). The shortest translation is named in the first panel's title.
"""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from cjik.exceptions import InvalidInputError
from cjik.experiments import style
from cjik.teleop.reach import CAP, PostureReach, Reach

_CAP_COLOUR = "0.72"


def _key(r: Reach) -> str:
    """The bound's legend entry: what a colour stands for."""
    b = r.bound
    if b.kind == "range_end":
        return f"{b.joint} range end"
    if b.kind == CAP:
        return "cap: no bound within it"
    return {"insertion_depth": "insertion depth margin", "singularity": "singularity"}.get(
        b.kind, r.reason
    )


def _panel(ax: Axes, rows: tuple[Reach, ...], colours: dict[str, str], unit: str) -> None:
    """One bar per reach, top to bottom in the order given, value and bound written on it."""
    scale = 1e3 if unit == "mm" else math.degrees(1.0)
    cap = max((r.cap for r in rows), default=1.0) * scale
    names = [("" if unit == "mm" else "about ") + r.direction.name for r in rows]
    y = list(range(len(rows)))[::-1]
    for yi, r in zip(y, rows, strict=True):
        value = r.reach * scale
        capped = r.bound.kind == CAP
        ax.barh(
            yi,
            value,
            height=0.7,
            color=colours[_key(r)],
            hatch="//" if capped else None,
            edgecolor="white" if capped else "none",
            linewidth=0.0,
        )
        shown = f"{value:.1f} mm" if unit == "mm" else f"{value:.1f}°"
        limit = f"{cap:g} mm" if unit == "mm" else f"{cap:g}°"
        text = f"≥ {limit}: no bound within the cap" if capped else f"{shown}  {r.reason}"
        inside = value > 0.55 * cap
        ax.text(
            value - 0.01 * cap if inside else value + 0.01 * cap,
            yi,
            text,
            va="center",
            ha="right" if inside else "left",
            fontsize=7,
            color="black",
            bbox={"facecolor": "white", "alpha": 0.75, "pad": 1.0, "lw": 0} if inside else None,
        )
    ax.set_yticks(y, names)
    ax.set_xlim(0.0, 1.02 * cap)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.grid(axis="y", visible=False)
    ax.set_xlabel(f"reach [{unit}]")


def reach_figure(result: PostureReach, title: str = "") -> Figure:
    """The chart of ``result`` (module docstring); make it inside
    :func:`cjik.experiments.style.context`."""
    translations, rotations = result.of("translation"), result.of("rotation")
    panels = [(rows, unit) for rows, unit in ((translations, "mm"), (rotations, "°")) if rows]
    colours: dict[str, str] = {}
    for r in result.reaches:  # a colour per bound, in the order they appear
        key = _key(r)
        if key not in colours:
            taken = sum(1 for k in colours if not k.startswith("cap"))
            colours[key] = _CAP_COLOUR if r.bound.kind == CAP else style.PALETTE[taken % 8]
    height = 0.9 + sum(0.32 * len(rows) + 0.55 for rows, _ in panels)
    fig = Figure(figsize=(style.WIDTH, height), layout="constrained")
    axes = fig.subplots(len(panels), 1, squeeze=False)[:, 0]
    for ax, (rows, unit) in zip(axes, panels, strict=True):
        _panel(ax, rows, colours, unit)
        low = min(rows, key=lambda r: r.reach)
        shown = f"{1e3 * low.reach:.1f} mm" if unit == "mm" else f"{math.degrees(low.reach):.1f}°"
        what = "translation (world axes)" if unit == "mm" else "rotation (about world axes)"
        ax.set_title(f"{what}: smallest {shown} ({low.direction.name})", loc="left")
    fig.legend(
        handles=[Patch(color=c, label=k) for k, c in colours.items()],
        loc="outside lower center",
        ncols=min(4, len(colours)),
        fontsize=7,
    )
    s = result.settings
    fig.suptitle(
        (f"{title}\n" if title else "")
        + f"until the arm stops: constant command {1e3 * s.linear_speed:g} mm/s, "
        f"{s.angular_speed:g} rad/s, the insertion constraint held",
        fontsize=8.5,
    )
    return fig


def plot_reach(result: PostureReach, path: str | Path, title: str = "") -> Path:
    """Write the chart of ``result`` as a PNG at ``path`` (its folder made if needed)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with style.context():
            reach_figure(result, title).savefig(path, dpi=style.DPI)
    except OSError as exc:
        raise InvalidInputError(f"cannot write the figure {path}: {exc.strerror}") from exc
    return path
