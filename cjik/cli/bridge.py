"""``cjik bridge [TASK] ...``: :class:`cjik.ros.bridge.Bridge` for the task's robot and constraint.

The task gives the robot and the insertion constraint (engaged at the first valid joint
state; only the task file's head is read, :mod:`cjik.experiments.taskhead`, so a robot
computer with the core and ``[ros]`` runs it); the bridge runs :class:`cjik.Teleop` on the
ROS 2 topics of :mod:`cjik.ros.bridge` at ``--rate`` until ``--duration`` has passed or
SIGINT/SIGTERM, then publishes a halt. It prints a start line (task, rate, domain, topics),
a status line every second (``bridge 3.0 s: cycles, commands, level, state, solver status,
axis distance: the reason``) and a summary (cycles, commands published, final status, and
the latency from an operator twist's stamp to the command computed from it).

The flipper goes on the wire as ROSI's four angles (``flipper_joints``, default
``flipper_front_left,flipper_front_right,flipper_rear_left,flipper_rear_right``, as
``cjik sim-robot`` publishes them), or with ``--flipper-height`` as the slide joint.

``--record FILE.mcap`` writes a ROS 2 bag (:mod:`cjik.ros.bag`): every message the bridge
takes (joint states, twists, the deadman) and publishes (commands, status, with contact
sensing ``/cjik/contact_wrench``), the bytes as on the wire, and ``/tf`` at each Teleop cycle
(the end effector, F_r, the opening); it is finished on ``--duration``, SIGINT and SIGTERM.

Contact sensing: a ``[sensing]`` table in ``--config`` (:class:`cjik.ros.bridge.BridgeSensing`:
``enabled``, ``thresholds`` — a ``cjik calibrate-contact --rate HZ`` file at the joint
states' rate, required —, ``state_rate``, ``gain``, ``reaction`` and its options) feeds each
joint state with effort to the controller's contact sensing (:mod:`cjik.ros.bridge`,
**Contact**); the start line says it.

Exit status 0, or :data:`cjik.cli.wire.WIRE_FAILED` (4) when the bridge never commanded the
arm (no valid, fresh joint states came) or its final status is ERROR.

DDS: in this version the bridge talks over the loopback interface only (127.0.0.1,
multicast off) unless ``--dds-config FILE`` gives a Cyclone DDS XML configuration for the
robot's network. ``--enclave DIR`` (or the config's ``[security]``) turns DDS Security on
with an SROS2 enclave's certificate, key, CAs and signed documents (it needs a Cyclone DDS
with the security plugins: ``docs/ros-security.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cjik.cli.wire import (
    add_dds_arguments,
    add_flipper_arguments,
    add_record_argument,
    add_wire_arguments,
    dds_settings,
    failed,
    flipper_text,
    open_recorder,
    wire_config,
)

NAME = "bridge"
HELP = "run the ROS 2 teleoperation bridge for a task's robot (DDS on loopback by default)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from cjik.solvers import available_solvers

    p.add_argument("task", nargs="?", default="paper_sine_x", help="task file or shipped name")
    p.add_argument(
        "--domain",
        type=int,
        help="DDS domain (ROS_DOMAIN_ID); default: --config's, else the environment's, else 0",
    )
    p.add_argument("--solver", help=f"solver name ({', '.join(available_solvers())}; default qp)")
    p.add_argument("--rate", type=float, help="control rate [Hz] (default: --config's, 40)")
    p.add_argument("--config", type=Path, help="bridge configuration (TOML: topics, QoS, names)")
    add_wire_arguments(p)
    add_flipper_arguments(p)
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: never)")
    add_record_argument(p, "every topic the bridge takes and publishes, and /tf")
    add_dds_arguments(p)


class _Transforms:
    """Wraps a Bridge's spin_once: after each cycle that ran Teleop, /tf at the measured
    joint positions (the end effector, F_r, the opening) goes to the recorder, made in its
    thread (the cycle only queues it)."""

    def __init__(self, bridge, recorder) -> None:  # type: ignore[no-untyped-def]
        import time

        from cjik.ros.bag import TF_TOPIC, TransformSource
        from cjik.ros.messages import TFMessage

        self.bridge, self.recorder, self._clock = bridge, recorder, time.time_ns
        self.source = TransformSource(bridge.robot, bridge.constraint)
        self.channel = recorder.channel(TF_TOPIC, TFMessage)
        self._spin = bridge.spin_once
        bridge.spin_once = self.spin_once

    def spin_once(self, now: float):  # type: ignore[no-untyped-def]
        step = self._spin(now)
        q = self.bridge.measured_q
        if step is not None and q is not None:
            self.recorder.add(self.channel, self._clock(), self.source.later(q, now))
        return step


class _Timed:
    """Wraps a Bridge's spin_once: the latency from a twist's stamp to its command's publish."""

    def __init__(self, bridge) -> None:  # type: ignore[no-untyped-def]
        import time

        self.bridge, self._clock = bridge, time.time
        self.latencies: list[float] = []
        self._spin = bridge.spin_once
        bridge.spin_once = self.spin_once

    def spin_once(self, now: float):  # type: ignore[no-untyped-def]
        before = self.bridge.operator_command
        step = self._spin(now)
        after = self.bridge.operator_command
        if step is not None and after is not None and after is not before:
            self.latencies.append(self._clock() - after[1])
        return step


def execute(args: argparse.Namespace) -> int:
    import contextlib
    import math

    from cjik.cli.run import check_duration_flag, check_solver_flag
    from cjik.exceptions import InvalidInputError
    from cjik.experiments.taskhead import build_controller, load_task_head
    from cjik.ros.bridge import LEVELS, Bridge
    from cjik.ros.transport import Participant

    solver = "qp" if args.solver is None else check_solver_flag("--solver", args.solver)
    check_duration_flag(args.duration)
    if args.rate is not None and not (math.isfinite(args.rate) and 0 < args.rate <= 10_000):
        raise InvalidInputError(f"--rate must be in (0, 10000] Hz, got {args.rate!r}")
    overrides: dict = {} if args.rate is None else {"rate": float(args.rate)}
    config = wire_config(args, **overrides)
    rate = config.rate
    domain, dds_config, where = dds_settings(args, config)
    task = load_task_head(args.task)
    # the limit profile: the bridge configuration's, else the task file's, else the one of
    # the controller the bridge drives (BridgeConfig.limit_profile: "ros2_kortex")
    limits = config.limits if config.limits is not None else task.limits
    limits = config.limit_profile if limits is None else limits
    robot, _, constraint = build_controller(task, limits)  # engaged at the first valid state
    recorder = open_recorder(
        args.record, "bridge", task.path, solver=solver, rate=rate, clock="wall",
        command_type=config.command_type, twist_topic=config.topics["twist"],
        enable_topic=config.topics["enable"],
    )  # fmt: skip
    topics = config.topics
    until = "until Ctrl-C" if args.duration is None else f"for {args.duration:g} s"
    if recorder is not None:
        until += f"; recording {recorder.path}"
    print(
        f"bridge start: {task.name} ({robot.name}, solver {solver}) at {rate:g} Hz on DDS "
        f"domain {domain} ({where}); in {topics['joint_states']} "
        f"({flipper_text(config.flipper_joints)}), {topics['twist']}, {topics['spacenav']}, "
        f"{topics['enable']}; out {topics['command']} ({config.command_type}), "
        f"{topics['status']}{_sensing_text(config)}; {until}",
        flush=True,
    )
    with contextlib.ExitStack() as stack:
        if recorder is not None:
            stack.callback(recorder.close)  # after the participant's end: the last halt in
        dds = stack.enter_context(Participant(domain, dds_config))
        if recorder is not None:
            dds.record(recorder)  # every endpoint the bridge makes hands it its bytes
        bridge = Bridge(robot, constraint, dds, config=config, solver=solver)
        if recorder is not None:
            _Transforms(bridge, recorder)
        timed = _Timed(bridge)
        cycles = bridge.run(rate, args.duration, report=_Report())
    level = LEVELS.get(bridge.level, str(bridge.level))
    lat = sorted(timed.latencies)
    latency = (
        f", twist->command latency median {1e3 * lat[len(lat) // 2]:.2f} ms p99 "
        f"{1e3 * lat[min(len(lat) - 1, int(0.99 * len(lat)))]:.2f} ms max "
        f"{1e3 * lat[-1]:.2f} ms ({len(lat)} twists)"
        if lat
        else ""
    )
    late = f"{bridge.overruns} overruns ({100 * bridge.overruns / max(cycles, 1):.2f} %)"
    secure = ", DDS Security on" if config.security is not None else ""
    if recorder is not None:
        print(f"bridge record: {recorder.summary()}", flush=True)
    print(
        f"bridge: {cycles} cycles at {rate:g} Hz{secure} ({late}), "
        f"{bridge.commands_published} commands "
        f"published, final status {level} ({bridge.message}){latency}",
        flush=True,
    )
    if not bridge.commanded:
        return failed(
            f"bridge: never commanded the arm: no valid, fresh joint states on "
            f"{topics['joint_states']} ({level}: {bridge.message})"
        )
    if level == "ERROR":
        return failed(f"bridge: ended in ERROR: {bridge.message}")
    return 0


def _sensing_text(config) -> str:  # type: ignore[no-untyped-def]
    """The start line's part on contact sensing ("" without it)."""
    sensing = config.sensing
    if sensing is None or not sensing.enabled:
        return ""
    return (
        f", {config.topics['contact_wrench']}; contact sensing on (thresholds "
        f"{sensing.thresholds}, joint states at {1.0 / sensing.dt:g} Hz, K_O "
        f"{sensing.observer_gain:g}/s, reaction {sensing.reaction.mode})"
    )


class _Report:
    """The 1 Hz status line: cycles, commands published, and the status the bridge last
    published (level, state, solver status, axis distance, the reason); and a line
    ``bridge effort: ...`` when the joint states' effort changes (absent, ignored, present)."""

    def __init__(self) -> None:
        self.effort = ""

    def __call__(self, bridge, cycles: int, elapsed: float) -> None:  # type: ignore[no-untyped-def]
        from cjik.ros.bridge import describe_status

        if bridge.effort_status != self.effort:
            self.effort = bridge.effort_status
            print(f"bridge effort: {self.effort}", flush=True)  # ("bridge:" starts the summary)
        status = describe_status(bridge.level, bridge.message, bridge.status_values)
        print(
            f"bridge {elapsed:.1f} s: {cycles} cycles, {bridge.commands_published} commands, "
            f"{status}",
            flush=True,
        )
