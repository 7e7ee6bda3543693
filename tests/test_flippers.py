"""Flipper mapping h = l_f cos(alpha), dh/dt = -l_f sin(alpha) dalpha/dt (eq. 4-5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cjik import Flipper, FlipperRangeError, FlipperSingularityError, InvalidInputError
from cjik.limits import mean_flipper_speed


def test_height_and_angle_round_trip():
    f = Flipper(length=0.3)
    for alpha in np.linspace(0, math.pi / 2, 19):
        h = f.height(alpha)
        assert h == pytest.approx(0.3 * math.cos(alpha))
        assert f.alpha(h) == pytest.approx(alpha, abs=1e-7)
    assert f.height_range == pytest.approx((0.0, 0.3), abs=1e-15)


def test_rates_match_finite_difference():
    f = Flipper(length=0.31)
    eps = 1e-7
    for alpha in np.radians([5, 30, 45, 60, 85]):
        fd = (f.height(alpha + eps) - f.height(alpha - eps)) / (2 * eps)
        assert f.height_rate(alpha, 1.0) == pytest.approx(fd, rel=1e-7)
        hdot = f.height_rate(alpha, 0.3)
        assert f.alpha_rate(alpha, hdot) == pytest.approx(0.3)


def test_height_speed_bound_is_45_deg_per_s_at_current_angle():
    f = Flipper(length=0.3)
    h = f.height(math.radians(45))
    assert f.height_rate_bound(h) == pytest.approx(
        0.3 * math.sin(math.radians(45)) * math.radians(45)
    )
    assert f.height_rate_bound(f.height(math.radians(90))) == pytest.approx(0.3 * math.radians(45))


@pytest.mark.parametrize("alpha", [-0.01, math.pi / 2 + 0.01, float("nan"), float("inf")])
def test_angle_out_of_range(alpha):
    f = Flipper()
    with pytest.raises(FlipperRangeError, match="outside"):
        f.height(alpha)


@pytest.mark.parametrize("h", [-0.01, 0.31, float("nan")])
def test_height_out_of_range(h):
    with pytest.raises(FlipperRangeError, match="outside"):
        Flipper(length=0.3).alpha(h)


def test_alpha_rate_unbounded_near_zero_angle():
    f = Flipper()
    with pytest.raises(FlipperSingularityError, match="sin"):
        f.alpha_rate(0.0, 0.01)


def test_bad_parameters():
    with pytest.raises(InvalidInputError):
        Flipper(length=-1)
    with pytest.raises(InvalidInputError):
        Flipper(alpha_min=1.0, alpha_max=0.5)


# -- the bounds over a control step (Flipper.height_step_bounds) -----------------------------
#: the shipped flipper, and one whose angle range stops short of 0° and 90°
FLIPPERS = [Flipper(length=0.3), Flipper(0.25, math.radians(10), math.radians(80))]


def _angles(f: Flipper, swing: float) -> list[float]:
    """Both ends, within one step of either end, a little more than a step in, the middle."""
    a, b = f.alpha_min, f.alpha_max
    fractions = (0.0, 0.25, 0.5, 0.9, 1.5)
    inner = [a + x * swing for x in fractions] + [b - x * swing for x in fractions]
    return [x for x in inner if a <= x <= b] + [(a + b) / 2, math.radians(45)]


def _alpha_of(f: Flipper, h: float) -> float:
    """α of a height, as the flipper's encoders would read it (no range check)."""
    return math.acos(min(max(h / f.length, -1.0), 1.0))


@pytest.mark.parametrize("f", FLIPPERS)
@pytest.mark.parametrize("T", [0.025, 0.004, 0.5])
def test_step_bounds_keep_alpha_within_45_deg_s_and_range_and_are_attained(f, T):
    """h + bound · T is where α gets at α̇_max over T, stopped at the range's end: never
    more than α̇_max T away, never outside [α_min, α_max], and exactly that far."""
    swing = f.speed_limit * T
    for alpha in _angles(f, swing):
        h = f.height(alpha)
        a0 = _alpha_of(f, h)
        lo, hi = f.height_step_bounds(h, T)
        assert lo <= 0.0 <= hi
        for bound, end in ((hi, f.alpha_min), (lo, f.alpha_max)):  # up: α falls
            h1 = h + bound * T
            a1 = _alpha_of(f, h1)
            moved = abs(a1 - a0)
            assert moved <= swing + 1e-12, (math.degrees(alpha), bound)
            assert f.alpha_min - 1e-12 <= a1 <= f.alpha_max + 1e-12
            assert f.height_range[0] - 1e-15 <= h1 <= f.height_range[1] + 1e-15
            target = min(swing, abs(end - a0))
            assert moved == pytest.approx(target, abs=1e-7), (math.degrees(alpha), bound)
            assert h1 == pytest.approx(
                f.length * math.cos(a0 + math.copysign(target, end - a0)), abs=1e-15
            )


@pytest.mark.parametrize("f", FLIPPERS)
def test_no_absorbing_state_at_the_range_ends(f):
    """At α_min (α = 0: flippers vertical) the height may fall but not rise, at α_max the
    reverse; stepping down from α = 0 at the bound moves α by α̇_max T every step."""
    T = 0.025
    swing = f.speed_limit * T
    lo, hi = f.height_step_bounds(f.height(f.alpha_min), T)
    assert hi == 0.0 and lo < 0.0
    assert lo == pytest.approx(
        f.length * (math.cos(f.alpha_min + swing) - math.cos(f.alpha_min)) / T
    )
    lo, hi = f.height_step_bounds(f.height(f.alpha_max), T)
    assert lo == 0.0 and hi > 0.0
    # a height past the end (servo overshoot) is read at the end
    assert f.height_step_bounds(f.height_range[1] + 1e-6, T) == f.height_step_bounds(
        f.height_range[1], T
    )
    h = f.height(f.alpha_min)
    for k in range(1, 11):
        h += f.height_step_bounds(h, T)[0] * T
        assert _alpha_of(f, h) == pytest.approx(f.alpha_min + k * swing, abs=1e-12)


def test_step_bounds_at_alpha_zero_for_the_shipped_flipper():
    f = Flipper(length=0.3)
    T = 0.025
    lo, hi = f.height_step_bounds(0.3, T)
    assert hi == 0.0
    assert lo == pytest.approx(0.3 * (math.cos(math.radians(45) * T) - 1.0) / T)
    assert f.height_rate_bound(0.3) == 0.0  # what eq. 5 gave there: the flipper frozen


@pytest.mark.parametrize("alpha_deg", [0.0, 5.0, 30.0, 45.0, 60.0, 85.0, 90.0])
def test_step_bounds_tend_to_the_instantaneous_bound(alpha_deg):
    """As T → 0 the bounds are finite differences of h = l_f cos α along α̇ = ∓α̇_max, so
    they tend to eq. 5's ∓ l_f sin α α̇_max (Flipper.height_rate), with an error of at most
    l_f α̇_max² T / 2 (the second-order term); at a range end the outward bound stays 0."""
    f = Flipper(length=0.3)
    alpha = math.radians(alpha_deg)
    h = f.height(alpha)
    up, down = f.height_rate(alpha, -f.speed_limit), f.height_rate(alpha, f.speed_limit)
    for T in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
        lo, hi = f.height_step_bounds(h, T)
        slack = f.length * f.speed_limit**2 * T / 2 + 1e-9
        if alpha_deg > 0.0:
            assert abs(hi - up) <= slack, T
        else:
            assert hi == 0.0
        if alpha_deg < 90.0:
            assert abs(lo - down) <= slack, T
        else:
            assert lo == 0.0
    assert abs(hi - up) <= 1e-6 and (alpha_deg == 90.0 or abs(lo - down) <= 1e-6)


def test_mean_flipper_speed_matches_the_angles_it_came_from(rng):
    """|Δα| / T of a height trajectory equals that of the angles that made it; heights past
    the ends are read at the ends."""
    for f in FLIPPERS:
        T = 0.025
        alpha = np.concatenate(
            [[f.alpha_min], rng.uniform(f.alpha_min, f.alpha_max, 50), [f.alpha_max]]
        )
        alpha[10:14] = f.alpha_min + np.array([0.0, 1.0, 2.0, 3.0]) * f.speed_limit * T
        h = f.length * np.cos(alpha)
        expected = np.abs(np.diff(alpha)) / T
        got = mean_flipper_speed(f, h, T)
        assert got.shape == (len(h) - 1,)
        assert np.allclose(got, expected, rtol=0.0, atol=1e-9)
        assert np.allclose(got[10:13], f.speed_limit, atol=1e-9)  # 45 °/s away from α_min
        lo, hi = f.height_range
        past = mean_flipper_speed(f, np.array([hi + 1e-3, hi, lo - 1e-3, lo]), T)
        assert past[0] == 0.0 and past[2] == 0.0
        assert past[1] == pytest.approx((f.alpha_max - f.alpha_min) / T)
