"""The robot's limits as one record with named profiles (cjik.model.limits), and the step
bounds with the acceleration part (cjik.limits): the equations, the precedence of the speed
and the range, bounds never empty, zero outside them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import cjik
from cjik.limits import HeightReading, StepBounds, can_stop, slowest, step_bounds
from cjik.model.limits import PROFILES, JointLimits, limit_profiles

DT = 0.025
GEN3 = tuple(f"joint_{k}" for k in range(1, 8))


@pytest.fixture(scope="module")
def kortex():
    return cjik.load_robot("rosi_gen3", limits="ros2_kortex")


def test_the_profiles_and_their_figures(robot, kortex):
    assert limit_profiles() == ("urdf", "ros2_kortex") == tuple(PROFILES)
    assert cjik.limit_profiles() == limit_profiles() and cjik.JointLimits is JointLimits
    # "urdf", the default: today's speeds, no acceleration limit
    assert robot.limits.profile == "urdf"
    assert robot.velocity_limits.tolist()[1:] == [1.3963] * 4 + [1.2218] * 3
    assert np.all(np.isinf(robot.acceleration_limits)) and not robot.limits.bounds_acceleration
    # ros2_kortex: kortex_description/arms/gen3/7dof/config/joint_limits.yaml
    i = [kortex.joint_index(j) for j in GEN3]
    assert kortex.velocity_limits[i].tolist() == [0.8727] * 7
    assert kortex.acceleration_limits[i].tolist() == [1.0] * 4 + [10.0] * 3
    assert kortex.limits.bounds_acceleration
    # the flipper height: its derived speed in both, l_f · 1.0 rad/s² in ros2_kortex
    f = kortex.flipper_index
    assert kortex.velocity_limits[f] == robot.velocity_limits[f] == pytest.approx(0.3 * math.pi / 4)
    assert kortex.acceleration_limits[f] == pytest.approx(0.3) and math.isinf(
        robot.acceleration_limits[f]
    )
    # ranges from the model, efforts from the URDF (39 / 9 N·m), none for the platform
    for r in (robot, kortex):
        assert np.array_equal(r.limits.lower, r.position_limits[0])
        assert np.array_equal(r.limits.upper, r.position_limits[1])
        assert r.limits.effort[i].tolist() == [39.0] * 4 + [9.0] * 3 and math.isinf(
            r.limits.effort[f]
        )
        assert r.model.velocityLimit.tolist() == r.velocity_limits.tolist()
    assert kortex.limits.of("joint_5") == {
        "velocity": 0.8727, "acceleration": 10.0, "lower": -math.inf, "upper": math.inf,
        "effort": 9.0,
    }  # fmt: skip
    assert "joint_limits.yaml" in kortex.limits.source
    ten = cjik.load_robot("rosi_gen3_10dof", limits="ros2_kortex")
    for j in ("chassis_roll", "chassis_pitch"):
        assert ten.limits.of(j)["velocity"] == 0.2 and ten.limits.of(j)["acceleration"] == 1.0
    assert np.all(np.isinf(cjik.load_robot("rosi_gen3_10dof").acceleration_limits))


def test_the_record_is_immutable_and_checked(kortex):
    lim = kortex.limits
    with pytest.raises(dataclasses.FrozenInstanceError):
        lim.profile = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        lim.velocity[1] = 2.0
    with pytest.raises(ValueError):
        kortex.acceleration_limits[1] = 2.0
    good = {f.name: getattr(lim, f.name) for f in dataclasses.fields(JointLimits)}
    assert JointLimits(**good) == lim and JointLimits(**{**good, "profile": "custom"}) != lim
    bad = [
        ({"velocity": np.zeros(8)}, "speeds must be finite and > 0"),
        ({"velocity": np.full(8, np.inf)}, "speeds must be finite and > 0"),
        ({"acceleration": -np.ones(8)}, "acceleration limits must be > 0"),
        ({"acceleration": np.full(8, np.nan)}, "NaN"),
        ({"effort": np.zeros(8)}, "effort limits must be > 0"),
        ({"velocity": np.ones(7)}, r"shape \(8,\)"),
        ({"lower": np.ones(8), "upper": np.zeros(8)}, "lower > upper"),
        ({"joint_names": ("a",) * 8}, "not distinct"),
        ({"velocity": ["fast"] * 8}, "numeric"),
    ]
    for change, match in bad:
        with pytest.raises(cjik.InvalidInputError, match=match):
            JointLimits(**{**good, **change})


def test_profiles_by_name_and_bad_names(robot):
    with pytest.raises(cjik.UnknownNameError) as info:
        cjik.load_robot("rosi_gen3", limits="ros2")
    assert str(info.value) == "unknown limit profile 'ros2'; valid names: ros2_kortex, urdf"
    assert info.value.valid == ["ros2_kortex", "urdf"]
    for bad in (None, 3, ""):
        with pytest.raises(cjik.UnknownNameError, match="limit profile"):
            cjik.load_robot("rosi_gen3", limits=bad)  # type: ignore[arg-type]
    # a record of this robot's joints is taken as it is; another robot's is refused
    custom = dataclasses.replace(robot.limits, profile="custom", acceleration=np.full(8, 2.0))
    mine = cjik.load_robot("rosi_gen3", limits=custom)
    assert mine.limits is custom and mine.acceleration_limits.tolist() == [2.0] * 8
    with pytest.raises(cjik.ModelError, match="the limits are for the joints"):
        cjik.load_robot("rosi_gen3_10dof", limits=custom)
    # a profile that names joints the robot lacks
    from cjik.model.limits import profile_limits

    with pytest.raises(cjik.ModelError, match="needs the joints joint_1"):
        profile_limits("ros2_kortex", ("a", "b"), [1.0, 1.0], [-1, -1], [1, 1])


def test_step_bounds_equations(kortex, rng):
    """The bounds of cjik.limits' docstring, computed here from their equations."""
    lo_q, hi_q = kortex.position_limits
    v, a = kortex.velocity_limits, kortex.acceleration_limits
    for _ in range(300):
        q = kortex.random_configuration(rng, margin=0.0)
        previous = rng.uniform(-1.2, 1.2, kortex.nv) * v
        lower, upper = step_bounds(kortex, q, DT, previous)
        base_lo, base_hi = step_bounds(kortex, q, DT)
        assert np.all(lower <= upper)  # never empty
        for i in range(kortex.nv):
            ell, u = base_lo[i], base_hi[i]
            if math.isfinite(a[i]):
                aT = a[i] * DT
                if math.isfinite(hi_q[i]):
                    u = min(u, -aT + math.sqrt(aT**2 + 2 * a[i] * max(0.0, hi_q[i] - q[i])))
                    ell = max(ell, aT - math.sqrt(aT**2 + 2 * a[i] * max(0.0, q[i] - lo_q[i])))
                want_lo = min(max(previous[i] - aT, ell), u)
                want_hi = max(min(previous[i] + aT, u), ell)
            else:
                want_lo, want_hi = ell, u
            assert lower[i] == pytest.approx(want_lo, abs=1e-15)
            assert upper[i] == pytest.approx(want_hi, abs=1e-15)
            # the speed and the range win: inside [ℓ, u], whatever the previous speed
            assert base_lo[i] - 1e-15 <= lower[i] and upper[i] <= base_hi[i] + 1e-15
        assert np.array_equal(slowest(lower, upper), np.clip(0.0, lower, upper))
        assert can_stop(kortex, q, DT, previous) == bool(
            np.all(lower <= 0.0) and np.all(upper >= 0.0)
        )


def test_zero_leaves_the_bounds_only_with_acceleration_limits(robot, kortex):
    q = kortex.q_home
    fast = np.r_[0.0, 0.5, -0.5, 0.3, 0.0, 2.0, 0.0, 0.0]  # joint_5 beyond v_max: pinned
    lower, upper = step_bounds(kortex, q, DT, fast)
    j2 = kortex.joint_index("joint_1")  # 0.5 rad/s, 0.025 rad/s a step
    assert lower[j2] == pytest.approx(0.475) and upper[j2] == pytest.approx(0.525)
    assert not can_stop(kortex, q, DT, fast)
    assert slowest(lower, upper)[j2] == pytest.approx(0.475)
    j6 = kortex.joint_index("joint_5")  # 2.0 rad/s beyond 0.8727: the speed limit wins
    assert lower[j6] == upper[j6] == pytest.approx(0.8727)
    # no acceleration limit ("urdf"), or no previous speed: zero always inside
    for bounds in (step_bounds(robot, q, DT, fast), step_bounds(kortex, q, DT)):
        assert np.all(bounds[0] <= 0.0) and np.all(bounds[1] >= 0.0)
    # a measurement that is not finite: the speed and acceleration parts alone
    lower, upper = StepBounds(kortex)(None, DT, fast.tolist())
    assert lower[j2] == pytest.approx(0.475)
    assert upper[0] == pytest.approx(0.3 * DT)  # the flipper height: at rest, 0.3 m/s²


def test_a_range_end_is_approached_braking(kortex):
    """Towards a range end the speed allowed is one a_max still stops before it, and braking
    at a_max from there stays allowed step after step: the joint stops at the end, never
    past it, never faster than a_max T a step."""
    j = kortex.joint_index("joint_2")
    lo_q, hi_q = kortex.position_limits
    a = kortex.acceleration_limits[j] * DT
    q = kortex.q_home.copy()
    q[j] = hi_q[j] - 0.6  # 0.6 rad from the end, at 0.8 rad/s: 0.32 rad to stop
    previous = np.zeros(kortex.nv)
    previous[j] = 0.8
    changes = []
    for _ in range(200):
        lower, upper = step_bounds(kortex, q, DT, previous)
        qdot = previous.copy()
        qdot[j] = upper[j]  # as fast as the bounds allow towards the end
        changes.append(abs(qdot[j] - previous[j]))
        q = q + qdot * DT
        previous = qdot
        assert q[j] <= hi_q[j] + 1e-12
    assert max(changes) <= a * (1 + 1e-12)
    assert q[j] == pytest.approx(hi_q[j], abs=1e-3) and abs(previous[j]) <= a


def test_bridge_config_takes_the_controllers_profile():
    from cjik.ros.bridge import COMMAND_LIMITS, COMMAND_TYPES, BridgeConfig, BridgeConfigError

    assert set(COMMAND_LIMITS) == set(COMMAND_TYPES)
    for command_type in COMMAND_TYPES:
        config = BridgeConfig(command_type=command_type)
        assert config.limits is None and config.limit_profile == "ros2_kortex"
    assert BridgeConfig(limits="urdf").limit_profile == "urdf"
    assert BridgeConfig.from_dict({"limits": "urdf"}).limit_profile == "urdf"
    with pytest.raises(BridgeConfigError, match="limits: unknown limit profile 'kortex'"):
        BridgeConfig.from_dict({"limits": "kortex"})
    with pytest.raises(BridgeConfigError, match="limits: unknown limit profile"):
        BridgeConfig.from_dict({"limits": 3})


def test_the_bridge_toml_key(tmp_path):
    from cjik.ros.bridge import BridgeConfig, BridgeConfigError

    path = tmp_path / "bridge.toml"
    path.write_text('limits = "urdf"\ncommand_type = "velocity"\n')
    assert BridgeConfig.from_toml(path).limit_profile == "urdf"
    path.write_text('limits = "fast"\n')
    with pytest.raises(BridgeConfigError, match=r"bridge\.toml: limits: unknown limit profile"):
        BridgeConfig.from_toml(path)


def test_a_height_read_with_a_gain_is_bounded_as_the_flippers_move_it(kortex, rng):
    """A controller reading the height as h_c = h_0 + g (h − h_0) gets bounds on ḣ_c whose
    ends, sent as ḣ_c / g, are the flippers' own bounds at the measured height (range, the
    flippers' angle speed, acceleration): checked against the measured height's bounds,
    the other joints untouched."""
    i = kortex.flipper_index
    lo_h, hi_h = kortex.flipper.height_range
    for _ in range(200):
        gain, origin = rng.uniform(0.3, 1.8), rng.uniform(lo_h, hi_h)
        reading = HeightReading(gain, origin)
        q = kortex.random_configuration(rng, margin=0.0)
        measured = q.copy()
        q[i] = origin + gain * (measured[i] - origin)  # what the controller reads
        previous = rng.uniform(-1.0, 1.0, kortex.nv) * kortex.velocity_limits
        raw_previous = previous.copy()
        raw_previous[i] /= gain
        lower, upper = step_bounds(kortex, q, DT, previous, reading)
        raw_lo, raw_hi = step_bounds(kortex, measured, DT, raw_previous)
        assert lower[i] / gain == pytest.approx(raw_lo[i], rel=1e-12, abs=1e-13)  # (q round trip)
        assert upper[i] / gain == pytest.approx(raw_hi[i], rel=1e-12, abs=1e-13)
        # the flippers' height after the step stays in its range at either end
        for end in (lower[i], upper[i]):
            assert lo_h - 1e-12 <= measured[i] + end / gain * DT <= hi_h + 1e-12
        others = np.arange(kortex.nv) != i
        plain = step_bounds(kortex, q, DT, previous)
        assert np.array_equal(lower[others], plain[0][others])
        assert np.array_equal(upper[others], plain[1][others])
        assert can_stop(kortex, q, DT, previous, reading) == bool(
            np.all(lower <= 0.0) and np.all(upper >= 0.0)
        )
    # the flippers at their upper end, read half as high: no room up, whatever h_c says
    q = kortex.q_home.copy()
    q[i] = hi_h
    reading = HeightReading(0.5, lo_h)
    q[i] = lo_h + 0.5 * (hi_h - lo_h)
    assert step_bounds(kortex, q, DT, reading=reading)[1][i] == 0.0
    assert step_bounds(kortex, q, DT)[1][i] > 0.0
    for bad in ({"gain": 0.0, "origin": 0.1}, {"gain": -1.0, "origin": 0.1},
                {"gain": math.nan, "origin": 0.1}, {"gain": 1.0, "origin": math.inf},
                {"gain": True, "origin": 0.1}, {"gain": "1", "origin": 0.1}):  # fmt: skip
        with pytest.raises(cjik.InvalidInputError, match="height reading"):
            HeightReading(**bad)
