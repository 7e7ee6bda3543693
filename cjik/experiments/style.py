"""One look for cjik's figures: the CLI's PNGs (:mod:`cjik.experiments.plots`) and the notebooks.

- sizes for a printed page (:data:`WIDTH`, :data:`PANEL_HEIGHT`, :data:`DPI`) and the
  matplotlib settings :data:`RC` (use :func:`context`, or ``plt.rcParams.update(RC)``);
- a colour per solver (:func:`solver_style`, :func:`draw_solvers`) and, whatever the
  colour, a line style per drawing order (a wide pale band first, then dashes, then a thin
  line with circles on top) so that series that coincide stay visible one through the other;
- :func:`coincident_groups` and :func:`identical_label`: which series are the same up to a
  relative tolerance, said in the legend ("cj = qp (identical to 2e-6 of the peak)");
- :func:`log_axis` and :func:`floored`: a log axis whose values below a stated floor are
  drawn at the floor (instead of a symlog axis, whose linear part puts a kink wherever a
  curve crosses its threshold), with the legend entry that says so;
- :func:`bound`: a reported bound (the paper's, a drive's limit) as a line where it is in
  view of the data and as a legend note where drawing it would flatten the data;
- :func:`legend_outside`: legends to the right of the axes, never on the data.

Everything works on matplotlib's object API (no pyplot), so the Agg-only CLI and an
inline notebook share it.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence

from cjik.optional import require

require("matplotlib", "sim", "cjik.experiments.style (the figures)")

import matplotlib as mpl  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import ticker  # noqa: E402
from matplotlib.artist import Artist  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.rcsetup import cycler  # noqa: E402

WIDTH = 6.8  #: [in] a figure's width: a page's text width with the legend column
PANEL_HEIGHT = 2.5  #: [in] the height of one panel
DPI = 200  #: of the saved PNGs (1360 px wide: sharp when printed at the text width)

#: Okabe & Ito's colour-blind-safe palette (black last), for components and joints.
PALETTE = (
    "#0072B2",  # blue
    "#D55E00",  # vermillion
    "#009E73",  # bluish green
    "#CC79A7",  # reddish purple
    "#E69F00",  # orange
    "#56B4E9",  # sky blue
    "#8C6D1F",  # brown (for an 8th series; Okabe-Ito's yellow does not print)
    "#000000",
)
#: A fixed colour per built-in solver, so that a solver looks the same in every figure.
SOLVER_COLOURS = {"cj": PALETTE[0], "cj-paper": PALETTE[1], "qp": PALETTE[2]}

#: Line styles by drawing order: each later one narrower and broken, so that series drawn
#: over each other (solvers that give the same motion) all stay visible.
LAYERS = (
    {"ls": "-", "lw": 4.0, "alpha": 0.45},  # a wide pale band
    {"ls": (0, (5.0, 2.0)), "lw": 1.6},
    {"ls": "-", "lw": 0.9, "marker": "o", "ms": 3.0, "mfc": "none", "markevery": 0.03},
    {"ls": (0, (1.0, 1.2)), "lw": 1.3, "dash_capstyle": "round"},
)
BOUND_STYLE = {"color": "k", "ls": "--", "lw": 0.9}  #: a reported bound or bar
FLOOR_STYLE = {"color": "0.5", "ls": ":", "lw": 0.8}  #: the floor of a log axis
IN_VIEW = 2.0  #: a bound is drawn when it is at most this many times the data's peak
IDENTICAL_RTOL = 1e-5  #: series closer than this (relative to their peak) are "identical"
FLOOR_MM = 1e-6  #: [mm] (or mm/s) floor of the log axes of distances and speeds

RC = {
    "font.size": 9,
    "figure.titlesize": 10,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "lines.linewidth": 1.4,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.5,
    "axes.prop_cycle": cycler(color=PALETTE),
    "legend.frameon": False,
    "savefig.dpi": DPI,
}


@contextlib.contextmanager
def context() -> Iterator[None]:
    """matplotlib's settings :data:`RC` for the figures made (and saved) inside."""
    with mpl.rc_context(RC):
        yield


def figure(
    rows: int = 1, title: str = "", *, height: float = PANEL_HEIGHT
) -> tuple[Figure, list[Axes]]:
    """A figure of ``rows`` panels over a shared time axis (the last labelled t [s])."""
    fig = Figure(figsize=(WIDTH, 0.5 + height * rows), layout="constrained")
    axes = list(np.atleast_1d(fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]))
    if title:
        fig.suptitle(title)
    axes[-1].set_xlabel("t [s]")
    return fig, axes


def solver_style(name: str, order: int) -> dict[str, object]:
    """Colour (fixed per solver) and line style (by drawing ``order``) of a solver's line."""
    colour = SOLVER_COLOURS.get(name, PALETTE[(3 + order) % len(PALETTE)])
    return {"color": colour, "zorder": 2 + order, **LAYERS[order % len(LAYERS)]}


def draw_solvers(
    ax: Axes,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    floor: float | None = None,
    labelled: bool = True,
) -> None:
    """One line per solver, ``{name: (t, y)}`` in drawing order, in :func:`solver_style`
    (``y`` :func:`floored` at ``floor`` for a :func:`log_axis`; ``labelled``: in the legend)."""
    for order, (name, (t, values)) in enumerate(curves.items()):
        y = values if floor is None else floored(values, floor)
        label = name if labelled else f"_{name}"
        ax.plot(t, y, label=label, **solver_style(name, order))


def relative_difference(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> float:
    """The largest |a − b| over each pair of curves, relative to the pair's peak |a|, |b|
    (the worst pair; 0 for curves equal to the bit, inf where the shapes differ)."""
    if len(a) != len(b):
        return math.inf
    worst = 0.0
    for first, second in zip(a, b, strict=True):
        x, y = np.asarray(first, dtype=float), np.asarray(second, dtype=float)
        if x.shape != y.shape or not np.array_equal(np.isnan(x), np.isnan(y)):
            return math.inf
        peak = float(np.nanmax(np.abs(np.concatenate([x.ravel(), y.ravel()])), initial=0.0))
        diff = float(np.nanmax(np.abs(x - y), initial=0.0))
        if diff > 0.0:
            worst = max(worst, diff / peak)
    return worst


def coincident_groups(
    curves: Mapping[str, Sequence[np.ndarray]], rtol: float = IDENTICAL_RTOL
) -> list[tuple[list[str], float]]:
    """Groups (in ``curves``' order) of names whose curves agree to ``rtol`` of their peak,
    each with the largest relative difference within it; only groups of two or more."""
    groups: list[tuple[list[str], float]] = []
    for name, values in curves.items():
        for members, _ in groups:
            if relative_difference(curves[members[0]], values) <= rtol:
                members.append(name)
                break
        else:
            groups.append(([name], 0.0))
    out = []
    for members, _ in groups:
        if len(members) > 1:
            worst = max(relative_difference(curves[members[0]], curves[m]) for m in members[1:])
            out.append((members, worst))
    return out


def short(x: float) -> str:
    """x as %g without the exponent's padding: 1e-6, not 1e-06."""
    return f"{x:g}".replace("e-0", "e-").replace("e+0", "e").replace("e+", "e")


def identical_label(names: Sequence[str], rel: float) -> str:
    """The names joined by " = " and, on a second line, "(identical to 2e-6 of the peak)":
    their largest relative difference rounded up to one digit ("(identical)" on the same
    line when they are equal to the bit)."""
    if rel <= 0.0:
        return f"{' = '.join(names)} (identical)"
    exponent = math.floor(math.log10(rel))
    digit = math.ceil(rel / 10.0**exponent - 1e-9)
    if digit >= 10:
        digit, exponent = 1, exponent + 1
    return f"{' = '.join(names)}\n(identical to {short(digit * 10.0**exponent)} of the peak)"


def blank() -> Artist:
    """A legend handle that draws nothing (for a note in the legend)."""
    return Line2D([], [], ls="none")


def floored(values: np.ndarray, floor: float = FLOOR_MM) -> np.ndarray:
    """``values`` with those below ``floor`` raised to it (NaN kept), for :func:`log_axis`."""
    values = np.asarray(values, dtype=float)
    return np.where(np.isnan(values), np.nan, np.maximum(values, floor))


def log_axis(
    ax: Axes, values: Sequence[np.ndarray], floor: float = FLOOR_MM, unit: str = "mm"
) -> list[tuple[Artist, str]]:
    """Make ``ax``'s y axis logarithmic for ``values``, the curves it shows (drawn with
    :func:`floored`; call it once they are drawn). If some value is below ``floor`` (zero,
    say), the axis goes down to the floor, which is drawn, and the returned legend entry
    says so; else the axis is scaled to the data (to the decades around it where it spans
    less than one, so that the ticks are decades) and there is no entry."""
    ax.set_yscale("log")
    data = np.concatenate([np.ravel(np.asarray(v, dtype=float)) for v in values] or [np.zeros(0)])
    data = data[np.isfinite(data)]
    if not np.any(data < floor):
        if data.size and data.max() < 10.0 * data.min():
            low = math.floor(math.log10(data.min()))
            ax.set_ylim(10.0**low, 10.0 ** max(low + 1, math.ceil(math.log10(data.max()))))
        return []
    ax.axhline(floor, **FLOOR_STYLE)  # (in the autoscaled view, as the floored values are)
    value = f"{short(floor)} {unit}".strip()
    return [(Line2D([], [], **FLOOR_STYLE), f"floor: values < {value}\ndrawn at {value}")]


def plain_log_ticks(ax: Axes) -> None:
    """Tick labels of a log y axis as plain numbers (50, not 5×10¹): for an axis that spans
    a decade or two (a condition number), where the labels are mostly in-decade ones."""
    ax.yaxis.set_major_formatter(ticker.LogFormatter(labelOnlyBase=False))
    ax.yaxis.set_minor_formatter(
        ticker.LogFormatter(labelOnlyBase=False, minor_thresholds=(1, 0.5))
    )


def bound(
    ax: Axes,
    value: float,
    label: str,
    peak: float,
    *,
    symmetric: bool = True,
    always: bool = False,
    **line: object,
) -> tuple[Artist, str]:
    """A reported bound ``label`` (with its value and unit: "paper: ±0.4 mm"), drawn at
    ``value`` (and −``value`` when ``symmetric``) where it is in view of the data (at most
    :data:`IN_VIEW` × ``peak``, or ``always``), else only named in the legend as off scale,
    so that the axis stays scaled to the data. Returns its legend entry; ``line``
    overrides :data:`BOUND_STYLE`."""
    shown = always or not (math.isfinite(peak) and peak > 0.0) or value <= IN_VIEW * peak
    if not shown:
        return blank(), f"{label} (off scale)"
    style = {**BOUND_STYLE, **line}
    ax.axhline(value, **style)
    if symmetric:
        ax.axhline(-value, **style)
    return Line2D([], [], **style), label


def converging(ax: Axes, start: float, until: float) -> tuple[Artist, str]:
    """Shade ``start`` ≤ t < ``until``: the samples that after-convergence maxima leave out."""
    patch = ax.axvspan(start, until, color="0.92", zorder=0, lw=0)
    return patch, f"t < {until:g} s: not in the\nt ≥ {until:g} s maxima"


def legend_outside(ax: Axes, extra: Sequence[tuple[Artist, str]] = ()) -> None:
    """``ax``'s labelled lines plus ``extra`` entries in a legend right of the axes."""
    handles, labels = ax.get_legend_handles_labels()
    for handle, label in extra:
        handles.append(handle)
        labels.append(label)
    if handles:
        ax.legend(
            handles,
            labels,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            borderaxespad=0.0,
        )
