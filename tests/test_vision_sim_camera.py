"""The simulated overhead camera: its own geometry against OpenCV, timing, drops, latency, speed."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drivers.camera import CameraSource
from drivers.clock import SimulatedClock
from drivers.sim.camera import LedMarker, SimCamera, floor_texture
from drivers.sim.geometry import PinholeCamera, PlanePose, intersect_plane
from drivers.sim.world import World


@pytest.fixture(scope="module")
def lens() -> PinholeCamera:
    return PinholeCamera.overhead(image_size=(640, 480), f=700.0, k1=-0.25, height=1.8, pitch=0.05, yaw=-0.2)


def _still(t: float) -> tuple[float, float, float]:
    return (0.1 * t, 0.0, 0.2 * t)


def test_newton_undistortion_agrees_with_opencv(lens):
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, 639, 200), rng.uniform(0, 479, 200)])
    x, y = lens.pixel_rays(uv[:, 0], uv[:, 1])
    ref = cv2.undistortPoints(
        uv.reshape(-1, 1, 2),
        lens.K,
        lens.dist,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
    )
    assert np.max(np.abs(np.column_stack([x, y]) - ref.reshape(-1, 2))) < 1e-9
    xd, yd = lens.distort_normalised(x, y)
    assert np.max(np.abs(np.column_stack([xd * 700 + 319.5, yd * 700 + 239.5]) - uv)) < 1e-9


def test_frames_are_stamped_at_exposure_plus_latency(lens):
    cam = SimCamera(lens, _still, fps=20.0, latency=0.03, duration=1.0, seed=1)
    assert isinstance(cam, CameraSource)
    stamps = []
    while (due := cam.next_capture()) is not None:
        t, frame = cam.read()
        assert t == pytest.approx(due) and frame.shape == (480, 640, 3) and frame.dtype == np.uint8
        exposure, pose = cam.last_capture
        assert t == pytest.approx(exposure + 0.03) and pose == _still(exposure)
        stamps.append(t)
    assert cam.read() is None
    assert np.allclose(np.diff(stamps), 0.05) and len(stamps) == 21
    assert cam.clock.now() == pytest.approx(stamps[-1])


def test_dropped_frames_are_skipped_reproducibly(lens):
    def stamps(seed: int) -> list[float]:
        with SimCamera(lens, _still, fps=50.0, duration=1.0, drop_rate=0.2, seed=seed, noise_sigma=0) as cam:
            out = [t for t, _ in cam]
            assert cam.frames_dropped == 51 - len(out)
            return out

    a, b = stamps(7), stamps(7)
    assert a == b and 30 < len(a) < 48
    gaps = np.round(np.diff(a) / 0.02).astype(int)
    assert gaps.min() == 1 and gaps.max() >= 2


def test_a_reader_that_falls_behind_gets_the_newest_frame(lens):
    clock = SimulatedClock()
    cam = SimCamera(lens, _still, clock=clock, fps=10.0, seed=2)
    assert cam.read()[0] == 0.0
    clock.sleep(0.55)
    t, _ = cam.read()
    assert t == pytest.approx(0.5)
    assert cam.read()[0] == pytest.approx(0.6)
    cam.close()
    assert cam.read() is None and cam.next_capture() is None


def test_world_poses_are_exact_at_exposure_even_after_the_world_moved_on(lens):
    world = World(seed=1)
    world.set_wheel_speeds(5.0, 7.0)
    world.advance_to(1.0)
    cam = SimCamera(lens, world, LedMarker(), fps=20.0, latency=0.02, seed=3)
    cam.clock.sleep(0.5)  # the camera starts half-way through the second the world already ran
    t, _ = cam.read()  # the newest frame delivered by then: exposed at 0.45, stamped 0.47
    exposure, pose = cam.last_capture
    assert t == pytest.approx(0.47) and exposure == pytest.approx(0.45)
    assert pose == pytest.approx(world.pose_at(0.45), abs=1e-12)
    assert pose != pytest.approx(world.pose(), abs=1e-3)
    assert world.t == pytest.approx(1.0)


def test_leds_are_drawn_where_opencv_projects_them(lens):
    marker = LedMarker(led_height=0.05, separation=0.04, axle_offset=(0.01, 0.0))
    cam = SimCamera(lens, _still, marker, noise_sigma=0.0, seed=4)
    pose = (0.2, -0.1, 2.5)
    frame = cam.render(pose).astype(float)
    front, back = cam.led_pixels(pose)
    for (u, v), channel in ((front, 2), (back, 1)):
        i, j = round(u), round(v)
        win = frame[j - 4 : j + 5, i - 4 : i + 5]
        others = [c for c in range(3) if c != channel]
        w = np.clip(win[..., channel] - win[..., others].max(axis=-1) - 5, 0, None)
        vs, us = np.mgrid[j - 4 : j + 5, i - 4 : i + 5]
        assert math.hypot((w * us).sum() / w.sum() - u, (w * vs).sum() / w.sum() - v) < 0.1
    # The axle midpoint is 10 mm behind the LED midpoint, along the heading.
    f, b = marker.led_positions(pose)
    mid = (f + b) / 2
    assert mid[:2] - np.array(pose[:2]) == pytest.approx([-0.01 * math.cos(2.5), -0.01 * math.sin(2.5)])


def test_a_full_frame_renders_at_the_camera_size_and_changes_with_the_pose():
    """Its speed (under 100 ms a frame) is measured by bench/vision.py, not here."""
    cam = SimCamera(PinholeCamera.overhead(), _still, seed=5)
    a = cam.render((0.0, 0.0, 0.0))
    again = cam.render((0.0, 0.0, 0.0))
    moved = cam.render((0.2, 0.0, 0.5))
    assert a.shape == moved.shape == (768, 1024, 3) and a.dtype == np.uint8

    def changed(x: np.ndarray, y: np.ndarray) -> int:  # pixels changed beyond the sensor noise
        return int(np.count_nonzero(np.any(np.abs(x.astype(int) - y) > 60, axis=-1)))

    assert changed(a, again) == 0 and changed(a, moved) > 500  # only the LEDs moved


def test_cameras_with_the_same_numbers_share_their_rays_and_floor_read_only(lens):
    """A simulated camera inverts its lens over every pixel once per process, not once per camera (the
    tests, the benchmarks and the app open many alike): the shared arrays are exactly what the camera
    would compute for itself, no frame can write into them, and another pose gets its own floor."""
    same = PinholeCamera(lens.K.copy(), lens.dist.copy(), lens.R.copy(), lens.t.copy(), lens.image_size)
    a, b = SimCamera(lens, _still, seed=1), SimCamera(same, _still, seed=2)
    assert b.camera.ray_grid() is a.camera.ray_grid() and b._floor is a._floor
    w, h = lens.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    assert np.array_equal(a.camera.ray_grid(), np.stack(lens.pixel_rays(u, v), axis=-1))
    x, y, valid = intersect_plane(*lens.pixel_rays(u, v), PlanePose.world_plane(lens, 0.0))
    sharp = np.where(valid[..., None], floor_texture(x, y), 0.0).astype(np.float32)
    assert np.array_equal(a._floor_sharp, sharp)
    seen = np.clip(np.rint(cv2.GaussianBlur(sharp, (0, 0), a.blur_sigma)), 0, 255).astype(np.uint8)
    assert np.array_equal(a._floor, seen)
    a.render((0.0, 0.0, 0.3))
    assert np.array_equal(b._floor, seen)  # a frame is drawn on a copy
    for shared in (a.camera.ray_grid(), a._floor, a._floor_sharp):
        with pytest.raises(ValueError, match="read-only"):
            shared[0, 0] = 0
    moved = PinholeCamera(lens.K, lens.dist, lens.R, lens.t + np.array([0.01, 0.0, 0.0]), lens.image_size)
    other = SimCamera(moved, _still, seed=3)
    assert other.camera.ray_grid() is a.camera.ray_grid()  # the same lens: the same rays
    assert not np.array_equal(other._floor_sharp, a._floor_sharp)  # elsewhere: another floor


def test_bad_settings_are_refused(lens):
    with pytest.raises(ValueError, match="fps"):
        SimCamera(lens, _still, fps=0)
    with pytest.raises(ValueError, match="drop_rate"):
        SimCamera(lens, _still, drop_rate=1.0)
    with pytest.raises(TypeError, match="pose_source"):
        SimCamera(lens, 42)  # type: ignore[arg-type]
