"""Teleop feels the rim: contact sensing and its reaction in the streaming controller
(cjik.Teleop's ``sensing=`` / ``reaction=``, ``feel``, the state ``contact``), in TeleopLoop's
MuJoCo physics and in ``cjik teleop``.

The controller-level cases are quasi-static: a kinematic loop at rest where the joint
torques are g(q) − J_pᵀ f for a force f put on the inserted link's axis point in the plate
(what a Gen3 torque sensor reads under a push, the speeds left at zero so the observer sees
nothing else). The physics cases run the paper's scene with the opening registered 7 mm off
along the plate's u axis and the Gen3-like noise σ = 0.1 N·m on joints 1-4, 0.05 N·m on 5-7,
calibrated on a contact-free run on another seed; the operator pushes along +x at 5 cm/s
(the inserted link comes onto the rim at 2.91 s). Tolerances: the measured value with a
margin (in comments).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pinocchio as pin
import pytest

import cjik
from cjik.exceptions import InvalidInputError
from cjik.limits import step_bounds
from cjik.sensing import ContactReaction, ContactSensing, ReactionOptions, Thresholds
from cjik.teleop import State, Teleop, TeleopOptions
from cjik.teleop.devices import DeviceReading

T = 0.025  # the control period [s]
DT = 1e-3  # the torque samples' period [s]
NOISE = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05)  # [N·m]
PUSH = 0.05  # the operator's push along +x [m/s]


def _sensed(robot, mode="stop", supervisor=True):
    """A Teleop with contact sensing (thresholds 0.05 N·m on every arm joint, K_O 50/s) and
    the reaction ``mode``, reset at home."""
    c = cjik.InsertionConstraint(robot)
    th = Thresholds(on=[0.05] * 7, off=[0.025] * 7, offset=[0.0] * 7)
    sensing = ContactSensing(robot, c, th, DT, gain=50.0)
    reaction = ContactReaction(ReactionOptions(mode=mode), c)
    tel = Teleop(robot, c, "qp", period=T, sensing=sensing, reaction=reaction,
                 supervisor=supervisor)  # fmt: skip
    tel.reset(robot.q_home)
    return tel, c


def _torques(tel: Teleop, q: np.ndarray, force: np.ndarray) -> np.ndarray:
    """What the arm's torque sensors read at rest at q with ``force`` [N, world] on the
    inserted link's axis point in the plate: g(q) − J_pᵀ f on the measured joints."""
    robot, sensing = tel.robot, tel.sensing
    model, data = robot.model, robot.model.createData()
    g = pin.computeGeneralizedGravity(model, data, q)
    c = tel.constraint
    frame = robot.body_frame_id(c.body)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    arm = np.asarray(data.oMf[frame].rotation) @ sensing.point(q)
    Jp = J[:3] - pin.skew(arm) @ J[3:]
    index = sensing.observer.index
    return (g - Jp.T @ force)[index]


def _run(tel: Teleop, duration: float, push_from: float, push_to: float, force: np.ndarray,
         twist=(0.01, 0.0, 0.0), reset_at: float | None = None):  # fmt: skip
    """The operator commands ``twist`` every cycle; 25 torque samples per cycle, the force
    on between push_from and push_to [s]; q += θ̇ T (the speeds in the samples left at zero:
    quasi-static). Returns [(t, step, q, triggered)] and the samples that triggered."""
    q = tel.robot.q_home.copy()
    rows, triggers = [], []
    t = 0.0
    for k in range(int(round(duration / T))):
        t = k * T
        if reset_at is not None and abs(t - reset_at) < 1e-9:
            tel.reset(q)
        tel.command(np.r_[twist, 0.0, 0.0, 0.0], t)
        step = tel.update(q, t)
        rows.append((t, step, q.copy()))
        for j in range(1, 26):
            s = t + j * DT
            on = push_from <= s < push_to
            if tel.feel(q, np.zeros(tel.robot.nv), _torques(tel, q, force if on else 0 * force), s):
                triggers.append(s)
        q = q + step.qdot * T
    return rows, triggers


# -- the controller ------------------------------------------------------------------------------
def test_a_felt_contact_stops_following_backs_off_holds_and_reset_resumes(robot):
    """A 3 N push from the rim (along −u in the plate) at 0.5 s: the first sample over the
    threshold starts the reaction (feel → True once); state ``contact``: the operator's
    twist is not followed (the tool moves 0.22 mm), the opening moves 2 mm along the
    estimated force at 10 mm/s; holding, the link settles on the moved opening (0.86 mm
    behind it at most, 0.09 mm at 0.9 s), then zero speeds; the step reports the force
    (2.83 N at 0.6 s, its direction to 0.1°) and names ``contact`` in its limits. reset(q)
    resumes following with the opening where the reaction left it, the supervisor quiet."""
    tel, c = _sensed(robot)
    u = tel.sensing.plate()[:, 0]
    force = -3.0 * u
    o0 = np.array(c.opening)
    rows, triggers = _run(tel, 1.5, 0.5, 0.6, force, reset_at=1.2)
    assert len(triggers) == 1 and 0.5 - 1e-9 <= triggers[0] <= 0.5 + 1e-9  # the first sample
    contact = [(t, s, q) for t, s, q in rows if s.state is State.CONTACT]
    assert contact and contact[0][0] == pytest.approx(0.5, abs=1e-9)  # the next cycle
    assert {s.state for t, s, _ in rows if 0.5 <= t < 1.2} == {State.CONTACT}
    # the force at the end of the push (r settled for 100 ms: 99.3 % of it)
    at = next(s for t, s, _ in contact if t == pytest.approx(0.575))
    assert at.contact.detected and at.contact.magnitude == pytest.approx(3.0, rel=0.05)
    assert np.degrees(abs(at.contact.direction - math.atan2(0.0, -1.0))) % 360 < 2.0
    assert any(lim.kind == "contact" for lim in at.limits) and at.status is not None
    # the tool held while the opening moved: 0.22 mm (the operator's 1 cm/s: 7 mm)
    p = [tel.robot.ee_pose(q).translation for _, _, q in contact]
    assert max(np.linalg.norm(x - p[0]) for x in p) < 3e-4
    held = [(t, s) for t, s, _ in contact if s.contact.reaction == "holding"]
    assert held and all(not np.any(s.qdot) for t, s in held if t >= 0.9)
    # released (the push ended at 0.6 s), the report keeps the contact's largest estimate
    released = [s.contact for t, s, _ in contact if not s.contact.detected]
    peak = max(s.contact.magnitude for t, s, _ in contact if s.contact.detected)
    assert released and all(x.magnitude == peak for x in released)
    assert peak == pytest.approx(3.0, rel=0.05)
    assert max(s.axis_distance for t, s in held if t >= 0.9) <= 1e-4  # settled: 0.09 mm
    moved = np.array(c.opening) - o0
    assert np.linalg.norm(moved) == pytest.approx(0.002, abs=1e-9)
    assert moved @ (-u) == pytest.approx(0.002, abs=2e-5)  # along f̂ (no clearance model)
    # the operator's reset: following again, the opening where it was moved
    after = [(t, s) for t, s, _ in rows if t >= 1.2]
    assert after[0][1].state is State.FOLLOWING and tel.reaction.following
    assert all(s.state is State.FOLLOWING and s.contact is None for _, s in after)
    assert np.array_equal(np.array(c.opening) - o0, moved)
    assert tel.supervisor is not None and not tel.supervisor.events


def test_holding_in_a_contact_still_felt_yields_to_it(robot):
    """The push from the rim stays on: the reaction backs off as far as max_backoff (5 mm)
    and holds; while it holds and the contact is felt, Teleop sends the reflex
    θ̇_i = clip(K_R τ_i, ±reflex_speed) on the measured joints (τ = J_pᵀ f, the push's own
    joint torques: K_R 0.2, 0.05 rad/s; within 2 % of its size — the residual lags the
    moving arm by its 20 ms: 0.9 % measured), zero on the flipper, inside the step's bounds, and the
    link gives way along the push; once the push ends, zero speeds again. (The push here
    does not end as the arm yields, as a rim's would: the supervisor, off here, would stop
    the link leaving the opening's axis.)"""
    tel, c = _sensed(robot, supervisor=False)
    u = tel.sensing.plate()[:, 0]
    force = -3.0 * u
    rows, _ = _run(tel, 1.6, 0.5, 1.3, force)
    index = tel.sensing.observer.index
    yielding = [(t, s, q) for t, s, q in rows
                if s.state is State.CONTACT and s.contact.reaction == "holding"
                and s.contact.detected and 0.9 <= t < 1.3]  # fmt: skip
    assert len(yielding) >= 8, [(t, s.contact.reaction) for t, s, _ in rows if t >= 0.5]
    options = tel.reaction.options
    for t, step, q in yielding:
        tau = _torques(tel, q, 0 * force) - _torques(tel, q, force)  # J_pᵀ f, measured joints
        want = np.clip(options.reflex * tau, -options.reflex_speed, options.reflex_speed)
        gap = np.linalg.norm(step.qdot[index] - want)
        assert gap <= 0.02 * np.linalg.norm(want), (t, step.qdot, want)
        others = np.setdiff1d(np.arange(robot.nv), index)
        assert not np.any(step.qdot[others])
        lower, upper = step_bounds(robot, q, T)
        assert np.all(step.qdot >= lower) and np.all(step.qdot <= upper)
        assert np.any(step.qdot)
    moved = c.pose(yielding[-1][2]).translation - c.pose(yielding[0][2]).translation
    assert moved @ (-u) > 0.5 * np.linalg.norm(moved) > 0.0  # along the push, off the rim
    after = [s for t, s, _ in rows if t >= 1.45]
    assert after and all(not np.any(s.qdot) for s in after)


def test_reregister_moves_the_opening_and_returns_to_following_by_itself(robot):
    """reaction "reregister" without a clearance model: the opening moves by ``backoff``
    (2 mm) along the force in 0.2 s, the link settles on it (0.175 s), then the operator is
    followed again with no reset and the supervisor quiet."""
    tel, c = _sensed(robot, mode="reregister")
    force = -3.0 * tel.sensing.plate()[:, 0]
    o0 = np.array(c.opening)
    rows, triggers = _run(tel, 1.0, 0.3, 0.35, force)
    assert len(triggers) == 1
    states = [s.state for t, s, _ in rows]
    k = states.index(State.CONTACT)
    back = next(i for i in range(k, len(states)) if states[i] is State.FOLLOWING)
    assert 0.2 - 1e-9 <= (back - k) * T <= 0.45  # 2 mm at 10 mm/s, then settled: 0.375 s
    assert rows[back][1].axis_distance <= 1e-4
    assert all(s is State.FOLLOWING for s in states[back:])
    assert not tel.supervisor.events
    assert np.linalg.norm(np.array(c.opening) - o0) == pytest.approx(0.002, abs=1e-9)


def test_teleop_reads_and_sends_through_the_height_gain(robot):
    """A re-registration's height gain g in Teleop: the cycle solves on the height read as
    h_0 + g (h − h_0) and sends ḣ / g — the same command as a Teleop given the corrected
    height itself, its flipper speed divided by g (the arm's equal)."""
    gained, _ = _sensed(robot, "reregister", supervisor=False)
    plain, _ = _sensed(robot, "reregister", supervisor=False)
    gained.reaction.height_gain = 0.6  # (h_0: the height at reset)
    i = robot.flipper_index
    q = robot.q_home.copy()
    q[i] += 0.002
    corrected = q.copy()
    corrected[i] = robot.q_home[i] + 0.6 * 0.002
    for k in range(3):
        t = k * T
        for tel in (gained, plain):
            tel.command([0.02, 0.0, -0.01, 0.0, 0.0, 0.0], t)
        a = gained.update(q, t).qdot
        b = plain.update(corrected, t).qdot
        assert np.abs(b[i]) > 1e-4  # the flipper takes part
        assert a[i] == pytest.approx(b[i] / 0.6, rel=1e-9)
        assert np.allclose(np.delete(a, i), np.delete(b, i), rtol=0.0, atol=1e-12)


def test_feel_refuses_bad_input(robot):
    tel, _ = _sensed(robot)
    q, qdot, tau = robot.q_home.copy(), np.zeros(robot.nv), np.zeros(7)
    bad = [
        (np.full(robot.nv, np.nan), qdot, tau, 0.001),
        (q[:-1], qdot, tau, 0.001),
        (q, np.r_[qdot, 0.0], tau, 0.001),
        (q, qdot, np.zeros(6), 0.001),
        (q, qdot, np.r_[tau[:6], np.inf], 0.001),
        (q, qdot, tau, float("nan")),
        (q, qdot, "seven", 0.001),
    ]
    for args in bad:
        with pytest.raises(InvalidInputError):
            tel.feel(*args)
    assert not tel.feel(q, qdot, _torques(tel, q, np.zeros(3)), 0.002)
    with pytest.raises(InvalidInputError, match="older"):
        tel.feel(q, qdot, tau, 0.001)
    plain = Teleop(robot, cjik.InsertionConstraint(robot), "qp", period=T)
    plain.reset(q)
    with pytest.raises(InvalidInputError, match="no contact sensing"):
        plain.feel(q, qdot, tau, 0.001)
    other = cjik.InsertionConstraint(robot)
    with pytest.raises(InvalidInputError, match="another constraint"):
        Teleop(robot, other, "qp", sensing=tel.sensing)
    with pytest.raises(InvalidInputError, match="needs contact sensing"):
        Teleop(robot, tel.constraint, "qp", reaction=tel.reaction)


def test_irregular_samples_are_counted_and_a_gap_restarts_the_sensing(robot):
    """Intervals outside [0.5, 1.5] × dt are taken and counted; after more than 10 dt the
    sensing starts again (the detector released, the observer from that sample)."""
    tel, _ = _sensed(robot)
    q, qdot = robot.q_home.copy(), np.zeros(robot.nv)
    tau = _torques(tel, q, np.zeros(3))
    for t in (0.001, 0.002, 0.003, 0.0032, 0.005, 0.006):  # 0.2 dt, then 1.8 dt
        tel.feel(q, qdot, tau, t)
    assert tel.sensing_irregular == 2 and tel.sensing_restarts == 0
    tel.feel(q, qdot, tau, 0.0175)  # 11.5 dt
    assert tel.sensing_restarts == 1 and tel.sensing.observer.samples == 0


# -- in MuJoCo physics ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def noisy_task():
    from cjik.sim.torques import SensorOptions

    task = cjik.load_task("paper_sine_x")
    return dataclasses.replace(task, sensors=SensorOptions(torque_noise=NOISE, seed=3))


@pytest.fixture(scope="module")
def thresholds(noisy_task):
    from cjik.experiments.build import calibrate_task

    th, about = calibrate_task(noisy_task, "cj", duration=5.0)
    assert about["dt"] == pytest.approx(DT)
    return th  # 0.076-0.105 N·m on joints 1-4, 0.050-0.053 on 5-7 (measured)


class Operator:
    """Pushes along +x at 5 cm/s with the deadman held; at ``reset_at`` [s] presses reset
    (:meth:`cjik.Teleop.reset` at the last measured q) and pulls back along −x at 2 cm/s."""

    def __init__(self, reset_at: float = math.inf) -> None:
        self.reset_at, self.loop, self.done = reset_at, None, False

    def reset(self) -> None:
        self.done = False

    def read(self, now: float) -> DeviceReading:
        if now >= self.reset_at and not self.done and self.loop is not None:
            self.loop.teleop.reset(self.loop.last_q)
            self.done = True
        v = PUSH if now < self.reset_at else -0.02
        return DeviceReading(np.array([v, 0.0, 0.0, 0.0, 0.0, 0.0]), True, float(now))


def _teleop_run(task, thresholds, sensing: bool, duration: float, reset_at: float = math.inf):
    from cjik.experiments.metrics import compute
    from cjik.experiments.sensing import with_sensing
    from cjik.experiments.teleop import teleop_loop
    from cjik.sim.faults import Faults

    off = Faults(opening_error=(0.007, 0.0, 0.0), opening_frame="plate")
    task = dataclasses.replace(with_sensing(task), faults=off)
    device = Operator(reset_at)
    # no supervisor: the 7 mm registration error is 7 mm of believed axis distance at t = 0
    loop = teleop_loop(task, device, solver="cj", duration=duration, sensing=sensing,
                       thresholds=thresholds, options=TeleopOptions(supervisor=False))  # fmt: skip
    device.loop = loop
    steps: list = []
    loop.observer = lambda t, step: steps.append((t, step))
    log = loop.run()
    return loop, log, steps, compute(log, loop.scene.model)[0]


def test_a_push_onto_the_rim_is_felt_and_left(noisy_task, thresholds, tmp_path):
    """Without sensing the link presses on the rim: 57.8 N at 3.975 s (first contact
    2.908 s). With it the touch is detected 1 ms after MuJoCo's first contact, 3.6 N at
    most, 21 ms of contact, state ``contact`` with the force in the step; the link backs off
    2 mm, settles on the moved opening (0.18 s) and holds with zero speeds; the operator's
    reset at 3.3 s resumes following (pulling back: no second touch), the opening staying
    where it was moved."""
    _, log, _, m = _teleop_run(noisy_task, thresholds, sensing=False, duration=4.0)
    blind = m["whole_run"]["contacts"]
    assert blind["max_force_n"] > 50.0 and blind["longest_contact_s"] > 0.5
    assert not log.sensing and m["sensing"]["detections"] == 0

    loop, log, steps, m = _teleop_run(noisy_task, thresholds, sensing=True, duration=3.6,
                                      reset_at=3.3)  # fmt: skip
    s, contacts = m["sensing"], m["whole_run"]["contacts"]
    assert s["enabled"] and s["detections"] == 1 and s["false_detections"] == 0
    assert 0.0 <= s["detection_delay_s"] <= 0.02  # 1 ms
    assert contacts["max_force_n"] < 10.0  # 3.6 N
    assert contacts["longest_contact_s"] < 0.1  # 21 ms
    # the estimate (the observer's fast residual) within 20 % + 1 N at all 21 contact steps
    assert s["force_estimate_within_bound"] == 1.0 and s["force_estimate_error_n"] < 2.0
    first = next(step for t, step in steps if step.state is State.CONTACT)
    assert first.contact is not None and first.contact.detected
    assert first.contact.magnitude > 0.1 and np.all(np.isfinite(first.contact.force))
    assert first.contact.reaction == "backing_off"
    assert any(lim.kind == "contact" for lim in first.limits)
    states = [str(x) for x in log.controller_state]
    assert "contact" in states and states[-1] == "following"  # resumed after the reset
    held = np.flatnonzero(log.reaction_state == "holding")
    settled = held[log.believed_axis_distance[held] <= 1e-4]  # 0.18 s after holding began
    assert settled.size and settled[-1] == held[-1]
    assert np.all(log.qdot_cmd[settled] == 0.0)  # zero speeds while holding, settled
    assert s["opening_moved_mm"] == pytest.approx(2.0, abs=0.05)
    assert loop.teleop.reaction.following and np.any(np.isfinite(log.estimated_force))
    summary = loop.history.summary()
    assert any(entry["kind"] == "contact" for entry in summary)
    # a ROS 2 bag of the run (cjik teleop --record FILE.mcap): the wrench as the bridge sends it
    pytest.importorskip("mcap")
    from cjik.ros.bag import Recorder, record_run

    with Recorder(tmp_path / "run.mcap") as recorder:
        record_run(recorder, log, loop.robot, loop.constraint, readings=loop.readings)
    felt = int(np.sum(log.sensing_contact))
    assert felt and recorder.counts["/cjik/contact_wrench"] == felt + 1  # and the release


def test_sensing_without_a_contact_changes_nothing(noisy_task, thresholds):
    """A contact-free stream (a slow turn and drift, then silence: halting, idle): with
    sensing and the stop reaction every step is the same as without, bit for bit."""
    from cjik.experiments.sensing import with_sensing
    from cjik.experiments.teleop import teleop_loop
    from cjik.teleop.devices import ScriptedDevice

    def device():
        return ScriptedDevice(lambda t: ([0.0, 0.01, -0.01, 0, 0, 0.05], True) if t < 1.0 else None)

    runs = []
    for sensing in (False, True):
        loop = teleop_loop(with_sensing(noisy_task), device(), solver="qp", duration=1.5,
                           sensing=sensing, thresholds=thresholds)  # fmt: skip
        steps: list = []
        loop.observer = lambda t, step, steps=steps: steps.append(step)
        runs.append((loop.run(), steps))
    (plain, a), (sensed, b) = runs
    assert sensed.sensing and sensed.detections.size == 0 and not plain.sensing
    assert np.array_equal(plain.q, sensed.q) and np.array_equal(plain.qdot_cmd, sensed.qdot_cmd)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.qdot, y.qdot) and np.array_equal(x.q_target, y.q_target)
        assert (x.state, x.status, x.scale, x.message) == (y.state, y.status, y.scale, y.message)
        assert x.limits == y.limits and x.contact is None and y.contact is None
    assert {"following", "halting", "idle"} <= set(sensed.controller_state.tolist())


def test_cjik_teleop_builds_sensing_from_the_task(noisy_task, tmp_path, capsys):
    """``cjik teleop TASK`` with ``[sensing] enabled = true`` and no thresholds file says
    on stderr that it calibrates, and its metrics have the sensing block."""
    from cjik.cli.main import main
    from cjik.teleop.devices import write_device_csv

    text = noisy_task.path.read_text().replace("duration = 40.0", "duration = 1.0")
    task = tmp_path / "sensed.toml"
    task.write_text(text + "\n[sensors]\ntorque_noise = 0.05\n[sensing]\nenabled = true\n")
    rows = [[t, 0.0, 0.005, 0, 0, 0, 0, 1] for t in np.linspace(0.0, 0.5, 21)]
    device = write_device_csv(tmp_path / "op.csv", np.array(rows))
    out = tmp_path / "out"
    code = main(["teleop", str(task), "--device", str(device), "--headless", "--out", str(out),
                 "--no-progress"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "calibrating the contact detector" in captured.err
    assert "contact sensing: 0 detections" in captured.out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sensing"]["enabled"] is True and metrics["sensing"]["detections"] == 0
    assert metrics["teleop"]["states"].get("contact", 0) == 0


class LetGo:
    """Pushes along +x at 5 cm/s until the controller feels the rim, then commands zero."""

    def __init__(self) -> None:
        self.loop, self.felt = None, False

    def reset(self) -> None:
        self.felt = False

    def read(self, now: float) -> DeviceReading:
        if self.loop is not None and self.loop.teleop.state is State.CONTACT:
            self.felt = True
        v = 0.0 if self.felt else PUSH
        return DeviceReading(np.array([v, 0.0, 0.0, 0.0, 0.0, 0.0]), True, float(now))


def test_reregister_in_teleop_ends_on_the_true_opening(noisy_task, thresholds):
    """Opening 7 mm off, reaction "reregister", the operator letting go at the touch: the
    opening is re-registered (6.99 mm; the probe across feels no rim within the 37 mm it
    searches and comes back: following again at 24.8 s), Teleop follows again by itself,
    and the link axis ends 0.006 mm from the true opening; 3.6 N at most, one detection."""
    from cjik.experiments.metrics import compute, series
    from cjik.experiments.sensing import with_sensing
    from cjik.experiments.teleop import teleop_loop
    from cjik.sim.faults import Faults

    task = dataclasses.replace(
        with_sensing(noisy_task),
        faults=Faults(opening_error=(0.007, 0.0, 0.0), opening_frame="plate"),
        reaction=dataclasses.replace(noisy_task.reaction, mode="reregister"),
    )
    device = LetGo()
    loop = teleop_loop(task, device, solver="cj", duration=30.0, sensing=True,
                       thresholds=thresholds, options=TeleopOptions(supervisor=False))  # fmt: skip
    device.loop = loop
    log = loop.run()
    m, _ = compute(log, loop.scene.model)
    axis = series(log, loop.scene.model).axis_distance_mm
    s, contacts = m["sensing"], m["whole_run"]["contacts"]
    assert s["detections"] >= 1 and s["false_detections"] == 0
    assert contacts["max_force_n"] < 10.0 and contacts["longest_contact_s"] < 0.1
    assert "probing" in set(log.reaction_state)
    assert str(log.controller_state[-1]) == "following" and loop.teleop.reaction.following
    assert loop.teleop.reaction.outcome.startswith("re-registered")
    assert s["opening_moved_mm"] == pytest.approx(7.0, abs=0.1)
    assert axis[-1] < 0.05
