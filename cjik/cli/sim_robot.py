"""``cjik sim-robot [TASK] --domain N --duration S --metrics PATH``: the task's scene as a robot.

The MuJoCo scene (physics, 1 kHz, paced to the wall clock) on the ROS 2 wire: it publishes
``/joint_states`` at 100 Hz and executes ``/joint_trajectory_controller/joint_trajectory``
(:mod:`cjik.sim.ros_robot`), so ``cjik bridge`` can drive it as it would drive the real robot.
Each joint state carries ``effort``, one value per name: the arm joints' measured torques
[N·m] (:class:`cjik.sim.torques.TorqueSensors`, gravity included, as ros2_kortex reports the
Gen3's), NaN for the flipper joints (no sensor); ``--torque-noise SIGMA`` adds white noise
σ [N·m] (seeded by ``--torque-seed``, default 0). ``--opening-error U,V`` [m] moves the real
opening that far along the plate's axes from where the bridge, engaging at the first joint
state, believes it is (:class:`cjik.sim.ros_robot.SimRobot`'s ``opening_error``): a push can
then bring the arm onto the rim, for the bridge's contact sensing.
The flipper goes on the wire as ROSI's four revolute flipper joints (angle α = arccos(h/l_f),
α̇ = −ḣ/(l_f sin α)), named by ``--flipper-joints a,b,c,d`` (default: ``--config``'s
``flipper_joints``, else ``flipper_front_left, flipper_front_right, flipper_rear_left,
flipper_rear_right`` — the bridge's default too, so both ends agree without options), or,
with ``--flipper-height``, as the model's slide joint ``flipper_height`` [m] (give the bridge
``--flipper-height`` too).
``--command-type position|velocity`` takes std_msgs/Float64MultiArray commands instead, as
ros2_control's forward position / velocity controllers do
(``/forward_position_controller/commands``, ``/forward_velocity_controller/commands``).
``--config FILE`` reads the bridge's TOML configuration, so both ends agree: its
``command_type``, ``topics.joint_states``, ``topics.command``, ``qos``, ``joint_names``,
``flipper_joints`` and its ``[security]``. ``--enclave DIR``: DDS Security with an SROS2
enclave.
All DDS traffic stays on 127.0.0.1 (the loopback configuration). It prints a start line
(task, domain, topics, rates), a status line every second of simulated time (``sim-robot
3.0 s: commands, rejected, moving / holding, axis distance, contact steps``) and a summary;
with ``--metrics`` the metrics as strict JSON (NaN and infinities written as null).
SIGINT and SIGTERM end the run early (metrics and summary still written). ``--record
FILE.mcap`` writes a ROS 2 bag (:mod:`cjik.ros.bag`): the joint states published, the
commands taken, and ``/tf`` with each joint state (the simulated end effector, F_r, the
opening).

Exit status 0, or :data:`cjik.cli.wire.WIRE_FAILED` (4) when no valid command came (the
arm was never commanded).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cjik.cli.wire import (
    add_flipper_arguments,
    add_record_argument,
    add_wire_arguments,
    dds_settings,
    failed,
    flipper_text,
    mm,
    open_recorder,
    wire_config,
)

NAME = "sim-robot"
HELP = "the task's simulated scene as a ROS 2 robot (joint states out, commands in), loopback"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", nargs="?", default="paper_sine_x", help="task file or shipped name")
    p.add_argument(
        "--domain",
        type=int,
        help="DDS domain (ROS_DOMAIN_ID); default: --config's, else the environment's, else 0",
    )
    p.add_argument("--duration", type=float, default=10.0, help="run length [s] (default 10)")
    p.add_argument("--metrics", type=Path, help="write the metrics JSON here")
    p.add_argument(
        "--hold-after", type=float, default=0.1, help="robot-side watchdog [s] (default 0.1)"
    )
    p.add_argument(
        "--torque-noise",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="white noise σ [N·m] on the published joint torques (effort) (default 0)",
    )
    p.add_argument(
        "--torque-seed", type=int, default=0, help="seed of the torque noise (default 0)"
    )
    p.add_argument(
        "--opening-error",
        metavar="U,V",
        help="move the real opening by U,V [m] along the plate's axes (default: none)",
    )
    p.add_argument(
        "--state-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="joint states per second [Hz] (default: --config's rate if above 100 Hz, else "
        "100; at most the physics rate, 1000)",
    )
    p.add_argument(
        "--config", type=Path, help="the bridge's configuration (TOML), for the same wire"
    )
    add_record_argument(p, "the joint states, the commands taken and /tf")
    add_wire_arguments(p)
    add_flipper_arguments(p)


class _Transforms:
    """Wraps a SimRobot's publish_state: with each joint state, /tf at the simulated
    (true) joint positions goes to the recorder, made in its thread."""

    def __init__(self, sim, recorder) -> None:  # type: ignore[no-untyped-def]
        import time

        from cjik.ros.bag import TF_TOPIC, TransformSource
        from cjik.ros.messages import TFMessage

        self.sim, self.recorder, self._clock = sim, recorder, time.time_ns
        self.source = TransformSource(sim.robot, sim.constraint)
        self.channel = recorder.channel(TF_TOPIC, TFMessage)
        self._publish = sim.publish_state
        sim.publish_state = self.publish_state

    def publish_state(self, wall: float) -> None:
        self._publish(wall)
        q = self.sim.data.qpos[self.sim.scene.qpos_index].copy()
        self.recorder.add(self.channel, self._clock(), self.source.later(q, wall))


def execute(args: argparse.Namespace) -> int:
    import contextlib
    import math
    import signal
    import threading

    from cjik.cli.run import check_duration_flag
    from cjik.exceptions import InvalidInputError
    from cjik.experiments.build import build_loop
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.taskfile import load_task
    from cjik.ros.messages import DEFAULT_QOS, SENSOR_QOS
    from cjik.ros.transport import Participant
    from cjik.sim.ros_robot import SimRobot

    check_duration_flag(args.duration)
    if not (math.isfinite(args.hold_after) and args.hold_after > 0):
        raise InvalidInputError(f"--hold-after must be > 0 s, got {args.hold_after!r}")
    if not (math.isfinite(args.torque_noise) and args.torque_noise >= 0):
        raise InvalidInputError(f"--torque-noise must be >= 0 N·m, got {args.torque_noise!r}")
    opening_error = _pair(args.opening_error)
    config = wire_config(args)
    # the states at least as often as the bridge cycles (it holds states older than three of
    # its periods as stale): a robot's own rate, e.g. ros2_kortex's 1 kHz, is the real case
    state_rate = max(100.0, config.rate) if args.state_rate is None else args.state_rate
    if not (math.isfinite(state_rate) and 0 < state_rate <= 1000):
        raise InvalidInputError(f"--state-rate must be in (0, 1000] Hz, got {state_rate!r}")
    domain, dds_config, where = dds_settings(args, config)
    qos = {"default": DEFAULT_QOS, "sensor": SENSOR_QOS}
    task = load_task(args.task)
    loop = build_loop(task, mode="physics", duration=args.duration)
    recorder = open_recorder(
        args.record, "sim-robot", task.path, clock="wall", duration=args.duration,
        command_type=config.command_type,
    )  # fmt: skip
    with contextlib.ExitStack() as stack:
        if recorder is not None:
            stack.callback(recorder.close)  # after the participant's end
        dds = stack.enter_context(Participant(domain, dds_config))
        if recorder is not None:
            dds.record(recorder)  # the joint states written and the commands taken
        sim = SimRobot(
            loop.robot,
            loop.scene,
            loop.constraint,
            loop.q0,
            dds,
            hold_after=args.hold_after,
            flipper_joints=config.flipper_joints,
            command_type=config.command_type,
            state_topic=config.topics["joint_states"],
            command_topic=config.topics["command"],
            joint_names=config.joint_names,
            state_qos=qos[config.qos["joint_states"]],
            command_qos=qos[config.qos["command"]],
            torque_noise=args.torque_noise,
            torque_seed=args.torque_seed,
            state_rate=state_rate,
            opening_error=opening_error,
        )
        if recorder is not None:
            _Transforms(sim, recorder)
        print(
            f"sim-robot start: {task.name} (MuJoCo physics at {1 / sim.timestep:g} Hz, real "
            f"time) on DDS domain {domain} ({where}); out {config.topics['joint_states']} at "
            f"{state_rate:g} Hz ({flipper_text(sim.flipper_joints)}; effort: the torques of "
            f"{len(sim.sensors.joints)} arm joints [N·m], noise σ {args.torque_noise:g} N·m, "
            f"NaN elsewhere); in {config.topics['command']} "
            f"({config.command_type}), held after {args.hold_after:g} s without a command; "
            f"for {args.duration:g} s"
            + (
                ""
                if opening_error is None
                else f"; the opening moved {1e3 * opening_error[0]:g}, "
                f"{1e3 * opening_error[1]:g} mm along the plate's u, v"
            )
            + ("" if recorder is None else f"; recording {recorder.path}"),
            flush=True,
        )
        stop = threading.Event()
        previous = {
            sig: signal.signal(sig, lambda *_: stop.set())
            for sig in (signal.SIGINT, signal.SIGTERM)
        }
        try:
            metrics = sim.run(args.duration, stop, report=_report)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if args.metrics is not None:
        args.metrics.parent.mkdir(parents=True, exist_ok=True)
        args.metrics.write_text(dumps(metrics) + "\n")  # strict JSON: NaN -> null
    if recorder is not None:
        print(f"sim-robot record: {recorder.summary()}", flush=True)
    if metrics["rejections"]:
        import sys

        for reason in metrics["rejections"]:
            print(f"sim-robot: rejected a command: {reason}", file=sys.stderr)
    print(
        f"sim-robot: {metrics['physics_steps']} steps, {metrics['commands_received']} "
        f"{config.command_type} commands "
        f"({metrics['commands_rejected']} rejected), max axis distance "
        f"{1e3 * metrics['max_axis_distance']:.4f} mm, {metrics['contact_steps']} contact steps",
        flush=True,
    )
    if metrics["commands_received"] - metrics["commands_rejected"] <= 0:
        return failed(
            f"sim-robot: never commanded: no valid command on {config.topics['command']} "
            f"({metrics['commands_received']} received, {metrics['commands_rejected']} rejected)"
        )
    return 0


def _pair(text: str | None) -> tuple[float, float] | None:
    """``--opening-error U,V`` as two finite numbers [m] (None: not given)."""
    import math

    from cjik.exceptions import InvalidInputError

    if text is None:
        return None
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 2 or not all(math.isfinite(x) for x in values):
        raise InvalidInputError(f"--opening-error must be two numbers U,V [m], got {text!r}")
    return values[0], values[1]


def _report(sim) -> None:  # type: ignore[no-untyped-def]
    """The status line of each simulated second: commands taken (rejected), whether the
    drives follow commands or hold (the watchdog), whether the arm moves, the axis distance
    now and its maximum, the contact steps."""
    import math

    elapsed = float(sim.data.time)  # simulated time since the start [s]
    now = sim.start_time + elapsed  # ~ the wall clock (the loop is paced to it)
    if math.isnan(sim.first_command_time):
        drives = "no command yet"
    elif now - sim.last_command_time > sim.hold_after:
        drives = f"holding (no command for {sim.hold_after:g} s)"
    else:
        drives = "commanded"
    arm = "moving" if now - sim.last_motion_time < 0.05 else "still"  # (NaN: still)
    print(
        f"sim-robot {elapsed:.1f} s: {sim.commands_received} commands "
        f"({sim.commands_rejected} rejected), {drives}, arm {arm}, axis distance "
        f"{mm(sim.axis_distance)} (max {mm(sim.max_axis_distance)}), {sim.contact_steps} "
        "contact steps",
        flush=True,
    )
