r"""``cjik bench --bridge``: the ROS 2 bridge's latency and CPU time per cycle, over real DDS.

In one process, on one loopback DDS participant (:func:`cjik.ros.loopback_config`, a random
domain 1..200):

- a fake robot publishes ``/joint_states`` (the robot's joints, sensor-data QoS) and takes
  the bridge's ``JointTrajectory`` commands, integrating their velocities over the period
  (q ← q + θ̇T), so the loop is closed through DDS;
- a fake operator publishes a ``TwistStamped`` on ``/cjik/twist`` — the velocity of the
  paper's sine (``paper_sine_x``: 5 cm, 40 s, world x) — and ``Bool(True)`` on
  ``/cjik/enable``;
- a :class:`cjik.ros.Bridge` with the "qp" solver, on the robot and constraint of
  ``build_loop(load_task("paper_sine_x"), "qp", mode="kinematic", duration=1.0)``.

Every cycle runs on a 40 Hz schedule (``time.monotonic``): the robot and the operator
publish, then the bridge spins (``spin_once(now)``, ``now`` the same monotonic clock),
then the robot takes the command. All of it is one thread: Cyclone delivers to readers in
the same process as the write happens, so nothing waits on another thread's schedule.

Measured per cycle:

- latency: from the twist's publish time (the monotonic clock the operator stamps into
  its header, read just before the write) to the moment the fake robot's subscriber has
  taken the command computed from that twist — DDS in, the bridge's cycle, DDS out;
- CPU: ``time.thread_time`` around ``spin_once`` (the calling thread only: Cyclone's
  own receive threads are not in it, and in-process delivery runs in the caller);
- wall: ``time.perf_counter`` around ``spin_once``.
"""

from __future__ import annotations

import math
import random
import time
from typing import Any

import numpy as np

from cjik.exceptions import InvalidInputError

RATE = 40.0  #: [Hz] the schedule of the robot, the operator and the bridge
WAIT = 5.0  #: [s] the longest any DDS match or delivery may take (bounded loops)
TASK = "paper_sine_x"


def _until(predicate: Any, timeout: float = WAIT) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.0005)
    return False


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
    }


def run_bridge_bench(cycles: int = 400, domain: int | None = None) -> dict[str, Any]:
    """Run the bridge for ``cycles`` cycles at 40 Hz (module docstring) and summarise.

    Returns a dict: ``cycles`` (run; CPU and wall time cover them all), ``measured`` (the
    cycles whose command came from that cycle's twist: the latency's sample — the first
    cycle only engages the constraint and holds), ``rate_hz``, ``domain``, ``solver``, ``task``,
    ``latency_ms`` / ``cpu_ms`` / ``wall_ms`` (each ``p50``, ``p99``, ``max``),
    ``latency_from`` / ``latency_to`` (what the latency spans), ``missed_cycles`` (no
    command within the wait), ``overruns`` (cycles that started late by more than a
    period), ``max_axis_distance_mm`` (the constraint over the run) and ``ee_moved_mm``.
    """
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
        raise InvalidInputError(f"cycles must be an integer >= 1, got {cycles!r}")
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task
    from cjik.ros import SENSOR_QOS, Participant, loopback_config, to_time
    from cjik.ros import messages as m
    from cjik.ros.bridge import Bridge, BridgeConfig

    loop = build_loop(load_task(TASK), "qp", mode="kinematic", duration=1.0)
    robot, constraint, trajectory = loop.robot, loop.constraint, loop.trajectory
    domain = random.randint(1, 200) if domain is None else domain
    period = 1.0 / RATE
    omega = 2 * math.pi / trajectory.period
    axis = np.asarray(trajectory.axis, dtype=float)
    frame = trajectory.frame

    latency: list[float] = []
    cpu: list[float] = []
    wall: list[float] = []
    missed = overruns = 0
    max_distance = 0.0
    q = loop.q0.copy()
    p0 = robot.ee_pose(q).translation.copy()
    with Participant(domain, loopback_config()) as dds:
        # the fake robot publishes robot.joint_names: the flipper as its slide joint
        config = BridgeConfig(rate=RATE, domain=domain, flipper_joints=())
        bridge = Bridge(robot, constraint, dds, config=config, solver="qp")
        topics = config.topics
        states = dds.publisher(topics["joint_states"], m.JointState, SENSOR_QOS)
        twists = dds.publisher(topics["twist"], m.TwistStamped)
        enable = dds.publisher(topics["enable"], m.Bool)
        commands = dds.subscriber(topics["command"], m.JointTrajectory)
        for endpoint in (states, twists, enable, commands):
            if not _until(lambda e=endpoint: e.matched() >= 1):
                raise RuntimeError(f"DDS: {endpoint.topic} found no peer within {WAIT} s")
        names = list(robot.joint_names)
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
            t = k * period
            v = np.zeros(6)
            v[:3] = trajectory.amplitude * omega * math.cos(omega * t) * axis
            enable.write(m.Bool(True))
            sent = time.monotonic()
            twist = m.Twist(linear=m.Vector3(*v[:3]), angular=m.Vector3(*v[3:]))
            twists.write(
                m.TwistStamped(header=m.Header(stamp=to_time(sent), frame_id=frame), twist=twist)
            )
            # the bridge
            before = bridge.commands_published
            w0, c0 = time.perf_counter(), time.thread_time()
            bridge.spin_once(time.monotonic())
            c1, w1 = time.thread_time(), time.perf_counter()
            cpu.append(c1 - c0)
            wall.append(w1 - w0)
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
    if not latency:
        raise RuntimeError("the bridge published no command")
    moved = robot.ee_pose(q).translation - p0
    return {
        "cycles": cycles,
        "measured": len(latency),
        "rate_hz": RATE,
        "domain": domain,
        "task": TASK,
        "solver": "qp",
        "latency_from": "the twist's publish time (monotonic clock in its header stamp)",
        "latency_to": "the command taken by the fake robot's DDS subscriber",
        "latency_ms": {k: 1e3 * x for k, x in _stats(latency).items()},
        "cpu_ms": {k: 1e3 * x for k, x in _stats(cpu).items()},
        "wall_ms": {k: 1e3 * x for k, x in _stats(wall).items()},
        "missed_cycles": missed,
        "overruns": overruns,
        "max_axis_distance_mm": 1e3 * max_distance,
        "ee_moved_mm": 1e3 * float(np.linalg.norm(moved)),
    }


def format_bridge_report(report: dict[str, Any]) -> str:
    """The bridge bench as a Markdown table."""
    lines = [
        f"{report['cycles']} cycles of the ROS 2 bridge at {report['rate_hz']:g} Hz "
        f"({report['solver']} solver, {report['task']}'s robot and constraint), one process, "
        f"loopback DDS (domain {report['domain']}); a fake robot closes the loop on the "
        f"commands' velocities, a fake operator streams the sine's twist. "
        f"{report['measured']} commands measured, {report['missed_cycles']} missed, "
        f"{report['overruns']} overruns; constraint ≤ "
        f"{report['max_axis_distance_mm']:.2g} mm, end effector moved "
        f"{report['ee_moved_mm']:.2f} mm.",
        "",
        "| per cycle | p50 ms | p99 ms | max ms |",
        "|---|---|---|---|",
    ]
    rows = (
        ("latency: twist published → command taken", "latency_ms"),
        ("bridge CPU time (thread_time of spin_once)", "cpu_ms"),
        ("bridge wall time (spin_once)", "wall_ms"),
    )
    for label, key in rows:
        s = report[key]
        lines.append(f"| {label} | {s['p50']:.3f} | {s['p99']:.3f} | {s['max']:.3f} |")
    return "\n".join(lines)
