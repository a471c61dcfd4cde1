"""Printed tags as the marker: the tag tracker on frames the simulated camera renders, against the truth,
`labtool camera track` on a video written to disk, and the tag's spec as the command line takes it."""

from __future__ import annotations

import csv
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from drivers.camera import VideoFileSource
from drivers.sim.camera import SimCamera
from drivers.sim.geometry import PinholeCamera
from drivers.sim.tags import PrintedTag, TagMarker
from labtool.cli import main
from labtool.errors import BadInput
from labtool.kinematics.marker import TAG_DICTIONARIES, MarkerMount, TagSpec
from labtool.kinematics.profiles import load_profile, profile_toml
from labtool.vision.camera_model import CameraModel
from labtool.vision.tag_tracker import TagGeometry, TagTracker
from labtool.vision.tracker import poses_from_pixels

HEIGHT, OFFSET, YAW = 0.035, (-0.006, 0.002), 0.05
FPS = 20.0


def _path(t: float) -> tuple[float, float, float]:
    """A loop that turns through +-pi, under a tilted camera 1.6 m up."""
    return 0.4 * math.cos(0.3 * t), 0.28 * math.sin(0.6 * t), 0.3 * t + 0.4 * math.sin(t)


def _heading_error(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


@pytest.fixture(scope="module")
def lens() -> PinholeCamera:
    return PinholeCamera.overhead(f=1100.0, k1=-0.2, height=1.6, roll=0.01, pitch=-0.03, yaw=0.2)


@pytest.fixture(scope="module")
def camera(lens) -> CameraModel:
    return CameraModel(lens.image_size, lens.K, lens.dist, "full", R=lens.R, t=lens.t, marker_height=HEIGHT)


def _sim(lens, dictionary: str, *, floor_ids=(3,), **kwargs) -> SimCamera:
    marker = TagMarker(dictionary, 7, 0.05, height=HEIGHT, axle_offset=OFFSET, yaw=YAW)
    floor = [PrintedTag(dictionary, i, 0.05, x=-0.3 + 0.12 * k, y=0.2, heading=0.4)
             for k, i in enumerate(floor_ids)]
    return SimCamera(lens, _path, marker, floor_tags=floor, seed=2, **kwargs)


def _geometry(dictionary: str) -> TagGeometry:
    mount = MarkerMount(forward=-OFFSET[0], left=-OFFSET[1], yaw=YAW, tag=TagSpec(dictionary, 7, 0.05))
    return TagGeometry.of(mount, HEIGHT)


@pytest.mark.parametrize(
    ("dictionary", "pos_mm", "head_deg"), [("DICT_4X4_50", 0.3, 0.3), ("DICT_APRILTAG_36h11", 0.5, 1.0)]
)
def test_the_tag_tracker_recovers_the_axle_pose_and_never_the_floor_tag(
    lens, camera, dictionary, pos_mm, head_deg
):
    sim = _sim(lens, dictionary, jpeg_quality=85)
    tracker = TagTracker(camera, _geometry(dictionary))
    errors, headings = [], []
    for k in range(24):
        t = 0.45 * k  # frames far apart: the window search and the full frame both in play
        pose = _path(t)
        r = tracker.update(t, sim.render(pose))
        assert r.ok, r.reason
        errors.append(math.hypot(r.x - pose[0], r.y - pose[1]))
        headings.append(_heading_error(r.theta, pose[2]))
    # Every frame near the truth: the distractor of the same family (id 3) was never taken for it.
    assert max(errors) < 3 * pos_mm / 1000
    assert math.sqrt(np.mean(np.square(errors))) < pos_mm / 1000
    assert math.degrees(math.sqrt(np.mean(np.square(headings)))) < head_deg
    # The LED tracker's trap: the tag taken as lying on the floor is off by r h / (Z - h), 8 mm here.
    floor_tracker = TagTracker(camera, TagGeometry(TagSpec(dictionary, 7, 0.05), 0.0, OFFSET, -YAW, 0.5))
    pose = _path(3.0)
    wrong = floor_tracker.update(0.0, sim.render(pose))
    assert wrong.ok and math.hypot(wrong.x - pose[0], wrong.y - pose[1]) > 0.006


def test_a_twin_a_wrong_size_and_no_tag_are_lost_frames_not_guesses(lens, camera):
    pose = _path(1.0)
    twin = _sim(lens, "DICT_4X4_50", floor_ids=(7,))  # the robot's own id lying on the floor
    r = TagTracker(camera, _geometry("DICT_4X4_50")).update(0.0, twin.render(pose))
    assert r.status == "rejected" and "seen 2 times" in r.reason and math.isnan(r.x)
    frame = _sim(lens, "DICT_4X4_50").render(pose)
    bigger = TagGeometry(TagSpec("DICT_4X4_50", 7, 0.08), HEIGHT, OFFSET, -YAW)
    r = TagTracker(camera, bigger).update(0.0, frame)
    assert r.status == "rejected" and "printed 80 mm" in r.reason
    other_id = TagGeometry(TagSpec("DICT_4X4_50", 9, 0.05), HEIGHT, OFFSET, -YAW)
    r = TagTracker(camera, other_id).update(0.0, frame)
    assert r.status == "missing" and "tag 9 of DICT_4X4_50" in r.reason


def test_locked_on_the_window_search_gives_the_full_frame_pose_and_gates_jumps(lens, camera):
    sim = _sim(lens, "DICT_4X4_50")
    locked = TagTracker(camera, _geometry("DICT_4X4_50"))
    fresh = TagTracker(camera, _geometry("DICT_4X4_50"))
    for k in range(6):
        t = k / FPS
        frame = sim.render(_path(t))
        a = locked.update(t, frame)
        fresh.reset()
        b = fresh.update(t, frame)
        assert a.ok and b.ok and locked.locked
        assert (a.x, a.y, a.theta) == pytest.approx((b.x, b.y, b.theta), abs=1e-4)
    # The robot cannot be 30 cm away 50 ms later: that is another robot carrying the same id.
    t = 6 / FPS
    x, y, th = _path(t)
    r = locked.update(t, sim.render((x + 0.3, y, th)))
    assert r.status == "rejected" and "from where the robot can be" in r.reason


def test_stored_tag_pixels_re_map_to_the_tracked_poses(lens, camera):
    """What `replay --retrack` does with a tag session's pixel columns: the same poses back."""
    sim = _sim(lens, "DICT_4X4_50")
    geometry = _geometry("DICT_4X4_50")
    tracker = TagTracker(camera, geometry)
    rows = [tracker.update(k / FPS, sim.render(_path(k / FPS))) for k in range(5)]
    px = np.array([[r.u_front, r.v_front, r.u_back, r.v_back] for r in rows])
    again = poses_from_pixels(camera, geometry.pixel_pair(), px[:, 0], px[:, 1], px[:, 2], px[:, 3])
    assert list(again.status) == ["ok"] * 5
    np.testing.assert_allclose(again.x, [r.x for r in rows], atol=1e-6)
    np.testing.assert_allclose(again.theta, [r.theta for r in rows], atol=1e-6)


def test_the_dictionary_table_is_opencvs_and_a_bad_tag_is_one_sentence():
    for name, (bits, count) in TAG_DICTIONARIES.items():
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        assert (d.markerSize, d.bytesList.shape[0]) == (bits, count), name
    spec = TagSpec.parse("dict_apriltag_36H11:586:0.05")
    assert (spec.dictionary, spec.id, spec.size, spec.cells, spec.text) == (
        "DICT_APRILTAG_36h11", 586, 0.05, 8, "DICT_APRILTAG_36h11:586:0.05"
    )
    mount = MarkerMount.parse_tag("DICT_4X4_50:7:0.05,0.01,-0.002,2")
    assert (mount.forward, mount.left, mount.yaw) == pytest.approx((0.01, -0.002, math.radians(2)))
    assert MarkerMount.from_record(mount.record()) == mount  # as a session manifest keeps it
    for text, words in [
        ("DICT_4X4_50:50:0.05", "ids 0 to 49"),
        ("DICT_9X9_50:1:0.05", "unknown tag dictionary"),
        ("DICT_4X4_50:7:50", "in metres"),
        ("DICT_4X4_50:7", "is not DICT:ID:SIZE"),
        ("DICT_4X4_50:7:0.05,1", "FORWARD,LEFT"),
    ]:
        with pytest.raises(BadInput, match=words):
            MarkerMount.parse_tag(text)


def test_a_profile_keeps_its_tag(tmp_path):
    profile = load_profile("khepera2")
    mount = MarkerMount(forward=0.004, tag=TagSpec("DICT_5X5_100", 42, 0.03))
    path = tmp_path / "tagged.toml"
    path.write_text(profile_toml(replace(profile, marker=mount)))
    assert load_profile(str(path)).marker == mount
    path.write_text(profile_toml(profile).replace("[marker]", '[marker]\ntag = "DICT_5X5_100:420:0.03"'))
    with pytest.raises(BadInput, match=r"marker\.tag: tag id 420"):
        load_profile(str(path))


# --------------------------------------------------------------------------- camera track


@pytest.fixture(scope="module")
def recording(lens, camera, tmp_path_factory):
    """30 frames of the tag robot as an MJPG AVI at 20 fps, and the camera file: (folder, truth)."""
    folder = tmp_path_factory.mktemp("track")
    camera.save(folder / "camera.json")
    sim = _sim(lens, "DICT_4X4_50")
    writer = cv2.VideoWriter(str(folder / "run.avi"), cv2.VideoWriter_fourcc(*"MJPG"), FPS, lens.image_size)
    truth = []
    for k in range(30):
        pose = _path(k / FPS)
        frame = sim.render(pose)
        if k == 12:  # the robot under a hand: a lost frame, kept as a row
            frame[:] = 120
        writer.write(frame)
        truth.append(pose)
    writer.release()
    return folder, truth


def test_camera_track_writes_the_session_poses_of_a_video(recording, capsys):
    folder, truth = recording
    out = folder / "poses.csv"
    rc = main([
        "camera", "track", str(folder / "run.avi"), "--calibration", str(folder / "camera.json"),
        "--tag", f"DICT_4X4_50:7:0.05,{-OFFSET[0]},{-OFFSET[1]},{math.degrees(YAW)}", "--out", str(out),
    ])
    assert rc == 0
    assert "30 frames, 29 ok, 1 missing, 0 rejected; t from container" in capsys.readouterr().out
    with out.open() as fh:
        reader = csv.DictReader(fh)
        header = ["t", "x", "y", "theta", "status", "u_front", "v_front", "u_back", "v_back"]
        assert reader.fieldnames == header
        rows = list(reader)
    assert [float(r["t"]) for r in rows] == pytest.approx([k / FPS for k in range(30)])
    assert rows[12]["status"] == "missing" and rows[12]["x"] == ""
    for r, (x, y, th) in zip(rows, truth, strict=True):
        if r["status"] == "ok":
            assert math.hypot(float(r["x"]) - x, float(r["y"]) - y) < 1e-3
            assert _heading_error(float(r["theta"]), th) < math.radians(0.5)


def test_camera_track_bad_inputs_are_one_sentence(recording, tmp_path, capsys):
    folder, _ = recording
    video, cal = str(folder / "run.avi"), str(folder / "camera.json")
    small = CameraModel.load(cal)
    small.image_size = (640, 480)
    small.save(tmp_path / "small.json")
    images = tmp_path / "images"
    images.mkdir()
    cases = [
        ([video, "--calibration", cal, "--out", str(tmp_path / "p.csv")], "needs the marker"),
        ([str(images), "--calibration", cal, "--tag", "DICT_4X4_50:7:0.05", "--out", str(tmp_path / "p.csv")],
         "give their frame rate with --fps"),
        ([cal, "--calibration", cal, "--tag", "DICT_4X4_50:7:0.05", "--out", str(tmp_path / "p.csv")],
         "not a format OpenCV can decode"),
        ([video, "--calibration", str(tmp_path / "small.json"), "--tag", "DICT_4X4_50:7:0.05", "--out",
          str(tmp_path / "p.csv")], "calibrate the camera at the size it recorded"),
        ([video, "--calibration", cal, "--tag", "DICT_4X4_50:7:0.05", "--out", str(tmp_path)], "is a folder"),
        ([video, "--calibration", cal, "--tag", "DICT_4X4_50:7:0.05", "--marker", "0.04,0,0", "--out",
          str(tmp_path / "p.csv")], "not allowed with argument"),
    ]
    for args, words in cases:
        rc = main(["camera", "track", *args])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and words in err, (args, err)
    assert not (tmp_path / "p.csv").exists()


def test_a_video_is_stamped_by_its_container_and_frames_csv_wins(recording, tmp_path):
    folder, _ = recording
    source = VideoFileSource(folder / "run.avi", container_clock=True)
    times = [source.read()[0] for _ in range(3)]
    assert times == pytest.approx([0.0, 0.05, 0.1]) and source.clock == "container"
    assert source.frame_count == 30
    source.close()
    rows = "".join(f"{k},{1.5 + k / 30:.6f}\n" for k in range(30))
    (tmp_path / "frames.csv").write_text("frame,t\n" + rows)
    (tmp_path / "run.avi").symlink_to(folder / "run.avi")
    stamped = VideoFileSource(tmp_path / "run.avi", frames_csv=tmp_path / "frames.csv", container_clock=True)
    assert stamped.read()[0] == pytest.approx(1.5) and stamped.clock == "frames.csv"
    stamped.close()
