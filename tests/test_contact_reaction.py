"""Contact sensing in the closed loop and the reaction to a detection (cjik.sensing.contact,
cjik.sensing.reaction, the [sensors] / [sensing] tables, the metrics' ``sensing`` block).

The physics cases run the paper's task with the opening registered 7 mm off along the
plate's u axis (the link reaches the rim at 27.8 s) and the Gen3-like torque noise
σ = 0.1 N·m on joints 1-4, 0.05 N·m on 5-7, calibrated on a contact-free run of the task
on another noise seed. Tolerances: the measured value with a small margin (in comments).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import cjik
from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError, TaskFileError
from cjik.experiments.build import build_loop, calibrate_task
from cjik.experiments.metrics import compute
from cjik.experiments.sensing import with_sensing
from cjik.experiments.taskfile import load_task
from cjik.sensing import Thresholds
from cjik.sensing.contact import SensingOptions, load_thresholds, save_thresholds
from cjik.sensing.force import LateralForce
from cjik.sensing.reaction import REARM_TIME, SETTLE_TIME, ContactReaction, ReactionOptions
from cjik.sim.faults import Faults
from cjik.sim.torques import SensorOptions

NOISE = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05)  # [N·m]
OFF_7MM = Faults(opening_error=(0.007, 0.0, 0.0), opening_frame="plate")


def _force(vector) -> LateralForce:
    f = np.asarray(vector, dtype=float)
    return LateralForce(
        force=f, components=f[:2], magnitude=float(np.linalg.norm(f)),
        direction=math.atan2(f[1], f[0]), axial=0.0, fit_error=0.0, sigma_min=0.1,
        damping=0.0, point=np.zeros(3),
    )  # fmt: skip


@pytest.fixture
def engaged(robot) -> tuple[InsertionConstraint, np.ndarray]:
    c = InsertionConstraint(robot)
    c.engage(robot.q_home)
    return c, robot.q_home.copy()


# -- the reaction, alone ----------------------------------------------------------------------
def test_stop_backs_off_along_the_force_then_holds(engaged):
    """o moves at ``speed`` along f̂ until it has moved ``backoff`` with the contact released;
    while the contact is still felt it goes on, to max_backoff at most; then it holds."""
    c, q = engaged
    o0 = np.array(c.opening)
    options = ReactionOptions(backoff=0.002, max_backoff=0.004, speed=0.01)
    reaction = ContactReaction(options, c)
    assert reaction.trigger(_force([0.0, 3.0, 4.0]), q)
    assert reaction.state == "backing_off" and not reaction.following
    for _ in range(8):  # 8 × 25 ms × 10 mm/s = 2 mm, still in contact
        reaction.step(0.025, contact=True)
    assert reaction.state == "backing_off"
    assert np.allclose(c.opening, o0 + 0.002 * np.array([0.0, 0.6, 0.8]), atol=1e-12)
    reaction.step(0.025, contact=False)  # released at the planned 2 mm: hold
    assert reaction.state == "holding"
    assert np.allclose(reaction.moved, 0.002 * np.array([0.0, 0.6, 0.8]), atol=1e-12)
    # felt again while holding: on along f̂, never past max_backoff
    for _ in range(20):
        reaction.step(0.025, contact=True)
    assert np.linalg.norm(reaction.moved) == pytest.approx(0.004, abs=1e-12)
    assert reaction.state == "holding"
    reaction.resume()
    assert reaction.following


class _RoundHole:
    """An analytic clearance model for the reaction: the link is a point at q (world, 3)
    of radius ρ in a round hole of radius R in the plane z = 0, centred where the plate is
    placed: δ(q) = R − ρ − |q − P| (in the plane)."""

    class geometry:
        inradius = 0.02

    placed = True

    def __init__(self, centre, clearance=0.004):
        self.plate = (np.array(centre, dtype=float), np.eye(3))
        self.gap = clearance  # R − ρ

    def distance(self, q):
        d = np.asarray(q, dtype=float)[:2] - self.plate[0][:2]
        return self.gap - float(np.hypot(*d))

    def place(self, centre, axes):
        self.plate = (np.array(centre, dtype=float), np.array(axes, dtype=float))


class _Axis:
    """The constraint as the reaction sees it: the believed opening o, held by the link's
    axis (the touch comes from the posture, d below, not from the axis leaving o)."""

    def __init__(self, o):
        self.opening = np.array(o, dtype=float)

    def move_opening(self, o):
        self.opening = np.array(o, dtype=float)

    def axis_distance(self, q):
        return 0.0


def _reregister(error, push, options, dt=0.001, seconds=20.0):
    """The link sits at o + d, d growing at ``push`` [m/s] until a touch (the operator's
    motion; frozen from then on); the true hole is off the believed one by ``error``
    (less than the 4 mm clearance: the run starts free). Each step [1 ms]: the reaction advances, and a touch of the true rim is a detection
    (its rising edge a trigger, with the model's gap-opening direction). Returns the
    reaction, the constraint, the true centre and the touches (o at each)."""
    o0 = np.zeros(3)
    true_centre = o0 + np.array([*error, 0.0])
    model, c = _RoundHole(o0), _Axis(o0)
    truth = _RoundHole(true_centre)
    reaction = ContactReaction(options, c, model)
    d, touching, touches = np.zeros(3), False, []
    assert truth.distance(o0) > 0.0
    for _ in range(int(seconds / dt)):
        if not touches:  # the operator pushes until the first touch, then stands
            d = d + np.array([*push, 0.0]) * dt
        q = c.opening + d
        now = truth.distance(q) <= 0.0
        if now and not touching:
            away = model.plate[0] - q
            away = away / np.linalg.norm(away) if np.linalg.norm(away) > 0 else None
            f = true_centre - q
            if reaction.trigger(_force(f / np.linalg.norm(f)), q, away):
                touches.append(c.opening.copy())
        touching = now
        reaction.step(dt, touching)
        if reaction.following and touches and not touching:
            break
    return reaction, c, true_centre, touches


@pytest.mark.parametrize(
    "error, push",
    [((-0.003, 0.0), (0.002, 0.0)),          # the error along the push: one touch says it
     ((-0.002, 0.0022), (0.002, 0.0)),       # partly across it: the probe measures the rest
     ((0.0015, -0.0025), (-0.0015, 0.0012))],
)  # fmt: skip
def test_reregister_finds_the_true_centre_from_two_touches(error, push):
    """In a round hole (an analytic model), the believed opening ends on the true centre
    within 5 µm (the probe's step at 1.5 mm/s and 1 ms), after two touches, whatever the
    error's direction against the first touch's."""
    options = ReactionOptions(mode="reregister", speed=0.01, probe_speed=0.0015)
    reaction, c, true_centre, touches = _reregister(error, push, options)
    assert reaction.following and len(touches) == 2, reaction.outcome
    assert reaction.outcome.startswith("re-registered") and "from 2 touches" in reaction.outcome
    assert np.linalg.norm(c.opening - true_centre) < 5e-6
    # the model's plate moved with the opening
    assert np.allclose(reaction.clearance.plate[0], c.opening)


def test_reregister_declines_a_shift_beyond_max_shift():
    """An error the model explains only with more than max_shift: back off and hold."""
    options = ReactionOptions(mode="reregister", max_shift=0.002)
    reaction, c, _, touches = _reregister((-0.003, 0.0), (0.002, 0.0), options, seconds=2.0)
    assert len(touches) == 1 and reaction.state == "holding"
    assert reaction.outcome.startswith("not re-registered: the touch needs a 3.0 mm shift")
    assert np.linalg.norm(reaction.moved) == pytest.approx(options.backoff, abs=1e-9)


def test_a_touch_on_the_way_ends_the_re_registration_in_a_hold():
    """A new touch while the opening moves to a re-registration's answer (the answer does
    not hold where the arm is): no further legs — it backs off ``backoff`` along the new
    touch's direction, as "stop" does, and holds, and the outcome says so. A detection
    within REARM_TIME of the last contact is the touch the leg began at, felt again: it is
    ignored, and so is one on leg 1 (which leaves the first touch)."""
    options = ReactionOptions(mode="reregister")
    model, c = _RoundHole(np.zeros(3)), _Axis(np.zeros(3))
    reaction = ContactReaction(options, c, model)
    q = np.zeros(3)  # 4 mm from the model's rim: leg 1 is 4 mm along −x
    assert reaction.trigger(_force([-1.0, 0.0, 0.0]), q, np.array([-1.0, 0.0, 0.0]))
    reaction.step(0.001, True)  # leg 1 planned and begun
    for _ in range(int(REARM_TIME / 0.001) + 1):
        reaction.step(0.001, False)
    assert not reaction.trigger(_force([-1.0, 0.0, 0.0]), q, None)  # on leg 1: ignored
    reaction._leg = "fit"  # (on the leg to a fitted centre)
    reaction.step(0.001, True)
    assert not reaction.trigger(_force([-1.0, 0.0, 0.0]), q, None)  # the same touch
    for _ in range(int(REARM_TIME / 0.001) + 1):  # the rim left behind
        reaction.step(0.001, False)
    assert reaction.state == "reregistering" and reaction.outcome == ""
    o = c.opening.copy()
    assert reaction.trigger(_force([0.0, -2.0, 0.0]), q, None)  # felt again, along −y
    assert reaction.state == "backing_off" and "touched again" in reaction.outcome
    for _ in range(2000):
        reaction.step(0.001, False)
    assert reaction.state == "holding"
    assert np.allclose(c.opening - o, [0.0, -options.backoff, 0.0], atol=1e-9)


def test_reregister_without_a_probe_is_one_touch():
    """probe = false: the least correction that explains the first touch (along a_1)."""
    options = ReactionOptions(mode="reregister", probe=False)
    reaction, c, true_centre, touches = _reregister((-0.002, 0.0022), (0.002, 0.0), options)
    assert len(touches) == 1 and reaction.following
    # the link touched the true rim at d = (d_x, 0), d_x = e_x + √(gap² − e_y²); the model's
    # rim is moved along a_1 = −x̂ onto that touch (by gap − d_x): across it nothing is known
    d_x = -0.002 + math.sqrt(0.004**2 - 0.0022**2)
    assert np.allclose(c.opening, [-(0.004 - d_x), 0.0, 0.0], atol=2e-6)
    assert np.linalg.norm(c.opening - true_centre) > 0.002


def test_reaction_holds_without_a_direction_or_control(engaged):
    c, q = engaged
    reaction = ContactReaction(ReactionOptions(min_force=0.5), c)
    reaction.trigger(_force([0.1, 0.0, 0.0]), q)  # too small, no model: no direction
    assert reaction.state == "holding" and not np.any(reaction.direction)
    reaction.step(0.025, contact=True)
    assert np.allclose(reaction.moved, 0.0)
    # the controller is off its own axis by more than the back-off: it stops
    far = ContactReaction(ReactionOptions(), c)
    c.move_opening(np.array(c.opening) + [0.0, 0.01, 0.0])
    far.trigger(_force([5.0, 0.0, 0.0]), q)
    assert far.state == "holding"
    none = ContactReaction(ReactionOptions(mode="none"), c)
    assert not none.trigger(_force([5.0, 0.0, 0.0]), q) and none.following


def test_reflex_yields_along_the_residual(engaged):
    """θ̇_i = clip(K_R r_i, ±reflex_speed) on the measured joints, zero on the others."""
    c, _ = engaged
    reaction = ContactReaction(ReactionOptions(reflex=0.2, reflex_speed=0.05), c)
    r = np.array([0.1, -0.5, 0.0, 1.0, -0.2, 0.0, 0.05])
    index = np.arange(1, 8)  # joint_1 … joint_7 after flipper_height
    qdot = reaction.reflex(r, index, 8)
    assert qdot[0] == 0.0
    assert np.allclose(qdot[1:], [0.02, -0.05, 0.0, 0.05, -0.04, 0.0, 0.01], atol=1e-15)
    with pytest.raises(InvalidInputError):
        reaction.reflex(r[:3], index, 8)


@pytest.mark.parametrize(
    "kwargs",
    [dict(mode="back"), dict(backoff=0.0), dict(backoff=0.004, max_backoff=0.002),
     dict(speed=float("nan")), dict(min_force=-1.0), dict(reflex=-0.1), dict(reflex_speed=0.0),
     dict(probe="yes"), dict(probe_speed=0.0), dict(max_shift=-0.01)],
)  # fmt: skip
def test_bad_reaction_options(kwargs):
    with pytest.raises(InvalidInputError):
        ReactionOptions(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [dict(gain=0.0), dict(margin=0.5), dict(release=1.0), dict(rule="rk4"),
     dict(enabled="yes"), dict(offset_time=-1.0)],
)  # fmt: skip
def test_bad_sensing_options(kwargs):
    with pytest.raises(InvalidInputError):
        SensingOptions(**kwargs)


def test_thresholds_file_round_trip_and_bad_files(tmp_path):
    th = Thresholds(on=[0.1, 0.2], off=[0.05, 0.1], offset=[0.01, -0.02], peak=[0.06, 0.13])
    path = save_thresholds(tmp_path / "t.json", th, task="x")
    back, about = load_thresholds(path)
    assert np.array_equal(back.on, th.on) and np.array_equal(back.offset, th.offset)
    assert np.array_equal(back.peak, th.peak) and about == {"task": "x"}
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "other.json").write_text(json.dumps({"format": "x"}))
    record = json.loads(path.read_text())
    record["on"] = [0.1, -1.0]
    (tmp_path / "neg.json").write_text(json.dumps(record))
    for name in ("missing.json", "bad.json", "other.json", "neg.json"):
        with pytest.raises(InvalidInputError):
            load_thresholds(tmp_path / name)


# -- the task file ------------------------------------------------------------------------------
def _task_file(tmp_path, extra: str):
    text = (load_task("paper_sine_x").path.read_text()) + "\n" + extra
    path = tmp_path / "t.toml"
    path.write_text(text)
    return path


def test_sensing_tables(tmp_path):
    task = load_task(
        _task_file(
            tmp_path,
            "[sensors]\ntorque_noise = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05]\n"
            "torque_drift = 0.001\nseed = 4\n"
            '[sensing]\nenabled = true\nreaction = "reregister"\nbackoff = 0.003\n'
            'thresholds = "th.json"\n',
        )
    )
    assert task.sensors == SensorOptions(torque_noise=NOISE, torque_drift=0.001, seed=4)
    assert task.sensing.enabled and task.reaction.mode == "reregister"
    assert task.reaction.backoff == 0.003
    assert task.sensing.thresholds == str((tmp_path / "th.json").resolve())
    assert not load_task("paper_sine_x").sensing.enabled  # off unless asked
    for bad, key in (
        ('[sensing]\nreaction = "back"\n', "sensing"),
        ("[sensing]\nenabeld = true\n", "enabeld"),
        ("[sensors]\ntorque_noise = -0.1\n", "torque_noise"),
        ("[sensing]\nenabled = true\nthresholds = 'nope.json'\n", "thresholds"),
    ):
        with pytest.raises(TaskFileError, match=key):
            build_loop(load_task(_task_file(tmp_path, bad)))


# -- in the closed loop -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def noisy_task():
    task = load_task("paper_sine_x")
    return dataclasses.replace(task, sensors=SensorOptions(torque_noise=NOISE, seed=3))


@pytest.fixture(scope="module")
def thresholds(noisy_task):
    th, about = calibrate_task(noisy_task, "cj")
    # the residual's rms is the noise low-passed by the observer: 0.016 / 0.0079 N·m
    assert np.allclose(about["rms"][:4], 0.016, rtol=0.05)
    assert np.allclose(about["rms"][4:], 0.0079, rtol=0.05)
    return th


def _run(task, thresholds, reaction="stop", sensing=True, duration=None):
    task = with_sensing(task, enabled=sensing)
    task = dataclasses.replace(task, reaction=dataclasses.replace(task.reaction, mode=reaction))
    loop = build_loop(task, "cj", faults=OFF_7MM, supervisor=False, thresholds=thresholds,
                      duration=duration)  # fmt: skip
    log = loop.run()
    return log, compute(log, loop.scene.model)[0]


def test_a_touch_is_felt_and_left(noisy_task, thresholds):
    """Opening 7 mm off: detecting only, the link presses on the rim up to 126 N for 6.0 s
    of contact; with the reaction the touch is detected 3 ms after MuJoCo's first contact,
    the link backs off 2 mm and holds: 1.4 N at most, 30 ms of contact, no false
    detection, the force estimate within 20 % + 1 N of MuJoCo's lateral force at every
    step in contact."""
    log, m = _run(noisy_task, thresholds, reaction="none", duration=30.0)  # detect only
    blind, s = m["whole_run"]["contacts"], m["sensing"]
    assert blind["max_force_n"] > 100.0 and blind["longest_contact_s"] > 1.0
    assert s["enabled"] and s["detections"] >= 1 and 0.0 <= s["detection_delay_s"] <= 0.02
    # pressed on for 6 s, up to 76 N lateral: the estimate within 20 % + 1 N at every
    # contact step (median 3.0 % off, the largest error 7.7 N)
    assert s["peak_lateral_force_n"] > 60.0 and s["force_estimate_within_bound"] == 1.0
    rows = log.force_samples[log.force_samples[:, 7] > 0.5]
    true = np.linalg.norm(rows[:, 4:7], axis=1)
    error = np.linalg.norm(rows[:, 1:4] - rows[:, 4:7], axis=1)
    assert np.median(error[true > 5.0] / true[true > 5.0]) < 0.05

    log, m = _run(noisy_task, thresholds, duration=30.0)
    s, contacts = m["sensing"], m["whole_run"]["contacts"]
    assert s["detections"] == 1 and s["false_detections"] == 0
    assert 0.0 <= s["detection_delay_s"] <= 0.02
    assert contacts["max_force_n"] < 3.0 and contacts["longest_contact_s"] <= 0.05
    assert s["force_estimate_within_bound"] == 1.0
    assert s["reaction_state"] == "holding"
    assert s["opening_moved_mm"] == pytest.approx(2.0, abs=0.3)
    # holding: zero speeds to the drives from the first holding sample on
    held = np.flatnonzero(log.reaction_state == "holding")
    assert held.size and np.all(log.qdot_cmd[held] == 0.0)


def test_reregister_puts_the_opening_where_the_rim_is(noisy_task, thresholds, tmp_path):
    """Opening 7 mm off, reaction "reregister": the first touch (27.8 s) moves the opening
    6.94 mm along the model's gap direction, the probe across touches the rim again
    (35.3 s, at 1.5 mm/s near the rim), the fit of both touches moves it to the true
    centre and the task goes on: the run ends with the link axis 0.020 mm from the true
    opening, no contact after the fit; 2.2 N at most (the probe's touch), 30 ms of contact
    at most, two detections and no false one, the force estimate within 20 % + 1 N of
    MuJoCo's at every contact step."""
    log, m = _run(noisy_task, thresholds, reaction="reregister")
    s, whole = m["sensing"], m["whole_run"]
    contacts = whole["contacts"]
    assert s["detections"] == 2 and s["false_detections"] == 0
    assert 0.0 <= s["detection_delay_s"] <= 0.02
    assert contacts["max_force_n"] < 3.0 and contacts["longest_contact_s"] <= 0.05
    assert whole["axis_distance_mm"]["final"] < 0.05
    assert s["force_estimate_within_bound"] > 0.9
    states = list(log.reaction_state)
    assert "probing" in states and states[-1] == "following"
    done = len(states) - states[::-1].index("reregistering")  # the fit's leg is over
    assert np.all(log.contact_force[done:] == 0.0)
    # the opening moved by the fault: 7 mm along the plate's u axis, back (within 0.1 mm)
    assert s["opening_moved_mm"] == pytest.approx(7.0, abs=0.1)
    outcome = s["reaction_outcome"]  # "re-registered by 6.98 mm from 2 touches"
    assert outcome.startswith("re-registered by ") and outcome.endswith(" mm from 2 touches")
    assert float(outcome.split()[2]) == pytest.approx(6.98, abs=0.05)
    reloaded = cjik.RunLog.load(log.save(tmp_path / "run.npz"))
    assert reloaded.reaction_outcome == outcome
    # cjik run's table ends with the sensing line, the outcome in it
    from cjik.cli.format import format_run

    last = format_run(m).splitlines()[-1]
    assert last.startswith("contact sensing: 2 detections (first at 27.8") and outcome in last


@pytest.mark.parametrize(
    "faults, gain",
    [(Faults(slip=0.5), 0.5),                  # h_true − h_0 = (1 − s)(h_read − h_0)
     (Faults(flipper_scale=1.05), 1 / 1.05)],  # h_read = σ h_true, ḣ_true = ḣ_sent / σ
)  # fmt: skip
def test_reregister_reads_the_height_with_the_gain_the_rim_says(
    noisy_task, thresholds, faults, gain
):
    """Faults of the platform's height that the encoders cannot see (track slip 50 %: the
    first touch at 28.8 s; l_f 5 % long: at 27.0 s, registered 8 mm off along the link):
    no shift in the plate up to max_shift explains the first touch, so leg 1 goes along the
    normal, the probe across touches again (at 1.5 mm/s all the way), and the fit of both
    finds the height's gain the fault has — 0.5005 against 0.5, 0.9525 against 1/1.05 —
    and the plate's depth (0.00 / 7.97 mm along n). The task then goes on (the run is
    longer by the pause) and ends with the link axis 0.001 / 0.000 mm from the true
    opening, no contact after the fit, 1.1 / 2.4 N at most. With the supervisor on and no
    stop: the controller's flipper bounds are those of the height it reads
    (cjik.limits.HeightReading), so the flippers' command stays within their own bounds at
    the height their encoders read (the speed-use metric), also where the slip's legs take
    them to their upper end. The slip's corrected height is the chassis' own to 0.06 mm (the
    fitted gain's 0.0005 over the height's 0.1 m: 0.052 mm)."""
    task = with_sensing(noisy_task)
    task = dataclasses.replace(task, reaction=dataclasses.replace(task.reaction, mode="reregister"))
    loop = build_loop(task, "cj", faults=faults, supervisor=True, thresholds=thresholds)
    log = loop.run()
    m = compute(log, loop.scene.model)[0]
    s, whole = m["sensing"], m["whole_run"]
    assert log.stop_rule == "" and loop.solver.height_reading is not None
    assert whole["speed_limits"]["samples_over_limit"] == 0
    assert whole["speed_limits"]["max_use"] <= 1.0 + 1e-9
    assert loop.reaction.height_gain == pytest.approx(gain, abs=0.002)
    assert s["detections"] == 2 and s["false_detections"] == 0
    assert whole["contacts"]["max_force_n"] < 3.0
    assert whole["contacts"]["longest_contact_s"] <= 0.05
    assert whole["axis_distance_mm"]["final"] < 0.05
    assert s["force_estimate_within_bound"] == 1.0
    states = list(log.reaction_state)
    assert "probing" in states and states[-1] == "following"
    done = len(states) - states[::-1].index("reregistering")
    assert np.all(log.contact_force[done:] == 0.0)
    f = loop.robot.flipper_index
    if faults.slip:  # h_c = h_0 + g (h − h_0) is the chassis' height (l_f: up to the depth)
        assert np.max(np.abs(log.q_measured[done:, f] - log.q[done:, f])) < 6e-5  # 0.052 mm
    # the run went on for as long as the re-registration paused the task (the task ended):
    # the reaction, and the link's settling on the opening after it (at most SETTLE_TIME)
    paused = np.count_nonzero(log.reaction_state != "following") / log.rate
    assert 40.0 + paused - 1.0 / log.rate <= log.t[-1] <= 40.0 + paused + SETTLE_TIME
    assert f"the height read × {loop.reaction.height_gain:.3f}" in s["reaction_outcome"]


def test_the_height_gain_is_read_and_sent_both_ways(robot):
    """reading(): h_c = h_0 + g (h − h_0) from the first reading on; command(): ḣ / g, and
    where that is beyond the flippers' step bound at the measured height the whole θ̇
    scaled down with it; q and θ̇ themselves while g = 1; registered() forgets both."""
    c = InsertionConstraint(robot)
    c.engage(robot.q_home)
    reaction = ContactReaction(ReactionOptions(mode="reregister"), c)
    i, dt = robot.flipper_index, 0.025
    q0 = robot.q_home.copy()
    assert reaction.reading(q0) is q0  # anchors h_0, no gain yet
    qdot = np.full(robot.nv, 0.01)
    assert reaction.command(qdot, dt) is qdot
    reaction.height_gain = 0.5
    q = q0.copy()
    q[i] += 0.02
    read = reaction.reading(q)
    assert read[i] == pytest.approx(q0[i] + 0.01, abs=1e-15)
    assert np.array_equal(np.delete(read, i), np.delete(q, i))
    sent = reaction.command(qdot, dt)
    assert sent[i] == pytest.approx(0.02) and np.array_equal(np.delete(sent, i), np.delete(qdot, i))
    _, top = robot.flipper.height_step_bounds(q[i], dt)  # at the measured height
    fast = qdot.copy()
    fast[i] = top  # sent: 2 top, beyond the bound: all of θ̇ at half speed
    sent = reaction.command(fast, dt)
    assert sent[i] == pytest.approx(top)
    assert np.allclose(np.delete(sent, i), 0.5 * np.delete(fast, i))
    reaction.registered()
    assert reaction.height_gain == 1.0 and reaction.reading(q) is q


def test_sensing_without_a_contact_changes_nothing(noisy_task, thresholds):
    """Detect-only sensing on a contact-free run: the same run, step for step."""
    plain = build_loop(noisy_task, "cj", duration=2.0).run()
    task = with_sensing(noisy_task)
    task = dataclasses.replace(task, reaction=dataclasses.replace(task.reaction, mode="none"))
    sensed = build_loop(task, "cj", duration=2.0, thresholds=thresholds).run()
    assert np.array_equal(plain.q, sensed.q) and np.array_equal(plain.qdot_cmd, sensed.qdot_cmd)
    assert sensed.sensing and not np.any(sensed.sensing_contact) and sensed.detections.size == 0


def test_no_false_detection_with_offsets_and_drift():
    """Sensor offsets up to 0.5 N·m (there at the calibration, which removes them) and a
    drift of 5e-4 N·m/s after it (taken up by the detector's offset tracking, 30 s): no
    detection on 20 s of the paper's task. (600 s of it: none either; README.)"""
    task = load_task("paper_sine_x")
    sensors = SensorOptions(
        torque_noise=NOISE, torque_offset=(0.5, -0.4, 0.3, -0.5, 0.2, -0.1, 0.25),
        torque_drift=5e-4, seed=11,
    )  # fmt: skip
    task = dataclasses.replace(task, sensors=sensors)
    th, _ = calibrate_task(task, "cj", duration=20.0)
    assert np.allclose(th.offset, -np.array(sensors.torque_offset), atol=0.02)
    log = build_loop(with_sensing(task), "cj", duration=20.0, thresholds=th).run()
    assert log.detections.size == 0 and not np.any(log.sensing_contact)


def test_sensing_needs_physics(noisy_task, thresholds):
    with pytest.raises(TaskFileError, match="physics"):
        build_loop(with_sensing(noisy_task), "cj", mode="kinematic", thresholds=thresholds)
    with pytest.raises(InvalidInputError, match="physics"):
        calibrate_task(
            dataclasses.replace(
                noisy_task, sim=dataclasses.replace(noisy_task.sim, mode="kinematic")
            )
        )


def test_wrong_thresholds_are_refused(noisy_task):
    with pytest.raises(TaskFileError, match="thresholds"):
        build_loop(with_sensing(noisy_task), "cj", thresholds=Thresholds([0.1], [0.05], [0.0]))
    assert cjik.sensing.ContactSensing  # (the public name)


def test_calibrate_contact_cli(tmp_path, capsys):
    """``cjik calibrate-contact``: a thresholds file the loader reads, one line per joint;
    the noise-free task's thresholds are the floor (0.05 N·m), its peaks round-off."""
    from cjik.cli.main import main

    out = tmp_path / "th.json"
    assert main(["calibrate-contact", "paper_sine_x", "--duration", "2", "--out", str(out)]) == 0
    th, about = load_thresholds(out)
    assert np.all(th.on == 0.05) and np.all(th.peak < 1e-3) and about["task"] == "paper_sine_x"
    printed = capsys.readouterr().out
    assert printed.count("joint_") == 7 and str(out) in printed
    assert main(["calibrate-contact", "no_such_task"]) == 1


def test_the_readme_sensing_tables_load(tmp_path):
    """The README's [sensors] / [sensing] example, appended to the paper's task, loads
    with what it says (the commented options are the defaults)."""
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    start = readme.index("```toml\n[sensors]")
    block = readme[start + len("```toml\n") : readme.index("```", start + 7)]
    task = load_task(_task_file(tmp_path, block))
    assert task.sensing.enabled and task.reaction.mode == "stop"
    assert task.sensors.torque_noise == NOISE
    defaults = ReactionOptions()
    assert task.reaction == dataclasses.replace(defaults, mode="stop")
    for line in block.splitlines():  # every commented default is the code's
        if line.startswith("# ") and "=" in line and "thresholds" not in line:
            for pair in line[2:].split("  "):
                key, value = (x.strip() for x in pair.split("="))
                record = task.sensing if hasattr(task.sensing, key) else task.reaction
                expected = {"true": True, "false": False}.get(value)
                assert getattr(record, key) == (float(value) if expected is None else expected), key
