"""Recorded video (`labtool run --record-video`): the raw frames beside the session, re-tracked later.

The frames are written by a thread of their own (labtool/capture/video.py): these tests check
that the run with a video is the run without one (the same rows, byte for byte, on the
injected clock), that the codec moves no LED (re-tracking the video gives the live poses
again), that a full queue drops frames from the video and never waits, and that a disk the
video fills stops the video, not the run.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from full_disk import InjectedDisk, run_video_until_full

from drivers.camera import FrameClock, load_frame_times
from labtool.capture.rig import RigSpec
from labtool.capture.run import LabRun, RunRequest
from labtool.capture.video import VideoRecorder
from labtool.cli import main
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.profiles import load_profile
from labtool.planning.choice import phase_plans
from labtool.session.reader import load
from labtool.vision.retrack import load_calibration, retrack

TABLES = ("encoders.csv", "commands.csv", "poses.csv")


def _run(folder: Path, **request) -> LabRun:
    profile = load_profile("khepera2")
    plans = [phase_plans(profile, path="generic", duration=1.5, validation=0.0, seed=2)[0]]
    rig = RigSpec(seed=5, image_size=(640, 480))
    lab = LabRun(RunRequest(plans=plans, profile=profile, rig=rig, component="test", out=folder, **request))
    assert lab.run().status == "complete"
    return lab


def _frames_in(video: Path) -> int:
    cap = cv2.VideoCapture(str(video))
    n = 0
    while cap.read()[0]:
        n += 1
    return n


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Path]:
    """The same simulated run twice, on the injected clock: without its video, and with it."""
    root = tmp_path_factory.mktemp("video")
    _run(root / "plain")
    # A queue that holds the whole run: on the injected clock the camera outruns any encoder
    # (the video's thread is niced below the loop), and this run must keep every frame.
    _run(root / "video", record_video="auto", video={"queue_frames": 400})
    return root / "plain", root / "video"


def test_a_run_with_its_video_records_the_same_rows_as_without(recorded) -> None:
    plain, video = recorded
    for table in TABLES:  # no control cycle, encoder row or pose lost or moved by the video's thread
        assert (video / table).read_bytes() == (plain / table).read_bytes(), table
    manifest = json.loads((video / "session.json").read_text())
    record = manifest["video"]
    assert record["file"] == "video.mkv" and record["codec"] == "HFYU" and record["lossless"] is True
    assert record["dropped"] == 0 and "stopped" not in record
    assert manifest["camera"]["frame_times"] == "simulated"
    # frames.csv: one row per frame of the video, numbered 0.., at the times of the poses.
    times = load_frame_times(video / "frames.csv")
    assert len(times) == record["frames"] == _frames_in(video / "video.mkv") == len(load(plain).poses)
    assert np.array_equal(np.round(times, 6), load(video).poses.t)
    assert not (plain / "frames.csv").exists() or (plain / "frames.csv").read_text() == "frame,t\n"


def test_the_stored_video_retracks_to_the_live_poses_and_to_a_new_marker(recorded) -> None:
    _, folder = recorded
    data = load(folder)
    camera, _ = load_calibration(data, None)
    again, note = retrack(data, camera, source="video")
    assert note["source"] == "video" and note["poses_ok_after"] == note["poses_ok_before"] > 15
    live, redone = data.poses, again.poses
    assert np.array_equal(live.status, redone.status)
    ok = live.is_ok
    # Lossless: the same pixels, the same detections, the same poses (to the digits poses.csv keeps).
    assert np.abs(redone.x[ok] - live.x[ok]).max() < 1e-6 and np.abs(redone.y[ok] - live.y[ok]).max() < 1e-6
    # Another marker: the video's frames and the LED pixels poses.csv kept agree on its poses.
    mount = MarkerMount(load_profile("khepera2").marker.separation, 0.012, -0.004, 0.05)
    by_video, _ = retrack(data, camera, mount, source="video")
    by_pixels, _ = retrack(data, camera, mount, source="pixels")
    assert np.abs(by_video.poses.x[ok] - by_pixels.poses.x[ok]).max() < 1e-5
    assert np.abs(by_video.poses.x[ok] - live.x[ok]).max() > 0.005  # it did move the poses


def test_replay_retrack_source_video_runs_from_the_command_line(recorded, capsys) -> None:
    _, folder = recorded
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    rc = main(["replay", str(folder), "--retrack", "--source", "video", "--json"])
    out, err = capsys.readouterr()
    assert rc in (0, 5), err
    assert json.loads(out)["replay"]["source"] == "video" and "re-tracked from video" in err
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before  # replay writes nothing


def test_retracking_from_video_a_session_without_one_says_how_to_keep_one(recorded, capsys) -> None:
    plain, _ = recorded
    assert main(["replay", str(plain), "--retrack", "--source", "video"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--record-video" in err and len(err.splitlines()) == 1


def test_a_full_queue_drops_frames_from_the_video_and_never_waits(tmp_path: Path) -> None:
    held = threading.Event()
    rows: list[tuple[int, float]] = []

    def slow_row(index: int, t: float) -> None:  # a disk that stalls on the first frame's row
        held.wait(10)
        rows.append((index, t))

    video = VideoRecorder(tmp_path, frame_row=slow_row, origin=lambda: 100.0, fps=20, queue_frames=2)
    frame = np.full((48, 64, 3), 90, np.uint8)
    video.offer(99.0, frame)  # before the session's start: not kept, not a drop
    video.offer(100.0, frame)
    while video._queue.qsize():  # the thread took the first frame and waits in its row
        threading.Event().wait(0.001)
    for k in range(1, 10):
        video.offer(100.0 + 0.05 * k, frame)  # returns at once: 2 queued, the rest dropped
    assert video.dropped == 7
    held.set()
    record = video.close()
    assert record["frames"] == 3 and record["dropped"] == 7
    assert rows == [(0, 0.0), (1, pytest.approx(0.05)), (2, pytest.approx(0.1))]
    assert _frames_in(tmp_path / "video.mkv") == 3


def test_a_disk_the_video_fills_stops_the_video_and_not_the_run(tmp_path: Path) -> None:
    headroom = 2 * 1024 * 1024
    with InjectedDisk(tmp_path) as disk:
        disk.capacity = 8 * 1024 * 1024
        free = lambda: disk.capacity - disk.used()  # noqa: E731
        result = run_video_until_full(tmp_path, headroom=headroom, free_space=free)
        left = disk.capacity - disk.used()
    assert result["status"] == "complete" and result["exit_code"] == 0, result
    folder = tmp_path / "s"
    data = load(folder)
    record = data.manifest["video"]
    assert "disk is nearly full" in record["stopped"] and 0 < record["frames"] < len(data.poses)
    assert left > headroom // 2  # the tables and the ending had their room
    frames = load_frame_times(folder / "frames.csv")
    assert len(frames) == record["frames"] == _frames_in(folder / "video.mkv")
    stop = [e for e in data.events if e["kind"] == "video"]
    assert stop and stop[0]["event"] == "stopped" and stop[0]["frames"] == record["frames"]
    assert "robot_stop" in [e["kind"] for e in data.events] and data.warnings == ()


def test_a_live_camera_keeps_the_clock_its_first_frame_had() -> None:
    device = FrameClock()
    # The driver's stamp 30 ms old: the frame is stamped at its exposure, on the caller's clock.
    assert device.stamp(10.0, 4970.0, 5.0) == pytest.approx(9.97)
    assert device.kind == "device"
    assert device.stamp(10.1, None, 5.1) == 10.1 and device.fallbacks == 1  # one without: received
    assert device.stamp(10.2, 3000.0, 5.2) == 10.2 and device.fallbacks == 2  # 2.2 s old: implausible
    host = FrameClock()
    assert host.stamp(3.0, 120.0, 5000.0) == 3.0  # a stream position, not a monotonic time
    assert host.kind == "host"
    assert host.stamp(3.05, 4999.99e3, 5000.0) == 3.05  # stays host: one stream, one latency
