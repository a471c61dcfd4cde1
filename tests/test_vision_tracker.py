"""The two-LED tracker on frames rendered by the simulated camera, against the true poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.boards import CheckerBoard, render_plane
from drivers.sim.camera import Glow, LedMarker, SimCamera
from drivers.sim.geometry import PinholeCamera, PlanePose
from labtool.errors import BadInput
from labtool.vision.calibration import Chessboard, detect_board, floor_from_view
from labtool.vision.camera_model import CameraModel
from labtool.vision.tracker import LedColour, MarkerGeometry, Tracker, TrackerConfig, poses_from_pixels

HEIGHT, SEPARATION, OFFSET = 0.06, 0.04, (-0.005, 0.002)
MARKER = LedMarker(led_height=HEIGHT, separation=SEPARATION, axle_offset=OFFSET)
GEOMETRY = MarkerGeometry(separation=SEPARATION, height=HEIGHT, axle_offset=OFFSET)


def _heading_error(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def _path(t: float) -> tuple[float, float, float]:
    """A figure eight that crosses theta = +-pi and reaches the image edges."""
    x, y = 0.55 * math.cos(0.25 * t), 0.4 * math.sin(0.5 * t)
    return x, y, math.atan2(0.2 * math.cos(0.5 * t), -0.1375 * math.sin(0.25 * t))


@pytest.fixture(scope="module")
def lens() -> PinholeCamera:
    return PinholeCamera.overhead(height=2.0, centre=(0.05, -0.02), roll=0.03, pitch=-0.04, yaw=0.3)


@pytest.fixture(scope="module")
def true_camera(lens) -> CameraModel:
    return CameraModel(lens.image_size, lens.K, lens.dist, "paper", R=lens.R, t=lens.t, marker_height=HEIGHT)


@pytest.fixture(scope="module")
def sim(lens) -> SimCamera:
    return SimCamera(lens, _path, MARKER, seed=3)


@pytest.fixture(scope="module")
def run(sim, true_camera):
    """40 frames along the path, tracked: (true poses, results, frames)."""
    tracker = Tracker(true_camera, GEOMETRY)
    truth, results, frames = [], [], []
    for k in range(40):
        t = 0.6 * k
        pose = _path(t)
        frame = sim.render(pose)
        truth.append(pose)
        frames.append(frame)
        results.append(tracker.update(t, frame))
    return truth, results, frames


def test_led_pose_within_half_a_millimetre_and_a_fifth_of_a_degree(run):
    truth, results, _ = run
    assert all(r.status == "ok" for r in results)
    pos = [math.hypot(r.x - p[0], r.y - p[1]) for p, r in zip(truth, results, strict=True)]
    head = [_heading_error(r.theta, p[2]) for p, r in zip(truth, results, strict=True)]
    assert max(pos) < 0.0005
    assert math.degrees(max(head)) < 0.2
    assert all(-math.pi < r.theta <= math.pi for r in results)
    assert np.any(np.abs(np.diff([r.theta for r in results])) > math.pi)  # crossed the branch cut


def test_pixels_are_the_led_centres(run, sim):
    truth, results, _ = run
    for pose, r in zip(truth, results, strict=True):
        front, back = sim.led_pixels(pose)
        assert math.hypot(r.u_front - front[0], r.v_front - front[1]) < 0.2
        assert math.hypot(r.u_back - back[0], r.v_back - back[1]) < 0.2


def test_mapping_raised_leds_to_the_floor_is_off_by_more_than_a_centimetre(run, true_camera):
    """The regression test for parallax: the same pixels at z = 0 put the robot centimetres off."""
    truth, results, _ = run
    pix = np.array([[r.u_front, r.v_front, r.u_back, r.v_back] for r in results]).T
    right = poses_from_pixels(true_camera, GEOMETRY, *pix)
    wrong = poses_from_pixels(
        true_camera,
        MarkerGeometry(SEPARATION, height=0.0, axle_offset=OFFSET, separation_tolerance=1.0),
        *pix,
    )
    t = np.array(truth)
    err_right = np.hypot(right.x - t[:, 0], right.y - t[:, 1])
    err_wrong = np.hypot(wrong.x - t[:, 0], wrong.y - t[:, 1])
    assert err_right.max() < 0.0005
    assert err_wrong.max() > 0.010
    assert np.sqrt(np.mean(err_wrong**2)) > 20 * np.sqrt(np.mean(err_right**2))


def test_remapping_stored_pixels_reproduces_the_tracker(run, true_camera):
    _, results, _ = run
    pix = np.array([[r.u_front, r.v_front, r.u_back, r.v_back] for r in results]).T
    again = poses_from_pixels(true_camera, GEOMETRY, *pix)
    assert np.all(again.status == "ok")
    assert np.allclose(again.x, [r.x for r in results], atol=1e-12)
    assert np.allclose(again.theta, [r.theta for r in results], atol=1e-12)
    assert np.allclose(again.separation, SEPARATION, atol=0.0005)
    # Missing pixels stay missing; an impossible separation is rejected.
    pix2 = pix.copy()
    pix2[0, 0] = np.nan
    pix2[2, 1] = pix2[0, 1] + 200
    moved = poses_from_pixels(true_camera, GEOMETRY, *pix2)
    assert moved.status[0] == "missing" and moved.status[1] == "rejected" and np.isnan(moved.x[1])


def test_tracking_through_an_estimated_floor_calibration(lens, sim):
    """Camera intrinsics known, floor pose from a board on the floor: still well under a millimetre."""
    floor_image = render_plane(
        lens, PlanePose.world_plane(lens, 0.0), CheckerBoard(9, 6, 0.06), rng=np.random.default_rng(1)
    )
    view = detect_board(floor_image, Chessboard(9, 6, 0.06), "floor.png")
    intrinsics = CameraModel(lens.image_size, lens.K, lens.dist, "paper")
    camera = floor_from_view(intrinsics, view, marker_height=HEIGHT).camera
    tracker = Tracker(camera, MarkerGeometry(SEPARATION, axle_offset=OFFSET))  # height from the file
    for k in range(10):
        pose = _path(1.3 * k)
        r = tracker.update(1.3 * k, sim.render(pose))
        assert r.ok and math.hypot(r.x - pose[0], r.y - pose[1]) < 0.001
        assert math.degrees(_heading_error(r.theta, pose[2])) < 0.3


def test_hidden_led_is_missing(sim, true_camera):
    tracker = Tracker(true_camera, GEOMETRY)
    r = tracker.update(0.0, sim.render(_path(0.0), hide=["front"]))
    assert r.status == "missing" and "front (red) LED not found" in r.reason
    assert math.isnan(r.x) and math.isnan(r.u_front) and math.isfinite(r.u_back)
    r = tracker.update(0.05, sim.render(_path(0.05), hide=["front", "back"]))
    assert r.status == "missing" and "and" in r.reason


def test_led_cut_by_the_image_border_is_missing(sim, true_camera):
    """A centroid cut by the border is biased inwards: better no pose than a wrong one."""
    front = true_camera.pixels_to_plane(np.array([[1.0, 384.0]]), HEIGHT)[0]
    mid = front + np.array([SEPARATION / 2, 0.0])  # heading pi: the front LED is the leftmost
    pose = (mid[0] - OFFSET[0], mid[1] - OFFSET[1], math.pi)
    r = Tracker(true_camera, GEOMETRY).update(0.0, sim.render(pose))
    assert r.status == "missing" and "front (red) LED at the edge of the image" in r.reason


def test_reflection_is_rejected_and_never_paired(sim, true_camera):
    pose = _path(2.0)
    front, _ = MARKER.led_positions(pose)
    reflection = Glow(front[0] + 0.12, front[1] - 0.09, 0.0, MARKER.front_bgr)  # on the floor, 15 cm off
    tracker = Tracker(true_camera, GEOMETRY)
    r = tracker.update(0.0, sim.render(pose, hide=["front"], glows=[reflection]))
    assert r.status == "rejected" and "separation" in r.reason and math.isnan(r.x)
    # With the real LED visible too, the reflection loses the pairing.
    r = tracker.update(0.05, sim.render(pose, glows=[reflection]))
    assert r.ok and math.hypot(r.x - pose[0], r.y - pose[1]) < 0.0005


def test_two_markers_in_view_are_ambiguous_until_locked(sim, true_camera):
    pose, other = _path(2.0), (-0.3, 0.25, 1.0)
    f2, b2 = MARKER.led_positions(other)
    second = [
        Glow(*f2, bgr=MARKER.front_bgr, sigma=MARKER.led_sigma),
        Glow(*b2, bgr=MARKER.back_bgr, sigma=MARKER.led_sigma),
    ]
    tracker = Tracker(true_camera, GEOMETRY)
    r = tracker.update(0.0, sim.render(pose, glows=second))
    assert r.status == "rejected" and "markers in view" in r.reason
    tracker.update(0.05, sim.render(pose))
    r = tracker.update(0.1, sim.render(pose, glows=second))
    assert r.ok and math.hypot(r.x - pose[0], r.y - pose[1]) < 0.0005


def test_gating_rejects_jumps_then_relocks_after_losing_the_robot(sim, true_camera):
    config = TrackerConfig(lost_after=0.5)
    tracker = Tracker(true_camera, GEOMETRY, config)
    a, b = (0.0, 0.0, 0.0), (0.4, 0.2, 0.0)
    assert tracker.update(0.0, sim.render(a)).ok and tracker.locked
    r = tracker.update(0.05, sim.render(b))
    assert r.status == "rejected" and "from where the robot can be" in r.reason
    r = tracker.update(0.7, sim.render(b))  # lock lost: the whole frame is searched, no gate
    assert r.ok and abs(r.x - 0.4) < 0.0005


def test_locked_tracking_follows_every_frame_of_a_full_size_camera(lens, true_camera):
    """Its speed (the 60 fps target) is measured by bench/vision.py, not here."""
    sim = SimCamera(lens, _path, MARKER, seed=4, fps=30, duration=2.0)
    frames = list(sim)
    assert frames[0][1].shape == (768, 1024, 3)
    tracker = Tracker(true_camera, GEOMETRY)
    tracker.update(*frames[0])
    for t, frame in frames[1:]:
        r = tracker.update(t, frame)
        assert r.ok and tracker.locked
        x, y, _ = _path(t)
        assert math.hypot(r.x - x, r.y - y) < 0.002


def test_tracker_refuses_what_it_cannot_use(lens, true_camera):
    no_floor = CameraModel(lens.image_size, lens.K, lens.dist, "paper")
    with pytest.raises(BadInput, match="floor calibration"):
        Tracker(no_floor, GEOMETRY)
    no_height = CameraModel(lens.image_size, lens.K, lens.dist, "paper", R=lens.R, t=lens.t)
    with pytest.raises(BadInput, match="marker height"):
        Tracker(no_height, MarkerGeometry(SEPARATION))
    with pytest.raises(BadInput, match="odd"):
        Tracker(true_camera, GEOMETRY, TrackerConfig(open_kernel=2))
    with pytest.raises(BadInput, match="colour"):
        Tracker(true_camera, GEOMETRY).update(0.0, np.zeros((768, 1024), np.uint8))
    with pytest.raises(BadInput, match="unknown LED colour"):
        LedColour.named("purple")
    assert LedColour.named("Blue").channel == 0
