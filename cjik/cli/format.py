"""The tables of the command line: numbers, the metric rows and the run / compare layouts.

:func:`format_run` shows one run (after 2 s and whole run, with the paper's figures),
:func:`format_compare` solvers side by side; both read the summaries of
:func:`cjik.experiments.metrics.compute`, and end with the checks and, for a supervised
run, the supervisor's line. :func:`format_teleop` shows a teleoperation run: the whole
run against the operator's bar (not the paper's figures), its checks, and what slowed or
stopped the arm. :func:`failed_checks` is the one line of the checks that failed (``cjik
run`` / ``compare`` / ``teleop`` / ``replay`` then exit with status 3).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any


def _f(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return f"{value:.{digits}g}"


def _pair(values: Sequence[float], digits: int = 2) -> str:
    return "/".join(_f(v, digits) for v in values)


def _with_joint(value: float, joint: str, digits: int = 4) -> str:
    return f"{_f(value, digits)} {joint}"


def _contacts(c: dict[str, Any]) -> str:
    return f"{c['samples_with_contact']} / {c['physics_steps_with_contact']}"


def _promise(summary: dict[str, Any]) -> str:
    """The residual of what the solver promised: c(q + θ̇T) = g [m] in the discrete-time
    form, A θ̇ = −k c [m/s] at the velocity level."""
    solver = summary["solver"]
    discrete = solver.get("max_discrete_residual")
    if discrete is not None and math.isfinite(discrete):
        return f"{_f(discrete, 3)} m (c(q⁺))"
    return f"{_f(solver['max_constraint_residual'], 3)} m/s (Aθ̇)"


def _statuses(summary: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in summary["solver"]["statuses"].items())


@dataclass(frozen=True)
class _Row:
    """One metric of the tables: a label, how to read it from a summary, the paper's figure.

    ``window`` is the summary ``cjik compare`` shows (the paper reports tracking after
    convergence, so those rows use ``after_2s``); ``cjik run`` shows both.
    """

    label: str
    read: Callable[[dict[str, Any]], str]
    paper: str = ""
    window: str = "whole_run"


_ROWS = (
    _Row("position error max [mm]", lambda s: _f(s["position_error_mm"]["max_abs"]),
         "≤ 0.4 (paper)", "after_2s"),
    _Row("orientation error ZYZ max [deg]", lambda s: _f(s["orientation_error_deg"]["max_abs_zyz"]),
         "< 0.01 (paper)", "after_2s"),
    _Row("orientation error angle max [deg]", lambda s: _f(s["orientation_error_deg"]["max_angle"]),
         "", "after_2s"),
    _Row("lateral speed at F_r max [mm/s]", lambda s: _f(s["lateral_speed_mm_s"]["max_abs"]),
         "≤ 4 (paper)", "after_2s"),
    _Row("  of the link's point in the opening",
         lambda s: _f(s["lateral_speed_mm_s"]["max_abs_at_opening"]), "", "after_2s"),
    _Row("lateral speed mean V_x/V_y [mm/s]", lambda s: _pair(s["lateral_speed_mm_s"]["mean_xy"]),
         "≈ 0 (paper)", "after_2s"),
    _Row("axis distance max [mm]", lambda s: _f(s["axis_distance_mm"]["max"]), "≤ 0.1 (our bar)"),
    _Row("flipper speed max [deg/s]", lambda s: _f(s["speed_limits"]["max_flipper_deg_s"]),
         "≤ 45 (limit)"),
    _Row("arm joint speed max [deg/s]", lambda s: _f(s["speed_limits"]["max_joint_deg_s"])),
    _Row("speed-limit use max [%]", lambda s: _with_joint(
        100 * s["speed_limits"]["max_use"], s["speed_limits"]["max_use_joint"]), "≤ 100"),
    _Row("samples over a speed limit", lambda s: _f(s["speed_limits"]["samples_over_limit"]), "0"),
    _Row("range margin min [% of range]",
         lambda s: _with_joint(100 * s["range_margin"]["min"], s["range_margin"]["min_joint"], 3),
         "> 0"),
    _Row("contacts (samples / physics steps)", lambda s: _contacts(s["contacts"]), "0 (our bar)"),
    _Row("clearance min [mm]", lambda s: _f(s["contacts"]["min_clearance_mm"], 3), "> 0"),
    _Row("solver's promise residual max", _promise, "c(q⁺): ≤ 5e-08 m (default tol)"),
    _Row("solve time mean / max [ms]",
         lambda s: f"{_f(s['solve_time_ms']['mean'], 3)} / {_f(s['solve_time_ms']['max'], 3)}"),
    _Row("solver statuses", _statuses),
)  # fmt: skip


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(r: Sequence[str]) -> str:
        return "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()

    return "\n".join([line(header), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


_VERDICT = {True: "ok", False: "FAIL", None: "n/a"}


def _checks_line(m: dict[str, Any]) -> str:
    return "checks: " + ", ".join(
        f"{name} {_VERDICT[row['ok']]}" for name, row in m["checks"].items()
    )


def _failed(m: dict[str, Any]) -> list[str]:
    """The checks of one run that failed, each ``name value > bound``."""
    return [
        f"{name} {_f(row['value'])} > {_f(row['bound'])}"
        + (f" ({row['detail']})" if row.get("detail") else "")
        for name, row in m["checks"].items()
        if row["ok"] is False
    ]


def failed_checks(results: dict[str, dict[str, Any]]) -> str | None:
    """``checks failed: a 0.2 > 0.1, b 3 > 0`` (prefixed by the solver's name when
    ``results`` holds more than one run, runs separated by ``;``), or None: none failed.
    ``results``: metrics by solver name (one entry for ``cjik run``)."""
    failed = {name: _failed(m) for name, m in results.items()}
    parts = [
        (f"{name}: " if len(results) > 1 else "") + ", ".join(rows)
        for name, rows in failed.items()
        if rows
    ]
    return "checks failed: " + "; ".join(parts) if parts else None


def supervisor_line(m: dict[str, Any]) -> str | None:
    """``supervisor: 17 warnings, no stop`` or ``supervisor: 2 warnings, stop:
    axis_distance at 12.3 s``; None for a run without the supervisor."""
    sup = m.get("supervisor") or {}
    if not sup.get("enabled"):
        return None
    n = sup["warnings"]
    stop = f"stop: {sup['stop_rule']} at {sup['stop_time_s']:g} s" if sup["stopped"] else "no stop"
    return f"supervisor: {n} warning{'' if n == 1 else 's'}, {stop}"


def sensing_line(m: dict[str, Any]) -> str | None:
    """``contact sensing: 1 detection (first at 2.909 s, 1 ms after the first contact), 0
    false, reaction holding, opening moved 2.00 mm`` (and how a re-registration ended); None
    for a run without sensing."""
    s = m.get("sensing") or {}
    if not s.get("enabled"):
        return None
    n = s["detections"]
    first = ""
    if n:
        delay = s["detection_delay_s"]
        after = f", {1e3 * delay:.0f} ms after the first contact" if math.isfinite(delay) else ""
        first = f" (first at {s['first_detection_s']:.3f} s{after})"
    reaction = f", reaction {s['reaction_state']}" if s.get("reaction_state") else ""
    outcome = f"; {s['reaction_outcome']}" if s.get("reaction_outcome") else ""
    return (
        f"contact sensing: {n} detection{'' if n == 1 else 's'}{first}, "
        f"{s['false_detections']} false{reaction}, opening moved {s['opening_moved_mm']:.2f} mm"
        f"{outcome}"
    )


def format_run(m: dict[str, Any]) -> str:
    """One run's metrics: after 2 s and whole run, with the paper's figures."""
    head = (
        f"{m['task']} — solver {m['solver']}, {m['mode']}, {m['rate_hz']:g} Hz, "
        f"{m['duration_s']:g} s ({m['whole_run']['samples']} samples)"
    )
    rows = [(r.label, r.read(m["after_2s"]), r.read(m["whole_run"]), r.paper) for r in _ROWS]
    table = _table(("metric", "after 2 s", "whole run", "paper / bar"), rows)
    lines = [head, table, _checks_line(m), supervisor_line(m), sensing_line(m)]
    return "\n".join(line for line in lines if line is not None)


def format_compare(task: str, results: dict[str, dict[str, Any]]) -> str:
    """Solvers side by side: tracking after 2 s (the paper's window), the rest whole run."""
    names = list(results)
    rows = [
        (
            r.label
            + (" (t ≥ 2 s)" if r.window == "after_2s" and not r.label.startswith(" ") else ""),
            *(r.read(results[n][r.window]) for n in names),
            r.paper,
        )
        for r in _ROWS
    ]
    first = results[names[0]]
    head = f"{task} — {first['mode']}, {first['rate_hz']:g} Hz, {first['duration_s']:g} s"
    checks = [f"{n}: {_checks_line(results[n])}" for n in names]
    supervised = [f"{n}: {line}" for n in names if (line := supervisor_line(results[n]))]
    return "\n".join([head, _table(("metric", *names, "paper / bar"), rows), *checks, *supervised])


def _check_value(name: str) -> Callable[[dict[str, Any]], str]:
    return lambda m: _f(m["checks"][name]["value"])


def _skipped(m: dict[str, Any]) -> str:
    """The solver statuses, the steps without a solve ("skipped") by controller state."""
    text = _statuses(m["whole_run"])
    by_state = m["teleop"]["skipped"]
    if by_state:
        text += " (no solve: " + ", ".join(f"{k} {v}" for k, v in by_state.items()) + ")"
    return text


#: a teleoperation run's rows: (label, read the metrics, the operator's bar)
_TELEOP_ROWS: tuple[tuple[str, Callable[[dict[str, Any]], str], str], ...] = (
    ("axis distance max [mm]", lambda m: _f(m["whole_run"]["axis_distance_mm"]["max"]),
     "≤ 0.1 (our bar)"),
    ("contacts (samples / physics steps)", lambda m: _contacts(m["whole_run"]["contacts"]),
     "0 (our bar)"),
    ("clearance min [mm]", lambda m: _f(m["whole_run"]["contacts"]["min_clearance_mm"], 3), "> 0"),
    ("speed-limit use max [%] (commanded)", lambda m: _with_joint(
        100 * m["whole_run"]["speed_limits"]["max_use"],
        m["whole_run"]["speed_limits"]["max_use_joint"]), "≤ 100"),
    ("flipper command max [deg/s]", _check_value("flipper_command_deg_s"), "≤ 45 (limit)"),
    ("flipper speed measured max [deg/s]",
     lambda m: _f(m["whole_run"]["speed_limits"]["max_flipper_deg_s"]),
     "(the servo's response: not checked)"),
    ("arm joint speed max [deg/s]", lambda m: _f(m["whole_run"]["speed_limits"]["max_joint_deg_s"]),
     ""),
    ("range margin min [% of range]", lambda m: _with_joint(
        100 * m["whole_run"]["range_margin"]["min"],
        m["whole_run"]["range_margin"]["min_joint"], 3), "> 0"),
    ("lateral speed at F_r max [mm/s]",
     lambda m: _f(m["whole_run"]["lateral_speed_mm_s"]["max_abs"]), ""),
    ("  of the link's point in the opening",
     lambda m: _f(m["whole_run"]["lateral_speed_mm_s"]["max_abs_at_opening"]), ""),
    ("reference − tool max [mm]", lambda m: _f(m["whole_run"]["position_error_mm"]["max_norm"]),
     ""),
    ("reference − tool angle max [deg]",
     lambda m: _f(m["whole_run"]["orientation_error_deg"]["max_angle"]), ""),
    ("solver's promise residual max", lambda m: _promise(m["whole_run"]),
     "c(q⁺): ≤ 5e-08 m (default tol)"),
    ("solve time mean / max [ms]", lambda m: (
        f"{_f(m['whole_run']['solve_time_ms']['mean'], 3)} / "
        f"{_f(m['whole_run']['solve_time_ms']['max'], 3)}"), ""),
    ("solver statuses", _skipped, ""),
)  # fmt: skip


def limits_lines(teleop: dict[str, Any]) -> list[str]:
    """What slowed or stopped the arm, one line each (simulated time), or one line saying
    nothing did."""
    from cjik.teleop.reasons import describe

    limits = teleop["limits"]
    if not limits:
        return ["slowed or stopped by: nothing (the arm followed freely)"]
    lines = ["slowed or stopped by (simulated time):"]
    lines += [f"  {describe(_numbers(entry))}" for entry in limits]
    if teleop["active_at_end"]:
        lines.append(f"at the end: {', '.join(teleop['active_at_end'])}")
    return lines


def _numbers(entry: dict[str, Any]) -> dict[str, Any]:
    """A JSON-ready entry with its nulls back as NaN (for the sentences)."""
    return {k: (math.nan if v is None else v) for k, v in entry.items()}


def format_teleop(m: dict[str, Any]) -> str:
    """A teleoperation run (metrics with its ``teleop`` summary and the operator's checks):
    the whole run against the operator's bar, the checks, the supervisor, and what slowed
    or stopped the arm, when and for how long."""
    tel = m["teleop"]
    head = (
        f"{m['task']} — teleop, solver {m['solver']}, {m['mode']}, {m['rate_hz']:g} Hz, "
        f"{m['duration_s']:g} s ({m['whole_run']['samples']} samples)"
    )
    rows = [(label, read(m), bar) for label, read, bar in _TELEOP_ROWS]
    steps = ", ".join(f"{k} {v}" for k, v in tel["states"].items())
    moved, commanded = tel["moved_mm"], tel["commanded_mm"]
    share = f" ({100 * moved / commanded:.0f} %)" if commanded else ""
    lines = [
        head,
        _table(("metric", "whole run", "operator's bar"), rows),
        _checks_line(m),
        supervisor_line(m),
        sensing_line(m),
        f"teleop: {tel['readings']} readings, {len(tel['rejected_commands'])} rejected "
        f"command(s); steps: {steps}",
        f"the tool moved {_f(moved, 3)} mm of the {_f(commanded, 3)} mm commanded{share}",
        *limits_lines(tel),
    ]
    return "\n".join(line for line in lines if line is not None)
