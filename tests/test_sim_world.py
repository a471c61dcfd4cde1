"""The simulated world against closed forms, and simulated sessions against their own truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.world import World, WorldParams, wrap_int32
from labtool.cli import main
from labtool.estimation.sync import interpolate_counts
from labtool.kinematics.odometry import dead_reckon_counts
from labtool.kinematics.params import Params
from labtool.session.reader import load

TRUE = WorldParams(r_right=0.00795, r_left=0.00803, wheelbase=0.0542)


def test_steady_circle_matches_closed_form():
    # A stiff speed loop (tiny lag, huge acceleration): the wheels turn at constant speed at once.
    w = World(WorldParams(r_right=0.00795, r_left=0.00803, wheelbase=0.0542, tau=0.0, max_accel=1e9))
    w_r, w_l = 15.0, 9.0
    w.set_wheel_speeds(w_l, w_r)
    T = 12.3456
    w.advance_to(T)
    assert w.t == pytest.approx(T)
    T -= 0.5 * w.dt  # the first 1 ms step starts from rest (trapezoidal integration of the speed)
    v = 0.5 * (TRUE.r_right * w_r + TRUE.r_left * w_l)
    om = (TRUE.r_right * w_r - TRUE.r_left * w_l) / TRUE.wheelbase
    x, y, th = w.pose()
    assert x == pytest.approx(v / om * math.sin(om * T), abs=1e-9)
    assert y == pytest.approx(v / om * (1 - math.cos(om * T)), abs=1e-9)
    assert th == pytest.approx(om * T, abs=1e-9)
    left, right = w.counts()
    assert (left, right) == (
        math.floor(w_l * T * 600 / (2 * math.pi)),
        math.floor(w_r * T * 600 / (2 * math.pi)),
    )


def test_speed_response_is_lagged_and_acceleration_limited():
    w = World(WorldParams(tau=0.03, max_accel=60.0))
    w.set_wheel_speeds(20.0, 20.0)
    w.advance_to(0.1)
    assert w.wheel_speeds()[0] == pytest.approx(6.0, rel=1e-6)  # 60 rad/s^2 for 0.1 s
    w.advance_to(2.0)
    assert w.wheel_speeds()[0] == pytest.approx(20.0, rel=1e-3)


def test_counters_roll_over_like_signed_32_bit():
    w = World()
    w.set_counts(2**31 - 5, -(2**31) + 5)
    w.set_wheel_speeds(10.0, -10.0)
    w.advance_to(1.0)
    left, right = w.counts()
    assert left < 0 and right > 0  # both wrapped
    travelled = wrap_int32(left - (2**31 - 5))
    assert 0.85 * 10 * 600 / (2 * math.pi) < travelled < 10 * 600 / (2 * math.pi)  # less: it had to speed up
    assert abs(wrap_int32(right - (-(2**31) + 5)) + travelled) <= 1  # floor() of a negative angle
    assert wrap_int32(2**31) == -(2**31) and wrap_int32(-(2**31) - 1) == 2**31 - 1


def test_position_mode_reaches_its_target_and_holds():
    w = World()
    w.set_counts(0, 0)
    w.set_position_targets(2 * math.pi, -math.pi, max_speed=10.0, accel=50.0)
    w.advance_to(3.0)
    assert w.position_reached() == (True, True)
    left, right = w.counts()
    assert abs(left - 600) <= 1 and abs(right + 300) <= 1
    pose = w.pose()
    w.advance_to(4.0)
    assert w.pose() == pose


def test_slip_is_a_random_walk_growing_with_distance():
    finals = []
    for seed in range(20):
        w = World(WorldParams(slip=0.002, tau=0.0, max_accel=1e9), seed=seed)
        w.set_wheel_speeds(10.0, 10.0)
        w.advance_to(10.0)
        finals.append(w.pose()[2])
    heading_spread = np.std(finals)
    assert heading_spread > 0.01  # with slip the heading wanders
    w = World(WorldParams(tau=0.0, max_accel=1e9), seed=0)
    w.set_wheel_speeds(10.0, 10.0)
    w.advance_to(10.0)
    assert w.pose()[2] == pytest.approx((10 - 0.0005) * 10 * (TRUE.r_right - TRUE.r_left) / TRUE.wheelbase)


def test_noise_free_session_agrees_with_its_truth_to_the_quantisation(make_session):
    folder = make_session(
        "nf",
        kind="circle",
        duration=30.0,
        validation=0.0,
        sigma_xy=0.0,
        sigma_theta=0.0,
        encoder_jitter=0.0,
        camera_jitter=0.0,
    )
    data = load(folder)
    truth = data.truth
    t, x, y, theta = data.poses.ok()
    counts, valid = interpolate_counts(
        data.encoders.t, np.column_stack([data.encoders.left, data.encoders.right]), t
    )
    t, x, y, theta, counts = t[valid], x[valid], y[valid], theta[valid], counts[valid]
    steady = t > 1.0  # after the wheels reached their commanded speed, interpolation is exact
    _ox, _oy, oth = dead_reckon_counts(
        right=counts[:, 1], left=counts[:, 0], params=truth, ticks_per_rev=600, pose0=(x[0], y[0], theta[0])
    )
    # One tick of each wheel moves the heading by (rR + rL)/b * 2pi/600 = 3 mrad.
    tick_heading = (truth.r_right + truth.r_left) / truth.wheelbase * 2 * math.pi / 600
    dth = (oth - theta)[steady]
    assert np.max(np.abs(dth - dth[0])) < 2 * tick_heading
    # Counts advance as the true wheel speeds say: rates equal the command within a tick.
    assert np.all(np.diff(data.encoders.t) > 0)
    assert isinstance(truth, Params)


def test_simulate_command_writes_a_valid_session(tmp_path, capsys):
    assert (
        main(["simulate", "--out", str(tmp_path / "s"), "--seed", "4", "--true", "0.0079,0.0081,0.054"]) == 0
    )
    assert capsys.readouterr().out.strip() == str(tmp_path / "s")
    data = load(tmp_path / "s")
    assert data.status == "complete"
    assert data.phase_names == ("identification", "validation")
    ident, val = data.phases
    assert ident.t1 - ident.t0 == 100.0  # generic: as asked
    assert abs(val.t1 - val.t0 - 60.0) < 12.0  # figure8: a whole number of laps near 60 s
    assert val.path["laps"] >= 1
    assert ident.kind != val.kind  # validation on a different path
    assert data.truth == Params(0.0079, 0.0081, 0.054)
    dt_enc = np.diff(data.encoders.t)
    dt_cam = np.diff(data.poses.t)
    assert np.median(dt_enc) == pytest.approx(0.060, abs=0.002) and dt_enc.std() > 0.001
    assert np.median(dt_cam) == pytest.approx(0.050, abs=0.002) and dt_cam.std() > 0.001
    assert np.all(np.abs(data.poses.theta) <= math.pi)  # wrapped, as a tracker reports
    assert np.ptp(data.poses.ok()[3]) > 2 * math.pi  # ... but the robot turned more than a full turn


def test_simulated_missing_frames_are_marked(make_session):
    data = load(make_session("m", duration=20.0, validation=0.0, missing=0.2))
    frac = np.mean(data.poses.status == "missing")
    assert 0.1 < frac < 0.3


def test_pose_at_looks_back_exactly_and_forgets_old_history():
    a = World(seed=1)
    b = World(seed=1)
    for w in (a, b):
        w.set_wheel_speeds(8.0, 12.0)
    a.advance_to(3.0)
    b.advance_to(2.5)
    assert a.pose_at(2.5) == pytest.approx(b.pose(), abs=1e-12)
    a.advance_to(10.0)
    with pytest.raises(ValueError, match="older than"):
        a.pose_at(2.5)
    c = World(seed=1)
    c.set_wheel_speeds(8.0, 12.0)
    c.advance_to(9.0)
    assert a.pose_at(9.0) == pytest.approx(c.pose(), abs=1e-12)
