"""Flipper mapping h = l_f cos(alpha), dh/dt = -l_f sin(alpha) dalpha/dt (eq. 4-5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cjik import Flipper, FlipperRangeError, FlipperSingularityError, InvalidInputError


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
