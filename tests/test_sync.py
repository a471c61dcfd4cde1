"""labtool.estimation.sync: counts at camera times, link-delay correction, and the camera time offset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.camera import LedMarker, SimCamera
from drivers.sim.geometry import PinholeCamera
from drivers.sim.world import World
from labtool.errors import NotIdentifiable
from labtool.estimation.sync import (
    correct_link_delay,
    estimate_time_offset,
    interpolate_counts,
    usable_intervals,
)
from labtool.vision.camera_model import CameraModel
from labtool.vision.tracker import MarkerGeometry, Tracker

R_RIGHT, R_LEFT, B = 0.00795, 0.00803, 0.0542
TICKS = 600


def test_counts_are_interpolated_never_extrapolated_and_gaps_are_masked():
    t = np.array([0.0, 0.1, 0.2, 0.6, 0.7])
    counts = np.column_stack([[0, 10, 20, 60, 70], [0, -5, -10, -30, -35]])
    q = np.array([-0.01, 0.0, 0.05, 0.15, 0.4, 0.65, 0.7, 0.71])
    values, valid = interpolate_counts(t, counts, q, max_gap=0.25)
    assert valid.tolist() == [False, True, True, True, False, True, True, False]
    assert values[valid, 0] == pytest.approx([0, 5, 15, 65, 70])
    assert values[valid, 1] == pytest.approx([0, -2.5, -7.5, -32.5, -35])
    assert np.all(np.isnan(values[~valid]))


def test_intervals_spanning_a_missing_frame_or_a_stall_are_masked():
    t = np.array([0.0, 0.05, 0.10, 0.15, 0.40, 0.45])
    ok = np.array([True, True, False, True, True, True])
    assert usable_intervals(t, ok, max_gap=0.1).tolist() == [True, False, False, False, True]
    assert usable_intervals(t[:1], ok[:1], max_gap=0.1).size == 0


def test_link_delay_correction_recovers_the_sender_clock_to_a_millisecond():
    rng = np.random.default_rng(1)
    sender = np.cumsum(rng.uniform(0.05, 0.07, 3000))
    # Host clock = sender clock + 12.3 s; delays >= 2 ms, mostly tens of ms, bursts past 200 ms.
    delay = 0.002 + rng.exponential(0.03, sender.size)
    burst = rng.random(sender.size) < 0.02
    delay[burst] += rng.uniform(0.1, 0.3, burst.sum())
    arrival = sender + 12.3 + delay
    fixed = correct_link_delay(sender, arrival, window=None)
    assert np.max(np.abs(fixed.t - (sender + 12.302))) < 0.001
    assert np.all(fixed.delay >= -1e-12) and fixed.delay.max() > 0.2
    # A slowly drifting clock is followed by the sliding window.
    drift = arrival + 1e-4 * sender
    fixed = correct_link_delay(sender, drift, window=20.0)
    assert np.max(np.abs(fixed.t - (sender * (1 + 1e-4) + 12.302))) < 0.003


def test_rows_without_a_sender_stamp_keep_their_arrival_time():
    sender = np.array([0.0, 1.0, np.nan, 3.0])
    arrival = np.array([5.01, 6.05, 7.0, 8.01])
    fixed = correct_link_delay(sender, arrival)
    assert fixed.t[2] == 7.0 and np.isnan(fixed.offset[2])
    assert fixed.t[[0, 1, 3]] == pytest.approx([5.01, 6.01, 8.01])


def _wheels(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wheel angles (right, left) for a motion with a varying turning rate, rad."""
    w_right = 6 + 4 * np.sin(0.5 * t) + 2 * np.sin(1.7 * t + 0.3)
    w_left = 6 - 4 * np.sin(0.5 * t + 0.2) + 2 * np.sin(1.1 * t)
    dt = t[1] - t[0]
    return np.cumsum(w_right) * dt, np.cumsum(w_left) * dt


@pytest.fixture(scope="module")
def motion():
    t = np.arange(0.0, 80.0, 0.0005)
    th_r, th_l = _wheels(t)
    return t, th_r, th_l, R_RIGHT / B * th_r - R_LEFT / B * th_l


def _record(motion, offset: float, seed: int, missing: float = 0.05):
    t, th_r, th_l, heading = motion
    rng = np.random.default_rng(seed)
    enc_t = np.cumsum(rng.uniform(0.05, 0.07, 1500))
    enc_t = enc_t[enc_t < t[-1] - 0.5]
    right = np.floor(np.interp(enc_t, t, th_r) * TICKS / (2 * math.pi))
    left = np.floor(np.interp(enc_t, t, th_l) * TICKS / (2 * math.pi))
    exposure = np.arange(0.3, t[-1] - 0.5, 0.05)
    theta = np.interp(exposure, t, heading) + 0.7 + rng.normal(0, math.radians(0.3), exposure.size)
    theta = np.angle(np.exp(1j * theta))  # wrapped, as a tracker reports it
    ok = rng.random(exposure.size) > missing
    return enc_t, left, right, exposure + offset, theta, ok


@pytest.mark.parametrize(
    ("offset", "blind"), [(0.0197, False), (-0.035, False), (0.0, False), (0.0197, True)]
)
def test_time_offset_recovered_within_2_ms(motion, offset, blind):
    enc_t, left, right, pose_t, theta, ok = _record(motion, offset, seed=3)
    if blind:  # the marker is lost for 4 s while the robot turns: the number of turns is unknown
        ok &= (pose_t < 30.0) | (pose_t > 34.0)
    result = estimate_time_offset(enc_t, left, right, pose_t, theta, ok=ok)
    assert abs(result.offset - offset) < 0.002
    assert abs(result.coarse - offset) < 0.01
    assert result.correlation > 0.9 and result.residual_rms < 0.01 and result.samples > 1000


def test_no_turning_means_no_offset():
    t = np.arange(0, 60, 0.05)
    counts = np.floor(t * 500)  # both wheels alike: a straight line, heading constant
    theta = np.random.default_rng(0).normal(0, 0.005, t.size)
    with pytest.raises(NotIdentifiable, match="turns at varying rates"):
        estimate_time_offset(t, counts, counts, t + 0.02, theta)
    with pytest.raises(NotIdentifiable, match="at least 20"):
        estimate_time_offset(t[:10], counts[:10], counts[:10], t[:10], theta[:10])


@pytest.mark.timeout(120)
def test_latency_of_a_rendered_camera_is_recovered_end_to_end():
    """World -> rendered frames stamped 19.7 ms late -> tracker -> offset from the encoders' counts."""
    world = World(seed=2, pose0=(0.2, 0.17, 0.0))
    lens = PinholeCamera.overhead(image_size=(640, 480), f=700.0, k1=-0.15, height=1.6, pitch=0.03)
    marker = LedMarker(led_height=0.035, separation=0.04)
    latency = 0.0197
    cam = SimCamera(lens, world, marker, fps=25.0, latency=latency, noise_sigma=1.0, seed=4)
    model = CameraModel(lens.image_size, lens.K, lens.dist, "paper", R=lens.R, t=lens.t)
    tracker = Tracker(model, MarkerGeometry(0.04, height=0.035))
    enc_t, left, right, pose_t, theta, ok = [], [], [], [], [], []
    for k in range(int(10.0 / 0.01)):  # 10 s: a quarter-millisecond error here (8 s still do, 6 s too few)
        now = 0.01 * k
        world.set_wheel_speeds(9 - 6 * math.sin(1.1 * now + 0.4), 11 + 6 * math.sin(0.8 * now))
        world.advance_to(now)
        if k % 2 == 0:
            c_left, c_right = world.counts()
            enc_t.append(now)
            left.append(c_left)
            right.append(c_right)
        while (due := cam.next_capture()) is not None and due <= now:
            t, frame = cam.read()
            r = tracker.update(t, frame)
            pose_t.append(t)
            theta.append(r.theta)
            ok.append(r.ok)
    assert np.mean(ok) > 0.99  # the robot circles within the view
    result = estimate_time_offset(
        np.array(enc_t), np.array(left), np.array(right), np.array(pose_t), np.array(theta), ok=np.array(ok)
    )
    assert abs(result.offset - latency) < 0.002
