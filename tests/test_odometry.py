import math

import numpy as np
import pytest

from labtool.kinematics.odometry import dead_reckon, dead_reckon_counts, integrate
from labtool.kinematics.params import Params

P = Params(0.00795, 0.00803, 0.0542)


def test_straight_line():
    # Equal wheel travel: rR*thR = rL*thL.
    th_r = np.linspace(0, 100.0, 7)
    th_l = th_r * P.r_right / P.r_left
    x, y, th = dead_reckon(theta_right=th_r, theta_left=th_l, params=P, pose0=(1.0, 2.0, math.pi / 6))
    dist = P.r_right * 100.0
    assert x[-1] == pytest.approx(1.0 + dist * math.cos(math.pi / 6), abs=1e-12)
    assert y[-1] == pytest.approx(2.0 + dist * math.sin(math.pi / 6), abs=1e-12)
    assert np.allclose(th, math.pi / 6)


@pytest.mark.parametrize("samples", [3, 10, 1000])
def test_circle_is_exact_whatever_the_sampling(samples):
    """Constant wheel speeds -> a circle of radius v/w; the arc update is exact, Euler would not be."""
    w_r, w_l = 12.0, 8.0  # rad/s
    T = 7.0
    t = np.linspace(0, T, samples)
    x, y, th = dead_reckon(theta_right=w_r * t, theta_left=w_l * t, params=P)
    v = 0.5 * (P.r_right * w_r + P.r_left * w_l)
    w = P.alpha_right * w_r + P.alpha_left * w_l
    R = v / w
    assert x[-1] == pytest.approx(R * math.sin(w * T), abs=1e-12)
    assert y[-1] == pytest.approx(R * (1 - math.cos(w * T)), abs=1e-12)
    assert th[-1] == pytest.approx(w * T, abs=1e-12)


def test_spin_in_place():
    th_r = np.linspace(0, 50, 11)
    th_l = -th_r * P.r_right / P.r_left  # opposite wheel travel
    x, y, th = dead_reckon(theta_right=th_r, theta_left=th_l, params=P, pose0=(0.3, -0.2, 1.0))
    assert np.allclose(x, 0.3, atol=1e-15) and np.allclose(y, -0.2, atol=1e-15)
    assert th[-1] == pytest.approx(1.0 + 2 * P.r_right * 50 / P.wheelbase)


def test_counts_are_converted_with_ticks_per_rev():
    counts = np.array([0, 600, 1200])
    x, _, _ = dead_reckon_counts(
        right=counts, left=counts * P.r_right / P.r_left, params=P, ticks_per_rev=600
    )
    assert x[-1] == pytest.approx(2 * 2 * math.pi * P.r_right)


def test_integrate_returns_one_more_pose_than_increments():
    x, _y, _th = integrate(np.ones(4), np.zeros(4))
    assert x.shape == (5,) and x[-1] == pytest.approx(4.0)
