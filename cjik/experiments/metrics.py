r"""Metrics of a closed-loop run, computed from MuJoCo's state (not the controller's model).

Everything here starts from a :class:`cjik.sim.loop.RunLog` (or its ``trajectory.npz``):
the simulated MJCF text is compiled again and each logged true state (q, q̇) is put
into MuJoCo, so the numbers are MuJoCo's, independent of Pinocchio and the solver.

Per sample (the control instants):

- position error e_p = p_d − p of the end-effector site, world axes [mm] (paper Fig. 6);
- orientation error [deg]: the rotation angle of R^T R_d, and ZYZ Euler angles as in
  the paper's Fig. 7. The ZYZ angles *of* R^T R_d are singular at the identity (β = 0:
  only α + γ is defined, so a tiny error has α = −γ = ±90°), so Fig. 7's "error in ZYZ
  Euler angles" is read as the difference of the ZYZ angles of R_d and R, wrapped to
  (−180°, 180°] — well defined while R stays away from β = 0 (β ≈ 87° at ``home``);
- lateral velocity [V_x, V_y] of the insertion point F_r in F_r's axes [mm/s]
  (paper Fig. 8): R_r^T J_p(F_r) q̇ with MuJoCo's point Jacobian ``mj_jac``;
  and, for reference, the lateral velocity of the link's point that sits in the opening
  now (the axis point closest to o; it differs from F_r's by ω × (o − p_r) once the link
  has slid along its axis, DESIGN trap 4);
- distance of the opening's centre o from the link axis (F_r's z axis through p_r):
  |[e_x e_y]^T R_r^T (o − p_r)| [mm];
- joint commands (paper Fig. 9) and the flipper command [°/s] (Fig. 10): the mean α̇ over
  the control period T that the commanded ḣ asks for, [arccos((h + ḣ T)/l_f) − α] / T
  (eq. 4; eq. 5's −ḣ / (l_f sin α) is its T → 0 limit, unbounded at α = 0); the use of
  each joint's speed bound, θ̇_cmd,i / θ̇_max,i (the flipper height's bounds are those of
  a step, :meth:`cjik.Flipper.height_step_bounds` over T at the height the flipper
  encoders read, l_f cos α — the flippers' own angle, where a slip or a wrong l_f puts
  the chassis elsewhere — so a command on the bound reads 100 %);
- the flipper's speed [°/s]: |Δα| / T over each control period of the simulated h
  (α = arccos(h / l_f), :func:`cjik.limits.mean_flipper_speed`): what the drives did,
  whatever was commanded; its maximum is checked against the flipper's limit (45 °/s);
- the smallest distance of every ranged joint from its range ends, as a fraction of
  the range;
- robot–structure contacts (``mj_collision``) and clearance (``mj_geomDistance``) [mm];
- the true clearance [mm]: MuJoCo's smallest distance of the robot's geoms from the
  opening's plate (``mj_geomDistance`` to the plate's boxes: the rim), beside the
  controller's model of it (the log's ``model_clearance``: its robot, its measured q, its
  believed opening, :class:`cjik.constraints.clearance.Clearance`); their difference is
  the model error (faults the encoders cannot see: flipper slip, a wrong link length, an
  opening registered off);
- solve time [ms].

Contact forces come from the run, not from the samples: per control period the loop logs
the largest sum of the robot–structure contacts' normal forces over its physics steps
(``mj_contactForce``) and the longest run of consecutive physics steps in contact; the
summaries' ``contacts.max_force_n`` and ``contacts.longest_contact_s`` are their maxima
(NaN force in kinematic mode, which has no dynamics).

Summaries: ``after_2s`` (t ≥ 2 s, once the loop has converged, as the paper reports)
and ``whole_run``; ``checks`` compares them with the paper's figures and our own bar;
``supervisor`` says whether the supervisor (:mod:`cjik.safety.supervisor`) stopped the arm,
which rule fired and when, and when the first contact came (if any); ``faults`` names
the injected faults. Samples where the controller did not solve (a non-finite reading
the supervisor kept from the solver) have NaN desired poses; summaries skip them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cjik.optional import require

require("mujoco", "sim", "cjik.experiments.metrics")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from cjik.control.pose import rotation_angle  # noqa: E402
from cjik.limits import mean_flipper_speed  # noqa: E402
from cjik.model.flippers import Flipper  # noqa: E402
from cjik.sim.log import RunLog  # noqa: E402
from cjik.sim.scene import DISTMAX, ContactMonitor  # noqa: E402

CONVERGED_AFTER = 2.0  # [s] the paper's numbers are "after convergence"

#: The paper's reported figures (§4) and our own bar for the opening (DESIGN trap 3).
PAPER = {
    "position_error_mm": 0.4,
    "orientation_error_deg": 0.01,
    "lateral_speed_mm_s": 4.0,
    "flipper_speed_deg_s": 45.0,
}
OUR_BAR = {"axis_distance_mm": 0.1, "contacts": 0}


def zyz_euler(R: np.ndarray) -> np.ndarray:
    r"""ZYZ Euler angles (α, β, γ) [rad] with R = R_z(α) R_y(β) R_z(γ), β ∈ [0, π].

    At the singular β = 0 (R = R_z(α + γ)) and β = π (R = R_y(π) R_z(γ − α)) α is set
    to 0 and γ carries the z rotation.
    """
    s = math.hypot(R[0, 2], R[1, 2])
    beta = math.atan2(s, R[2, 2])
    if s > 1e-12:
        return np.array([math.atan2(R[1, 2], R[0, 2]), beta, math.atan2(R[2, 1], -R[2, 0])])
    if R[2, 2] > 0:
        return np.array([0.0, beta, math.atan2(R[1, 0], R[0, 0])])
    return np.array([0.0, beta, math.atan2(R[1, 0], R[1, 1])])


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π]."""
    return -((-np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi)


@dataclass
class Series:
    """Per-sample metrics (N samples; units in the names)."""

    t: np.ndarray
    position_error_mm: np.ndarray  # (N, 3) p_d − p, world axes
    orientation_zyz_deg: np.ndarray  # (N, 3) ZYZ(R_d) − ZYZ(R), wrapped
    orientation_angle_deg: np.ndarray  # (N,) angle of R^T R_d
    lateral_velocity_mm_s: np.ndarray  # (N, 2) V_x, V_y of F_r in F_r
    axial_velocity_mm_s: np.ndarray  # (N,) V_z of F_r (sliding along the link)
    opening_lateral_velocity_mm_s: np.ndarray  # (N, 2) of the link's point in the opening, F_r axes
    axis_distance_mm: np.ndarray  # (N,)
    joint_command_deg_s: np.ndarray  # (N, nv) commands, °/s (flipper height column: mm/s)
    flipper_command_deg_s: np.ndarray  # (N,) α̇ commanded: the mean over the period
    flipper_speed_deg_s: np.ndarray  # (N,) |mean α̇| of the simulated h over the period after k
    speed_use: np.ndarray  # (N, nv) θ̇_cmd / its bound (upper or lower), ≥ 0
    range_margin: np.ndarray  # (N, nv) distance to the nearer range end / range (NaN: unbounded)
    contacts: np.ndarray  # (N,) robot–structure contacts at the sample
    clearance_mm: np.ndarray  # (N,)
    solve_time_ms: np.ndarray  # (N,)
    true_clearance_mm: np.ndarray  # (N,) MuJoCo: robot geoms to the plate (≤ DISTMAX)
    true_clearance_pair: list[tuple[str, str]]  # (N,) the robot geom and plate geom of each
    model_clearance_mm: np.ndarray  # (N,) the controller's model (NaN where not logged)


def series(log: RunLog, model: mujoco.MjModel | None = None) -> Series:
    """Per-sample metrics of ``log`` from MuJoCo (the model compiled from ``log.scene``)."""
    model = mujoco.MjModel.from_xml_string(log.scene) if model is None else model
    data = mujoco.MjData(model)
    monitor = ContactMonitor(model)
    site = model.site(log.ee_site).id
    body = model.body(log.insertion_body).id
    n, nv = log.q.shape
    idx = np.array([model.joint(name).qposadr[0] for name in log.joint_names])

    pos_err = np.zeros((n, 3))
    zyz = np.zeros((n, 3))
    angle = np.zeros(n)
    v_r = np.zeros((n, 3))
    v_o = np.zeros((n, 2))
    axis = np.zeros(n)
    contacts = np.zeros(n, dtype=int)
    clearance = np.zeros(n)
    rim = np.zeros(n)
    rim_pair: list[tuple[str, str]] = []
    jacp = np.zeros((3, model.nv))
    for k in range(n):
        data.qpos[idx] = log.q[k]
        data.qvel[idx] = log.qdot[k]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_collision(model, data)
        p = data.site_xpos[site]
        R = data.site_xmat[site].reshape(3, 3)
        R_d = log.R_des[k]
        pos_err[k] = log.p_des[k] - p
        if np.all(np.isfinite(R_d)):
            zyz[k] = wrap_angle(zyz_euler(R_d) - zyz_euler(R))
            angle[k] = rotation_angle(R, R_d)
        else:  # no solve at this sample: no desired pose
            zyz[k], angle[k] = np.nan, np.nan
        R_body = data.xmat[body].reshape(3, 3)
        R_r = R_body @ log.insertion_rotation
        p_r = data.xpos[body] + R_body @ log.insertion_point
        mujoco.mj_jac(model, data, jacp, None, p_r, body)
        v_r[k] = R_r.T @ (jacp @ data.qvel)
        d = R_r.T @ (log.opening_centre - p_r)  # o in F_r
        axis[k] = float(np.linalg.norm(d[:2]))
        mujoco.mj_jac(model, data, jacp, None, p_r + R_r[:, 2] * d[2], body)
        v_o[k] = (R_r.T @ (jacp @ data.qvel))[:2]
        contacts[k] = monitor.count(data)
        clearance[k] = monitor.clearance(data)[0]
        rim[k], pair = monitor.rim_clearance(data)
        rim_pair.append(pair)

    use, flipper_cmd = _speed_use(log)
    deg_s = np.degrees(log.qdot_cmd)
    if log.flipper_index >= 0:
        deg_s[:, log.flipper_index] = (
            1e3 * log.qdot_cmd[:, log.flipper_index]
        )  # height speed [mm/s]
    return Series(
        t=np.array(log.t),
        position_error_mm=1e3 * pos_err,
        orientation_zyz_deg=np.degrees(zyz),
        orientation_angle_deg=np.degrees(angle),
        lateral_velocity_mm_s=1e3 * v_r[:, :2],
        axial_velocity_mm_s=1e3 * v_r[:, 2],
        opening_lateral_velocity_mm_s=1e3 * v_o,
        axis_distance_mm=1e3 * axis,
        joint_command_deg_s=deg_s,
        flipper_command_deg_s=flipper_cmd,
        flipper_speed_deg_s=_flipper_speed(log),
        speed_use=use,
        range_margin=_range_margin(model, idx, log.q),
        contacts=contacts,
        clearance_mm=1e3 * clearance,
        solve_time_ms=1e3 * np.asarray(log.solve_time),
        true_clearance_mm=1e3 * rim,
        true_clearance_pair=rim_pair,
        model_clearance_mm=1e3 * _per_sample(log.model_clearance, n),
    )


def _per_sample(values: np.ndarray, n: int, fill: float = float("nan")) -> np.ndarray:
    """A logged per-sample array, or ``fill`` for a log written before it existed."""
    values = np.asarray(values, dtype=float)
    return values if values.shape == (n,) else np.full(n, fill)


def _log_flipper(log: RunLog) -> Flipper:
    """The controller's flipper, as logged (l_f and α̇_max; the angle range [0°, 90°])."""
    return Flipper(length=log.flipper_length, speed_limit=log.flipper_speed_limit)


def _speed_use(log: RunLog) -> tuple[np.ndarray, np.ndarray]:
    """θ̇_cmd / its bound per joint (upper for θ̇_cmd > 0, lower for θ̇_cmd < 0; inf past a
    zero bound), and the flipper command: the mean α̇ [°/s] over a control period that
    ḣ_cmd asks for (signed; a command past a range end reads the speed to the end)."""
    cmd = np.asarray(log.qdot_cmd, dtype=float)
    upper = np.tile(np.asarray(log.velocity_limits, dtype=float), (len(log.t), 1))
    lower = -upper
    flipper_rate = np.full(len(log.t), np.nan)
    i = log.flipper_index
    if i >= 0:
        flipper, period = _log_flipper(log), 1.0 / log.rate
        # the flippers' bounds are at their own angle: the height their encoders read (a
        # slip or a wrong l_f puts the chassis elsewhere); the true height for older logs
        read = np.asarray(log.height_read, dtype=float)
        heights = read if read.shape == (len(log.t),) and np.all(np.isfinite(read)) else log.q[:, i]
        for k, (h, h_dot) in enumerate(zip(heights, cmd[:, i], strict=True)):
            # the bounds the command had over the step (a height past a range end: the end's)
            lower[k, i], upper[k, i] = flipper.height_step_bounds(h, period)
            step = mean_flipper_speed(flipper, np.array([h, h + h_dot * period]), period)
            flipper_rate[k] = -math.copysign(step[0], h_dot)  # α grows as h falls
    with np.errstate(divide="ignore", invalid="ignore"):
        use = np.abs(cmd) / np.where(cmd >= 0, upper, -lower)
    use[cmd == 0] = 0.0  # no command uses no speed, even where its bound is zero
    return use, np.degrees(flipper_rate)


def _flipper_speed(log: RunLog) -> np.ndarray:
    """|mean α̇| [°/s] of the simulated flipper over the period after each sample, from the
    logged true (MuJoCo) heights (NaN at the last sample, and without a flipper)."""
    speed = np.full(len(log.t), np.nan)
    i = log.flipper_index
    if i >= 0 and len(log.t) > 1:
        speed[:-1] = mean_flipper_speed(_log_flipper(log), log.q[:, i], 1.0 / log.rate)
    return np.degrees(speed)


def _range_margin(model: mujoco.MjModel, idx: np.ndarray, q: np.ndarray) -> np.ndarray:
    margin = np.full(q.shape, np.nan)
    for col, adr in enumerate(idx):
        jid = int(np.flatnonzero(model.jnt_qposadr == adr)[0])
        if model.jnt_limited[jid]:
            lo, hi = model.jnt_range[jid]
            margin[:, col] = np.minimum(q[:, col] - lo, hi - q[:, col]) / (hi - lo)
    return margin


def _max(x: np.ndarray) -> float:
    return float(np.nanmax(x)) if np.size(x) and not np.all(np.isnan(x)) else float("nan")


def _min(x: np.ndarray) -> float:
    return float(np.nanmin(x)) if np.size(x) and not np.all(np.isnan(x)) else float("nan")


def _range_summary(margin: np.ndarray, names: tuple[str, ...]) -> dict[str, object]:
    ranged = [i for i in range(margin.shape[1]) if np.all(np.isfinite(margin[:, i]))]
    if not ranged or margin.shape[0] == 0:
        return {"min": float("nan"), "min_joint": ""}
    worst = min(ranged, key=lambda i: float(np.min(margin[:, i])))
    return {"min": float(np.min(margin[:, worst])), "min_joint": names[worst]}


def summarise(s: Series, log: RunLog, start: float = 0.0) -> dict[str, object]:
    """Summary over the samples with t ≥ start (a JSON-ready dict; units in the keys).

    A window without samples (a run shorter than ``start``) has NaN values and zero counts.
    """
    m = s.t >= start - 1e-12
    if not np.any(m):
        return {**_blank(summarise(s, log, float(s.t[0]))), "from_s": float(start)}
    names = log.joint_names
    use = s.speed_use[m]
    pos = np.abs(s.position_error_mm[m])
    lat = s.lateral_velocity_mm_s[m]
    over = use > 1.0 + 1e-9
    statuses, counts = np.unique(np.asarray(log.status)[m], return_counts=True)
    return {
        "from_s": float(start),
        "samples": int(np.count_nonzero(m)),
        "position_error_mm": {
            "max_abs": _max(pos),
            "max_abs_xyz": [_max(pos[:, i]) for i in range(3)],
            "max_norm": _max(np.linalg.norm(s.position_error_mm[m], axis=1)),
            "rms_norm": float(np.sqrt(np.nanmean(np.sum(s.position_error_mm[m] ** 2, axis=1)))),
        },
        "orientation_error_deg": {
            "max_abs_zyz": _max(np.abs(s.orientation_zyz_deg[m])),
            "max_abs_zyz_each": [_max(np.abs(s.orientation_zyz_deg[m][:, i])) for i in range(3)],
            "max_angle": _max(s.orientation_angle_deg[m]),
        },
        "lateral_speed_mm_s": {
            "max_abs": _max(np.abs(lat)),
            "max_abs_xy": [_max(np.abs(lat[:, 0])), _max(np.abs(lat[:, 1]))],
            "mean_xy": [float(np.mean(lat[:, 0])), float(np.mean(lat[:, 1]))],
            "max_axial_abs": _max(np.abs(s.axial_velocity_mm_s[m])),
            "max_abs_at_opening": _max(np.abs(s.opening_lateral_velocity_mm_s[m])),
        },
        "axis_distance_mm": {
            "max": _max(s.axis_distance_mm[m]),
            "final": float(s.axis_distance_mm[m][-1]),
        },
        "speed_limits": {
            "max_use": _max(use),
            "max_use_joint": names[int(np.nanargmax(np.nanmax(use, axis=0)))] if use.size else "",
            "max_use_each": {n: _max(use[:, i]) for i, n in enumerate(names)},
            "samples_over_limit": int(np.count_nonzero(np.any(over, axis=1))),
            "max_flipper_deg_s": _max(s.flipper_speed_deg_s[m]),  # of the simulated h
            "max_joint_deg_s": _max(
                np.abs(np.delete(s.joint_command_deg_s[m], log.flipper_index, axis=1))
            )
            if log.flipper_index >= 0
            else _max(np.abs(s.joint_command_deg_s[m])),
        },
        "range_margin": _range_summary(s.range_margin[m], names),
        "contacts": {
            "samples_with_contact": int(np.count_nonzero(s.contacts[m])),
            "physics_steps_with_contact": int(np.sum(np.asarray(log.contact_steps)[m])),
            "min_clearance_mm": float(np.min(s.clearance_mm[m])),
            **_contact_summary(s, log, m),
        },
        "true_clearance_mm": _clearance_summary(s, m),
        "solver": {
            "statuses": {str(k): int(v) for k, v in zip(statuses, counts, strict=True)},
            "max_constraint_residual": _max(np.asarray(log.constraint_residual)[m]),
            "max_discrete_residual": _max(np.asarray(log.discrete_residual)[m])
            if len(log.discrete_residual)
            else float("nan"),
        },
        "solve_time_ms": {
            "mean": float(np.mean(s.solve_time_ms[m])),
            "p99": float(np.percentile(s.solve_time_ms[m], 99)),
            "max": _max(s.solve_time_ms[m]),
        },
    }


def _contact_summary(s: Series, log: RunLog, m: np.ndarray) -> dict[str, float]:
    """The window's largest contact normal force [N] and longest contact [s], with the
    sample times of the periods where they came (NaN: no contact)."""
    n = len(s.t)
    force = _per_sample(log.contact_force, n, 0.0)[m]
    steps = _per_sample(log.contact_run, n, 0.0)[m]
    t = s.t[m]
    touched = np.nan_to_num(force) > 0.0
    longest = float(np.max(steps))
    return {
        "max_force_n": _max(force),
        "max_force_s": float(t[int(np.nanargmax(force))]) if np.any(touched) else float("nan"),
        "longest_contact_s": longest * float(log.timestep),
        "longest_contact_at_s": float(t[int(np.argmax(steps))]) if longest > 0 else float("nan"),
    }


def _clearance_summary(s: Series, m: np.ndarray) -> dict[str, object]:
    """MuJoCo's true clearance over the window (smallest, when, which geoms) beside the
    controller's model (its smallest, its value at MuJoCo's smallest) and their difference
    model − MuJoCo, where MuJoCo's is below its distmax and the model's is finite [mm]."""
    true, model, t = s.true_clearance_mm[m], s.model_clearance_mm[m], s.t[m]
    pairs = [p for p, keep in zip(s.true_clearance_pair, m, strict=True) if keep]
    if true.size == 0:
        return {
            "min": float("nan"), "min_s": float("nan"), "min_pair": ["", ""],
            "model_min": float("nan"), "model_min_s": float("nan"), "model_at_min": float("nan"),
            "model_error_at_min": float("nan"), "model_error_max_abs": float("nan"),
        }  # fmt: skip
    k = int(np.argmin(true))
    both = np.isfinite(model) & (true < 1e3 * DISTMAX)  # MuJoCo's reported as DISTMAX beyond
    error = model - true
    finite = np.isfinite(model)
    return {
        "min": float(true[k]),
        "min_s": float(t[k]),
        "min_pair": list(pairs[k]),
        "model_min": _min(model),
        "model_min_s": float(t[int(np.nanargmin(model))]) if np.any(finite) else float("nan"),
        "model_at_min": float(model[k]),
        "model_error_at_min": float(error[k]) if both[k] else float("nan"),
        "model_error_max_abs": _max(np.abs(error[both])) if np.any(both) else float("nan"),
    }


def _blank(value: object) -> object:
    """The same structure with NaN numbers, zero counts and empty names."""
    if isinstance(value, dict):
        return {k: _blank(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_blank(v) for v in value]
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return 0
    if isinstance(value, float):
        return float("nan")
    return ""


def checks(
    after: dict, whole: dict, flipper_limit_deg_s: float = PAPER["flipper_speed_deg_s"]
) -> dict[str, dict[str, object]]:
    """The paper's figures (after convergence) and our bar (whole run): value, bound, ok.

    The flipper's speed (of the simulated h) is checked against ``flipper_limit_deg_s``
    (its α̇_max, 45 °/s on ROSI) up to rounding (a relative 1e-9). ``ok`` is None where the
    window has no samples (a run shorter than 2 s).
    """

    def row(value: float, bound: float, rtol: float = 0.0) -> dict[str, object]:
        # None: no samples to judge
        ok = None if math.isnan(value) else bool(value <= bound * (1.0 + rtol))
        return {"value": value, "bound": bound, "ok": ok}

    return {
        "position_error_mm": row(after["position_error_mm"]["max_abs"], PAPER["position_error_mm"]),
        "orientation_error_deg": row(
            max(
                after["orientation_error_deg"]["max_abs_zyz"],
                after["orientation_error_deg"]["max_angle"],
            ),
            PAPER["orientation_error_deg"],
        ),
        "lateral_speed_mm_s": row(
            after["lateral_speed_mm_s"]["max_abs"], PAPER["lateral_speed_mm_s"]
        ),
        "flipper_speed_deg_s": row(
            whole["speed_limits"]["max_flipper_deg_s"], flipper_limit_deg_s, rtol=1e-9
        ),
        "speed_limits_use": row(whole["speed_limits"]["max_use"], 1.0 + 1e-9),
        "axis_distance_mm": row(whole["axis_distance_mm"]["max"], OUR_BAR["axis_distance_mm"]),
        "contacts": row(
            whole["contacts"]["samples_with_contact"]
            + whole["contacts"]["physics_steps_with_contact"],
            OUR_BAR["contacts"],
        ),
    }


def compute(log: RunLog, model: mujoco.MjModel | None = None) -> tuple[dict[str, object], Series]:
    """Series and the metrics dict: run info, ``after_2s``, ``whole_run`` and ``checks``."""
    s = series(log, model)
    after = summarise(s, log, CONVERGED_AFTER)
    whole = summarise(s, log, 0.0)
    metrics = {
        "task": log.task,
        "solver": log.solver,
        "mode": log.mode,
        "rate_hz": log.rate,
        "timestep_s": log.timestep,
        "duration_s": float(log.t[-1]),
        "after_2s": after,
        "whole_run": whole,
        "checks": checks(after, whole, _flipper_limit_deg_s(log)),
        "paper": dict(PAPER),
        "faults": log.faults,
        "supervisor": supervisor_summary(log, s),
        "sensing": sensing_summary(log),
    }
    return metrics, s


def _flipper_limit_deg_s(log: RunLog) -> float:
    """The flipper's speed limit [°/s] (the paper's 45 °/s for a log without a flipper)."""
    limit = float(log.flipper_speed_limit)
    return math.degrees(limit) if math.isfinite(limit) else PAPER["flipper_speed_deg_s"]


def first_contact(s: Series, log: RunLog) -> float:
    """Time [s] of the first robot–structure contact: the first sample in contact, or
    the start of the first control period with a physics step in contact (NaN: none)."""
    hit = (np.asarray(s.contacts) > 0) | (np.asarray(log.contact_steps) > 0)
    return float(s.t[np.argmax(hit)]) if np.any(hit) else float("nan")


def supervisor_summary(log: RunLog, s: Series) -> dict[str, object]:
    """Whether the supervisor ran and stopped the arm, which rule fired, when, and how that
    compares with the first contact (``stop_before_contact``: None without a stop)."""
    enabled = bool(np.size(log.supervisor)) and bool(np.any(np.asarray(log.supervisor) != ""))
    contact = first_contact(s, log)
    stopped = bool(log.stop_rule)
    before = None
    if stopped:
        before = bool(math.isnan(contact) or log.stop_time < contact)
    believed = np.asarray(log.believed_axis_distance)
    return {
        "enabled": enabled,
        "stopped": stopped,
        "stop_rule": log.stop_rule,
        "stop_time_s": float(log.stop_time),
        "warnings": sum(" warn " in e for e in log.events),
        "events": list(log.events),
        "first_contact_s": contact,
        "stop_before_contact": before,
        "believed_axis_distance_mm_max": 1e3 * _max(believed) if believed.size else float("nan"),
    }


#: a detection with no MuJoCo contact this close [s] is a false one
FALSE_DETECTION_WINDOW = 0.05


def sensing_summary(log: RunLog) -> dict[str, object]:
    """Contact sensing against MuJoCo's contacts (physics-step resolution): detections,
    the first one, its delay from the first contact, false detections (no contact within
    50 ms), and the lateral force estimate's error while in contact — the largest
    |f_est − f_true| [N] and the share of steps within 20 % + 1 N of |f_true|; the
    reaction's last state, how far it moved the believed opening and how a
    re-registration ended."""
    detections = np.asarray(log.detections, dtype=float)
    rows = np.asarray(log.force_samples, dtype=float).reshape(-1, 8)
    touching = rows[rows[:, 7] > 0.5] if rows.size else rows
    contact_t = touching[:, 0] if touching.size else np.zeros(0)
    first_contact_s = float(contact_t[0]) if contact_t.size else float("nan")
    first = float(detections[0]) if detections.size else float("nan")
    false = sum(
        1 for t in detections if not np.any(np.abs(contact_t - t) <= FALSE_DETECTION_WINDOW + 1e-9)
    )
    if touching.size:
        error = np.linalg.norm(touching[:, 1:4] - touching[:, 4:7], axis=1)
        true = np.linalg.norm(touching[:, 4:7], axis=1)
        worst, within, peak = (
            float(error.max()),
            float(np.mean(error <= 0.2 * true + 1.0)),
            float(true.max()),
        )
    else:
        worst = within = peak = float("nan")
    states = np.asarray(log.reaction_state)
    moved = np.asarray(log.opening_moved).reshape(-1, 3)
    return {
        "enabled": bool(log.sensing),
        "detections": int(detections.size),
        "first_detection_s": first,
        "first_contact_s": first_contact_s,
        "detection_delay_s": first - first_contact_s,
        "false_detections": int(false),
        "force_estimate_error_n": worst,
        "force_estimate_within_bound": within,
        "peak_lateral_force_n": peak,
        "reaction_state": str(states[-1]) if states.size else "",
        "opening_moved_mm": 1e3 * float(np.linalg.norm(moved[-1])) if len(moved) else 0.0,
        "reaction_outcome": log.reaction_outcome,
    }
