"""The supervisor (cjik.safety.supervisor): its rules, the controlled stop, and what it records."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

import cjik
from cjik.experiments import metrics
from cjik.experiments.build import build_loop
from cjik.experiments.taskfile import load_task
from cjik.limits import step_bounds
from cjik.safety.supervisor import STOP_STATUSES, Supervisor, SupervisorOptions
from cjik.sim.disturbances import Disturbance
from cjik.sim.faults import Faults, Stall
from cjik.sim.log import RunLog
from cjik.solvers import Status


@pytest.fixture(scope="module")
def paper():
    return load_task("paper_sine_x")


def _kinematic(task, **sim):
    return dataclasses.replace(task.sim, mode="kinematic", **sim)


# -- Must show: a stalled joint and a 5 mm opening error stop the arm before any contact -----
def test_stalled_joint_stops_before_any_contact(paper, caplog):
    """joint_3 stalls at 5 s of the paper's sine (physics): without the supervisor the
    link drifts off the opening and hits the plate at about 10 s; with it the arm stops
    at 5.05 s (rule axis_distance) and never touches."""
    faults = Faults(stall=Stall("joint_3", 5.0))
    bare = build_loop(paper, "qp", duration=12.0, faults=faults, supervisor=False)
    m_bare, _ = metrics.compute(bare.run(), bare.scene.model)
    assert m_bare["supervisor"]["first_contact_s"] < 12.0  # the fault is real: it touches

    loop = build_loop(paper, "qp", duration=12.0, faults=faults, supervisor=True)
    with caplog.at_level(logging.WARNING, logger="cjik.safety.supervisor"):
        log = loop.run()
    m, _ = metrics.compute(log, loop.scene.model)
    sup = m["supervisor"]
    assert log.stop_rule == sup["stop_rule"] == "axis_distance"
    assert 5.0 <= log.stop_time < 5.2  # within a few periods of the stall
    assert sup["stop_time_s"] < m_bare["supervisor"]["first_contact_s"]
    assert np.isnan(sup["first_contact_s"]) and sup["stop_before_contact"] is True
    assert m["whole_run"]["contacts"]["samples_with_contact"] == 0
    assert m["whole_run"]["contacts"]["physics_steps_with_contact"] == 0
    assert m["whole_run"]["axis_distance_mm"]["max"] < 2.0  # the ramp adds a little drift
    # the log says which rule fired, and when
    stop = [e for e in log.events if " stop " in e]
    assert len(stop) == 1 and stop[0].startswith(f"t={log.stop_time:.3f} s")
    assert "stop axis_distance: opening" in stop[0] and "> 0.5 mm" in stop[0]
    assert any("stop axis_distance" in r.getMessage() for r in caplog.records)
    k = int(round(log.stop_time * log.rate))
    assert set(log.supervisor[k:]) == {"stop"} and "stop" not in set(log.supervisor[:k])
    assert np.all(log.qdot_cmd[k + 4 :] == 0.0)  # ramped to zero in stop_time = 0.1 s


def test_opening_error_of_5_mm_stops_before_any_contact(paper):
    """The controller believes the opening 5 mm off (in the plate's plane): it would drive
    the link 5 mm off the true centre (kinematic check); the supervisor refuses at t = 0."""
    faults = Faults(opening_error=(0.005, 0.0, 0.0), opening_frame="plate")
    bare = build_loop(
        paper, "qp", duration=2.0, faults=faults, sim=_kinematic(paper), supervisor=False
    )
    m_bare, _ = metrics.compute(bare.run(), bare.scene.model)
    assert m_bare["whole_run"]["axis_distance_mm"]["max"] > 4.9

    loop = build_loop(paper, "cj", duration=3.0, faults=faults, supervisor=True)  # physics
    log = loop.run()
    m, _ = metrics.compute(log, loop.scene.model)
    assert log.stop_rule == "axis_distance" and log.stop_time == 0.0
    assert (
        log.events[0]
        == "t=0.000 s (k=0) stop axis_distance: opening 5 mm from the link axis > 0.5 mm"
    )
    assert m["supervisor"]["stop_before_contact"] is True
    assert m["whole_run"]["contacts"]["physics_steps_with_contact"] == 0
    assert m["whole_run"]["axis_distance_mm"]["max"] < 1e-6  # it never moved
    assert np.all(log.qdot_cmd == 0.0)


# -- the rules ---------------------------------------------------------------------------------
class Glitch(Disturbance):
    """The encoders return NaN for joint_2 at control step k."""

    def __init__(self, k: int) -> None:
        self.k = k

    def measure(self, k, q):
        if k != self.k:
            return q
        out = q.copy()
        out[2] = np.nan
        return out


def test_non_finite_measurement_stops_without_calling_the_solver(paper):
    glitch = Glitch(8)
    loop = build_loop(paper, "qp", duration=1.0, sim=_kinematic(paper), supervisor=True)
    loop.disturbances.append(glitch)
    log = loop.run()
    assert log.stop_rule == "non_finite" and log.stop_time == pytest.approx(8 * 0.025)
    assert "measured q is not finite at joint_2" in log.events[0]
    assert log.status[8] == "skipped" and np.all(np.isnan(log.qdot_solver[8]))
    assert np.all(np.isfinite(log.qdot_cmd))
    bare = build_loop(paper, "qp", duration=1.0, sim=_kinematic(paper), supervisor=False)
    bare.disturbances.append(Glitch(8))
    with pytest.raises(cjik.InvalidInputError, match="non-finite"):  # the solver refuses it
        bare.run()


class Sick:
    """A solver that reports ``status`` from step ``k`` on (its speeds are the real ones)."""

    def __init__(self, solver, k: int, status: Status) -> None:
        self.inner, self.k, self.status, self.calls = solver, k, status, 0
        self.name, self.constraint = solver.name, solver.constraint

    def solve(self, q, u, dt):
        sol = self.inner.solve(q, u, dt)
        self.calls += 1
        if self.calls > self.k:
            sol = dataclasses.replace(sol, status=self.status, message="test")
        return sol


@pytest.mark.parametrize("status", [Status.SINGULAR, Status.INFEASIBLE])
def test_solver_status_stops(paper, status):
    loop = build_loop(paper, "cj", duration=1.0, sim=_kinematic(paper), supervisor=True)
    loop.solver = Sick(loop.solver, 10, status)
    log = loop.run()
    assert log.stop_rule == "solver_status" and log.stop_time == pytest.approx(10 * 0.025)
    assert log.events[-1].endswith(f"stop solver_status: {status.value} (test)")


def test_limited_is_not_a_reason_to_stop(paper):
    loop = build_loop(paper, "qp", duration=0.5, sim=_kinematic(paper), supervisor=True)
    loop.solver = Sick(loop.solver, 2, Status.LIMITED)
    log = loop.run()
    assert log.stop_rule == "" and np.isnan(log.stop_time) and set(log.supervisor) == {"ok"}


def test_warning_level_records_without_stopping(paper):
    faults = Faults(opening_error=(0.0003, 0.0, 0.0), opening_frame="plate")
    loop = build_loop(
        paper, "qp", duration=1.0, sim=_kinematic(paper), faults=faults, supervisor=True
    )
    log = loop.run()
    assert log.stop_rule == "" and len(log.events) == 1
    assert "warn axis_distance: opening 0.3 mm from the link axis > 0.25 mm" in log.events[0]
    assert log.supervisor[0] == "warn"
    m, _ = metrics.compute(log, loop.scene.model)
    assert m["supervisor"]["warnings"] == 1 and m["supervisor"]["stopped"] is False


# -- the controlled stop -------------------------------------------------------------------------
def test_the_stop_ramps_the_last_command_and_keeps_its_direction(paper):
    """θ̇_k = s_k θ̇_ref with s_k = 1 − j/N: monotone to zero, inside the bounds, and
    A θ̇_k = s_k A θ̇_ref = s_k b (the analytic law's constraint scales with it)."""
    options = SupervisorOptions(stop_time=0.2)  # N = 8 periods at 40 Hz
    loop = build_loop(paper, "cj", duration=2.0, sim=_kinematic(paper), supervisor=options)
    loop.solver = Sick(loop.solver, 30, Status.SINGULAR)
    log = loop.run()
    ks = 30
    ref = log.qdot_cmd[ks - 1]
    assert np.linalg.norm(ref) > 1e-3
    scales = []
    for j in range(1, 12):
        cmd = log.qdot_cmd[ks - 1 + j]
        s = float(cmd @ ref / (ref @ ref))
        assert np.allclose(cmd, s * ref, atol=1e-15)  # the whole vector, one factor
        scales.append(s)
        lo, hi = step_bounds(loop.robot, log.q_measured[ks - 1 + j], loop.period)
        assert np.all(cmd <= hi + 1e-12) and np.all(cmd >= lo - 1e-12)
    assert np.allclose(scales, [max(0.0, 1 - j / 8) for j in range(1, 12)])
    assert log.discrete_residual[ks - 1] <= 5e-8  # θ̇_ref kept the solver's promise
    A = loop.constraint.jacobian(log.q_measured[ks - 1])
    b = A @ ref
    for j, s in enumerate(scales, start=1):
        assert np.allclose(A @ log.qdot_cmd[ks - 1 + j], s * b, atol=1e-15)


def test_supervisor_options_are_checked():
    with pytest.raises(cjik.InvalidInputError, match="must not exceed"):
        SupervisorOptions(stop_distance=1e-4, warn_distance=2e-4)
    with pytest.raises(cjik.InvalidInputError, match="unknown status 'ok'"):
        SupervisorOptions(stop_on=("ok",))
    with pytest.raises(cjik.InvalidInputError, match="stop_distance"):
        SupervisorOptions(stop_distance=float("nan"))
    assert "limits_exceeded" in STOP_STATUSES and "limited" not in STOP_STATUSES
    assert Supervisor().options == SupervisorOptions()


def test_the_log_keeps_the_events(paper, tmp_path):
    loop = build_loop(paper, "qp", duration=0.5, sim=_kinematic(paper), supervisor=True)
    loop.solver = Sick(loop.solver, 5, Status.FAILED)
    log = loop.run()
    again = RunLog.load(log.save(tmp_path / "trajectory.npz"))
    assert again.events == log.events and again.stop_rule == "solver_status"
    assert again.stop_time == log.stop_time and list(again.supervisor) == list(log.supervisor)
    assert np.array_equal(again.believed_axis_distance, log.believed_axis_distance)


# -- the stop with acceleration limits (the ros2_kortex profile) --------------------------------
class SickNow(Sick):
    """Sick, for a loop that passes the previous command (robots with acceleration limits)."""

    def solve(self, q, u, dt, previous=None):
        sol = self.inner.solve(q, u, dt, previous=previous)
        self.calls += 1
        if self.calls > self.k:
            sol = dataclasses.replace(sol, status=self.status, message="test")
        return sol


def test_the_stop_brakes_within_the_acceleration_limits():
    """A stop at speed (speed_limit, 0.75 s, the arm at 0.7 rad/s): the ramp is as steep as
    a_max allows and no steeper — zero after about max |θ̇_ref,i| / a_i (not stop_time = 0.1
    s) — and the link is kept in the opening while the arm brakes (measured: 0.08 µm; the
    fixed direction of the ramp alone took it 2.7 mm off)."""
    task = dataclasses.replace(load_task("speed_limit"), limits="ros2_kortex")
    loop = build_loop(task, "qp", duration=2.5, mode="kinematic", supervisor=True)
    loop.solver = SickNow(loop.solver, 30, Status.SINGULAR)
    log = loop.run()
    robot, T = loop.robot, loop.period
    assert log.stop_rule == "solver_status" and log.stop_time == pytest.approx(30 * T)
    cmd, a = log.qdot_cmd, robot.acceleration_limits
    change = np.abs(np.diff(np.vstack([np.zeros(robot.nv), cmd]), axis=0))
    assert np.all(change <= a * T * (1 + 1e-9) + 1e-15)
    for k in range(30, len(cmd)):
        lower, upper = step_bounds(robot, log.q_measured[k], T, cmd[k - 1])
        assert np.all(cmd[k] <= upper + 1e-15) and np.all(cmd[k] >= lower - 1e-15)
    ref = cmd[29]
    least = float(np.max(np.abs(ref) / a))
    moving = [k for k in range(30, len(cmd)) if np.any(cmd[k])]
    rest = (moving[-1] + 1 - 30) * T
    assert least > 0.5 and least - T <= rest <= 1.5 * least, (rest, least)
    assert np.all(cmd[moving[-1] + 1 :] == 0.0)
    assert max(loop.constraint.axis_distance(q) for q in log.q) <= 1e-6
    # the ramp keeps θ̇_ref's direction, up to the correction that holds the opening
    for k in moving[: len(moving) // 2]:
        cos = cmd[k] @ ref / (np.linalg.norm(cmd[k]) * np.linalg.norm(ref))
        assert cos > 0.9, (k, cos)


def test_the_ramp_without_a_measurement_keeps_the_acceleration_limits():
    robot = cjik.load_robot("rosi_gen3", limits="ros2_kortex")
    sup = Supervisor()
    sup.reset(robot, 0.025)
    solution = cjik.make_solver("qp", robot, cjik.InsertionConstraint(robot)).solve(
        robot.q_home, np.r_[0.05, 0, 0, 0, 0, 0], 0.025
    )
    solution = dataclasses.replace(solution, qdot=np.r_[0.0, 0.5, 0, 0, 0, 0, 0, 0])
    sup.step(0, 0.0, robot.q_home, 0.0, solution)
    cmd, state = sup.step(1, 0.025, np.full(8, np.nan), np.nan, None)  # non_finite: stop
    assert state == "stop" and cmd[1] == pytest.approx(0.475)  # 1.0 rad/s² · 0.025 s less
