"""drivers/camera.py: video files, image folders, frames.csv, the grab thread, and their errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera import (
    CameraError,
    CameraSource,
    ImageFolderSource,
    OpenCVCamera,
    VideoFileSource,
    load_frame_times,
    open_source,
)


def _frame(k: int) -> np.ndarray:
    """A frame whose mean brightness encodes its index, robust to JPEG compression."""
    return np.full((48, 64, 3), 10 + 20 * k, np.uint8)


def _index(frame: np.ndarray) -> int:
    return round((float(frame.mean()) - 10) / 20)


@pytest.fixture
def video(tmp_path) -> Path:
    path = tmp_path / "video.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    assert writer.isOpened()
    for k in range(10):
        writer.write(_frame(k))
    writer.release()
    return path


@pytest.fixture
def folder(tmp_path) -> Path:
    d = tmp_path / "frames"
    d.mkdir()
    for k in (0, 1, 2, 10):  # natural order puts img10 last
        cv2.imwrite(str(d / f"img{k}.png"), _frame(min(k, 3)))
    (d / "notes.txt").write_text("not an image")
    return d


def test_video_file_frames_are_stamped_by_index_and_fps(video):
    with VideoFileSource(video) as src:
        assert isinstance(src, CameraSource)
        items = list(src)
    assert [round(t, 6) for t, _ in items] == [round(k / 20, 6) for k in range(10)]
    assert [_index(f) for _, f in items] == list(range(10))


def test_video_file_stamped_from_frames_csv(video, tmp_path):
    csv = tmp_path / "frames.csv"
    csv.write_text("frame,t\n" + "".join(f"{k},{1.5 + 0.049 * k}\n" for k in range(8)))
    with VideoFileSource(video, frames_csv=csv) as src:
        times = [t for t, _ in src]
    assert times == pytest.approx([1.5 + 0.049 * k for k in range(8)])  # stops where the stamps end


def test_open_source_picks_frames_csv_beside_a_video(video):
    (video.parent / "frames.csv").write_text("frame,t\n0,3.0\n1,3.1\n")
    src = open_source(str(video))
    assert isinstance(src, VideoFileSource)
    assert [t for t, _ in src] == [3.0, 3.1]


def test_image_folder_in_natural_order(folder):
    with ImageFolderSource(folder, fps=4.0) as src:
        assert [p.name for p in src.files] == ["img0.png", "img1.png", "img2.png", "img10.png"]
        items = list(src)
    assert [t for t, _ in items] == [0.0, 0.25, 0.5, 0.75]
    assert [_index(f) for _, f in items] == [0, 1, 2, 3]
    assert items[0][1].shape == (48, 64, 3)
    assert isinstance(open_source(str(folder)), ImageFolderSource)


def test_unreadable_image_names_the_file(folder):
    (folder / "img5.png").write_bytes(b"garbage")
    src = ImageFolderSource(folder)
    for _ in range(3):
        src.read()
    with pytest.raises(CameraError, match=r"cannot read image .*img5\.png"):
        src.read()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,frame\n", "line 1: expected the header"),
        ("frame,t\n0,0.0\nx,0.1\n1,0.2\n", "line 3: expected an integer"),
        ("frame,t\n0,0.0\n2,0.1\n", "no time for frame 1"),
    ],
)
def test_bad_frames_csv_names_file_and_line(tmp_path, text, message):
    path = tmp_path / "frames.csv"
    path.write_text(text)
    with pytest.raises(CameraError, match=message) as info:
        load_frame_times(path)
    assert "frames.csv" in str(info.value)


def test_frames_csv_cut_short_by_a_crash_is_read(tmp_path):
    path = tmp_path / "frames.csv"
    path.write_text("frame,t\n0,0.0\n1,0.05\n2")
    assert load_frame_times(path) == [0.0, 0.05]


def test_missing_and_bad_sources_are_camera_errors(tmp_path):
    with pytest.raises(CameraError, match="does not exist"):
        VideoFileSource(tmp_path / "none.avi")
    not_video = tmp_path / "text.avi"
    not_video.write_text("hello")
    with pytest.raises(CameraError, match=r"cannot open video .*text\.avi"):
        VideoFileSource(not_video)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CameraError, match="no images in"):
        ImageFolderSource(empty)
    with pytest.raises(CameraError, match="not a device number"):
        open_source("no-such-thing")
    with pytest.raises(CameraError, match="cannot open camera /dev/video99"):
        OpenCVCamera("/dev/video99")


@pytest.mark.timeout(30)
def test_grab_thread_keeps_only_the_newest_frame(video):
    """OpenCV reading a file as fast as it can: the reader never sees a queue of old frames."""
    cam = OpenCVCamera(str(video), timeout=5.0)
    seen = []
    try:
        while (item := cam.read()) is not None:
            seen.append(item)
    finally:
        cam.close()
    indices = [_index(f) for _, f in seen]
    assert seen and indices == sorted(set(indices))
    assert len(seen) + cam.frames_dropped == 10
    stamps = [t for t, _ in seen]
    assert stamps == sorted(stamps)
    assert not cam._thread.is_alive()


def test_a_v4l2_camera_given_by_path_is_opened_by_its_index(tmp_path):
    """OpenCV's V4L2 backend opens by index only: /dev/video2 (or a by-id link to it) is camera 2."""
    from drivers.camera import _v4l2_index

    link = tmp_path / "usb-Logitech-video-index0"
    link.symlink_to("/dev/video2")  # as /dev/v4l/by-id/ holds them (dangling here: no camera needed)
    assert _v4l2_index("/dev/video0") == 0 and _v4l2_index(3) == 3
    assert _v4l2_index(str(link)) == 2
    assert _v4l2_index("rtsp://camera/stream") == "rtsp://camera/stream"
