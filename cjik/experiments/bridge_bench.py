r"""``cjik bench --bridge``: the ROS 2 bridge's cycle, part by part, over real DDS, beside
the step it wraps, at 40, 250 and 500 Hz (``--rate``).

Per rate, in one process, on one loopback DDS participant (:func:`cjik.ros.loopback_config`,
a random domain 1..200):

- a fake robot publishes ``/joint_states`` (the robot's joints, sensor-data QoS) and takes
  the bridge's ``JointTrajectory`` commands, integrating their velocities over the period
  (q ← q + θ̇T), so the loop is closed through DDS;
- a fake operator publishes a ``TwistStamped`` on ``/cjik/twist`` — the velocity of the
  paper's sine (``paper_sine_x``: 5 cm, 40 s, world x) — and ``Bool(True)`` on
  ``/cjik/enable``;
- a :class:`cjik.ros.Bridge` with the "qp" solver, on the robot and constraint of
  ``build_loop(load_task("paper_sine_x"), "qp", mode="kinematic", duration=1.0)``.

Every cycle runs on the rate's schedule (``time.monotonic``): the robot and the operator
publish, then the bridge spins (``spin_once(now)``, ``now`` the same monotonic clock),
then the robot takes the command. All of it is one thread: Cyclone delivers to readers in
the same process as the write happens, so nothing waits on another thread's schedule.

Measured per cycle:

- the bridge: CPU (``time.thread_time`` around ``spin_once``: the calling thread only) and
  wall time, and its parts (:attr:`cjik.ros.Bridge.cycle_times`: taking and decoding the
  joint states, the operator's topics, ``Teleop.update``, building and writing the command,
  the status);
- latency: from the twist's publish time (the monotonic clock the operator stamps into its
  header, read just before the write) to the moment the fake robot's subscriber has taken the
  command computed from that twist — DDS in, the bridge's cycle, DDS out;
- overruns: cycles that started more than one period late;
- the step: after each bridge cycle, the same step (q, ū, T) solved once more by a second
  solver built alike (its median is the unit of the ratios: the cycle's cost in steps);
- ``Teleop.update`` alone: without DDS, two Teleops fed the same sine at the rate's period,
  interleaved cycle by cycle: one plain (its total per cycle), one whose methods are wrapped
  to time its parts (the operator's twist and its acceleration limit, the reference and the
  pose law, the solver, the slow-downs, the supervisor and the output; a wrapper adds a
  little to each).
"""

from __future__ import annotations

import gc
import math
import random
import time
from typing import Any

import numpy as np

from cjik.exceptions import InvalidInputError

RATES = (
    40.0,
    250.0,
    500.0,
)  #: [Hz] the default schedules of the robot, the operator and the bridge
WAIT = 5.0  #: [s] the longest any DDS match or delivery may take (bounded loops)
TASK = "paper_sine_x"
BRIDGE_PARTS = ("joint states", "operator", "Teleop.update", "command", "status")
TELEOP_PARTS = ("operator twist", "reference", "solver", "slow-downs", "supervisor")
_WRAPPED = {  # Teleop's methods behind each part of TELEOP_PARTS
    "operator twist": ("_operator_twist", "_halt"),
    "reference": ("_lead", "_rescale"),
    "solver": (),  # the solver's solve (wrapped on the solver)
    "slow-downs": ("_slowdowns",),
    "supervisor": ("_supervise", "_hold"),
}


def _until(predicate: Any, timeout: float = WAIT) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.0005)
    return False


def _stats(values: list[float], scale: float = 1.0) -> dict[str, float]:
    a = scale * np.asarray(values, dtype=float)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
    }


def run_bridge_bench(
    cycles: int = 400, domain: int | None = None, rates: tuple[float, ...] = RATES
) -> dict[str, Any]:
    """Run the bridge for ``cycles`` cycles at each rate (module docstring) and summarise.

    Returns ``{"task", "solver", "cycles", "domain", "rates": [one dict per rate]}``; each
    rate's dict: ``rate_hz``, ``measured`` (the cycles whose command came from that cycle's
    twist: the latency's sample — the first cycle only engages the constraint and holds),
    ``missed_cycles`` (no command within the wait), ``overruns`` (cycles that started late by
    more than a period), ``step_us`` / ``update_us`` / ``cpu_us`` / ``wall_us`` (each
    ``p50``, ``p99``, ``max``), ``update_parts_us`` and ``bridge_parts_us`` (each part's
    stats), ``latency_ms``, ``ratios`` (``cpu_p50``, ``cpu_p99``, ``update_p50``: over the
    step's median in the bridge's loop; ``update_p50`` over ``step_alone_us``, the step's
    median beside Teleop.update alone), ``max_axis_distance_mm`` and ``ee_moved_mm``.
    """
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
        raise InvalidInputError(f"cycles must be an integer >= 1, got {cycles!r}")
    rates = tuple(rates)
    if not rates or not all(
        isinstance(r, (int, float)) and not isinstance(r, bool) and 0 < r <= 2000 for r in rates
    ):
        raise InvalidInputError(f"rates must be numbers in (0, 2000] Hz, got {rates!r}")
    domain = random.randint(1, 200) if domain is None else domain
    out = [_run_rate(cycles, domain, float(rate)) for rate in rates]
    return {"task": TASK, "solver": "qp", "cycles": cycles, "domain": domain, "rates": out}


def _run_rate(cycles: int, domain: int, rate: float) -> dict[str, Any]:
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task
    from cjik.ros import SENSOR_QOS, Participant, loopback_config, to_time
    from cjik.ros import messages as m
    from cjik.ros.bridge import Bridge, BridgeConfig
    from cjik.solvers import make_solver

    loop = build_loop(load_task(TASK), "qp", mode="kinematic", duration=1.0)
    robot, constraint, trajectory = loop.robot, loop.constraint, loop.trajectory
    period = 1.0 / rate
    omega = 2 * math.pi / trajectory.period
    axis = np.asarray(trajectory.axis, dtype=float)
    frame = trajectory.frame

    def sine(t: float) -> np.ndarray:
        v = np.zeros(6)
        v[:3] = trajectory.amplitude * omega * math.cos(omega * t) * axis
        return v

    latency: list[float] = []
    cpu: list[float] = []
    wall: list[float] = []
    step: list[float] = []
    parts: list[tuple[float, ...]] = []
    missed = overruns = 0
    max_distance = 0.0
    q = loop.q0.copy()
    p0 = robot.ee_pose(q).translation.copy()
    with Participant(domain, loopback_config()) as dds:
        # the fake robot publishes robot.joint_names: the flipper as its slide joint
        config = BridgeConfig(rate=rate, domain=domain, flipper_joints=())
        bridge = Bridge(robot, constraint, dds, config=config, solver="qp")
        timer = make_solver("qp", robot, constraint)  # the step, timed apart
        topics = config.topics
        states = dds.publisher(topics["joint_states"], m.JointState, SENSOR_QOS)
        twists = dds.publisher(topics["twist"], m.TwistStamped)
        enable = dds.publisher(topics["enable"], m.Bool)
        commands = dds.subscriber(topics["command"], m.JointTrajectory)
        for endpoint in (states, twists, enable, commands):
            if not _until(lambda e=endpoint: e.matched() >= 1):
                raise RuntimeError(f"DDS: {endpoint.topic} found no peer within {WAIT} s")
        names = list(robot.joint_names)
        gc.collect()
        start = time.monotonic() + period
        for k in range(cycles):
            tick = start + k * period
            pause = tick - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            elif pause < -period:
                overruns += 1
            # the fake robot: the measured positions
            stamp = time.monotonic()
            states.write(
                m.JointState(
                    header=m.Header(stamp=to_time(stamp)),
                    name=names,
                    position=[float(x) for x in q],
                )
            )
            # the fake operator: the deadman and the sine's velocity, stamped at the write
            v = sine(k * period)
            enable.write(m.Bool(True))
            sent = time.monotonic()
            twist = m.Twist(linear=m.Vector3(*v[:3]), angular=m.Vector3(*v[3:]))
            twists.write(
                m.TwistStamped(header=m.Header(stamp=to_time(sent), frame_id=frame), twist=twist)
            )
            # the bridge
            before = bridge.commands_published
            w0, c0 = time.perf_counter(), time.thread_time()
            done = bridge.spin_once(time.monotonic())
            c1, w1 = time.thread_time(), time.perf_counter()
            cpu.append(c1 - c0)
            wall.append(w1 - w0)
            parts.append(bridge.cycle_times)
            if done is not None and done.solution is not None:  # the same step, timed alone
                s0 = time.perf_counter()
                timer.solve(bridge.measured_q, done.twist, period)
                step.append(time.perf_counter() - s0)
            # the fake robot takes the command and integrates its velocities
            got: list = []
            if bridge.commands_published > before:
                _until(lambda got=got: bool(got.extend(commands.take()) or got))
            taken = time.monotonic()
            if not got:
                missed += 1
                continue
            used = bridge.operator_command  # (twist, stamp, frame, deadman) given to Teleop
            if used is not None and abs(used[1] - sent) < 1e-6:  # from this cycle's twist
                latency.append(taken - sent)
            point = got[-1].points[0]
            qdot = np.asarray(point.velocities, dtype=float)  # no flipper mapping: robot order
            q = q + qdot * period
            max_distance = max(max_distance, constraint.axis_distance(q))
    if not latency or not step:
        raise RuntimeError("the bridge published no command")
    moved = robot.ee_pose(q).translation - p0
    update, step_alone, update_parts = _teleop_alone(cycles, period, sine)
    step_p50 = float(np.median(step))
    bridge_parts = {
        name: _stats([p[i] for p in parts[1:]], 1e6) for i, name in enumerate(BRIDGE_PARTS)
    }  # (the first cycle engages the constraint)
    cpu_us = _stats(cpu[1:], 1e6)
    update_us = _stats(update, 1e6)
    return {
        "rate_hz": rate,
        "measured": len(latency),
        "missed_cycles": missed,
        "overruns": overruns,
        "step_us": _stats(step, 1e6),
        "step_alone_us": _stats(step_alone, 1e6),
        "update_us": update_us,
        "cpu_us": cpu_us,
        "wall_us": _stats(wall[1:], 1e6),
        "bridge_parts_us": bridge_parts,
        "update_parts_us": update_parts,
        "latency_ms": _stats(latency, 1e3),
        "latency_from": "the twist's publish time (monotonic clock in its header stamp)",
        "latency_to": "the command taken by the fake robot's DDS subscriber",
        "ratios": {
            "cpu_p50": cpu_us["p50"] / (1e6 * step_p50),
            "cpu_p99": cpu_us["p99"] / (1e6 * step_p50),
            "update_p50": update_us["p50"] / (1e6 * float(np.median(step_alone))),
        },
        "max_axis_distance_mm": 1e3 * max_distance,
        "ee_moved_mm": 1e3 * float(np.linalg.norm(moved)),
    }


def _teleop_alone(
    cycles: int, period: float, sine: Any
) -> tuple[list[float], list[float], dict[str, dict[str, float]]]:
    """Teleop.update without DDS: two controllers fed the same stream, interleaved cycle by
    cycle — one plain (its total per cycle, and after it the same step solved by a solver
    built alike), one with its methods wrapped (each part's time; module docstring)."""
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task
    from cjik.solvers import make_solver
    from cjik.teleop import Teleop

    spent = dict.fromkeys(TELEOP_PARTS, 0.0)
    runs = []
    for wrap in (False, True):
        loop = build_loop(load_task(TASK), "qp", mode="kinematic", duration=1.0)
        teleop = Teleop(loop.robot, loop.constraint, "qp", period=period)
        if wrap:
            for part, names in _WRAPPED.items():
                for name in names:
                    setattr(teleop, name, _timed(getattr(teleop, name), spent, part))
            teleop.solver.solve = _timed(teleop.solver.solve, spent, "solver")
        q = loop.q0.copy()
        teleop.reset(q)
        runs.append([teleop, q])
    timer = make_solver("qp", runs[0][0].robot, runs[0][0].constraint)
    totals: list[float] = []
    steps: list[float] = []
    each: dict[str, list[float]] = {p: [] for p in TELEOP_PARTS}
    gc.collect()
    for k in range(cycles):
        t = (k + 1) * period
        for wrap, run in enumerate(runs):
            teleop, q = run
            teleop.command(sine(k * period), t)
            for p in spent:
                spent[p] = 0.0
            t0 = time.perf_counter()
            out = teleop.update(q, t)
            elapsed = time.perf_counter() - t0
            if wrap:
                for p in TELEOP_PARTS:
                    each[p].append(spent[p])
            else:
                totals.append(elapsed)
                if out.solution is not None:
                    s0 = time.perf_counter()
                    timer.solve(q, out.twist, period)
                    steps.append(time.perf_counter() - s0)
            run[1] = q + out.qdot * period
    return totals[1:], steps[1:], {p: _stats(v[1:], 1e6) for p, v in each.items()}


def _timed(method: Any, spent: dict[str, float], part: str) -> Any:
    clock = time.perf_counter

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return method(*args, **kwargs)
        finally:
            spent[part] += clock() - t0

    return timed


def format_bridge_report(report: dict[str, Any]) -> str:
    """The bridge bench as Markdown: a summary table over the rates, then each rate's parts."""
    rates = report["rates"]
    lines = [
        f"The ROS 2 bridge, {report['cycles']} cycles per rate ({report['solver']} solver, "
        f"{report['task']}'s robot and constraint), one process, loopback DDS (domain "
        f"{report['domain']}); a fake robot closes the loop on the commands' velocities, a fake "
        "operator streams the sine's twist. Times in µs; × = over the step's median in the "
        "same run.",
        "",
        "| rate | step p50: beside the bridge / alone | Teleop.update alone p50 (× step alone) "
        "| bridge CPU p50 (× step beside it) | bridge CPU p99 (×) "
        "| latency p50 / p99 / max ms | overruns | missed | constraint ≤ mm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rates:
        x, lat = r["ratios"], r["latency_ms"]
        lines.append(
            f"| {r['rate_hz']:g} Hz | {r['step_us']['p50']:.1f} / {r['step_alone_us']['p50']:.1f} "
            f"| {r['update_us']['p50']:.1f} ({x['update_p50']:.1f}×) "
            f"| {r['cpu_us']['p50']:.1f} ({x['cpu_p50']:.1f}×) "
            f"| {r['cpu_us']['p99']:.1f} ({x['cpu_p99']:.1f}×) "
            f"| {lat['p50']:.3f} / {lat['p99']:.3f} / {lat['max']:.3f} "
            f"| {r['overruns']} | {r['missed_cycles']} | {r['max_axis_distance_mm']:.2g} |"
        )
    for r in rates:
        lines += [
            "",
            f"At {r['rate_hz']:g} Hz, per cycle (µs; {r['measured']} commands measured, end "
            f"effector moved {r['ee_moved_mm']:.2f} mm):",
            "",
            "| part | p50 | p99 | max |",
            "|---|---|---|---|",
        ]
        rows = [(f"bridge: {n}", s) for n, s in r["bridge_parts_us"].items()]
        rows += [("bridge CPU (thread_time of spin_once)", r["cpu_us"])]
        rows += [("bridge wall (spin_once)", r["wall_us"])]
        rows += [(f"Teleop.update alone: {n}", s) for n, s in r["update_parts_us"].items()]
        rows += [("Teleop.update alone", r["update_us"])]
        rows += [("the step beside Teleop.update alone", r["step_alone_us"])]
        rows += [("the step beside the bridge's cycle", r["step_us"])]
        for label, s in rows:
            lines.append(f"| {label} | {s['p50']:.1f} | {s['p99']:.1f} | {s['max']:.1f} |")
    return "\n".join(lines)
