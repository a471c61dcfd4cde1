"""Tracking a recorded video (or a folder of images) into poses, offline: `labtool camera track`.

A lab that records with any camera software can calibrate from it: each frame is tracked as the
live camera's would be (LEDs or a tag, the same trackers), stamped with its time in the video --
the container's own presentation time where it has one, else index / fps (frames.csv beside it
wins over both) -- and written as a poses.csv of the session format, lost frames included with
their status, so `import csv` or a session's encoders can take it from there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from drivers.camera import CameraError, ImageFolderSource, VideoFileSource
from labtool.errors import BadInput, CameraFailure, device_errors
from labtool.files.reading import open_regular
from labtool.session.format import FRAMES, VIDEO_LIMIT
from labtool.session.writer import pose_row, poses_header
from labtool.vision.tracker import TrackResult
from labtool.vision.trackers import MarkerTracker


@dataclass
class Recording:
    """An opened video or image folder: its frames in order, how many it holds, how they are stamped."""

    source: VideoFileSource | ImageFolderSource
    path: Path
    total: int | None
    folder_clock: str = ""

    @property
    def clock(self) -> str:
        """What the times are: 'frames.csv', 'container' (the video's own), or 'index / fps'."""
        return self.source.clock if isinstance(self.source, VideoFileSource) else self.folder_clock

    def close(self) -> None:
        self.source.close()


def open_recording(path: Path, *, fps: float | None = None) -> Recording:
    """A video file OpenCV reads, or a folder of images; a frames.csv beside (or in) it gives the times.

    The file is checked first: OpenCV opens by name and would wait on a FIFO or read a device.
    A folder of images needs `fps` unless its frames.csv stamps them.
    """
    if path.is_dir():
        frames = path / FRAMES
        if fps is None and not frames.is_file():
            raise BadInput(
                f"{path} is a folder of images without frames.csv: give their frame rate with --fps"
            )
        with device_errors():
            source: VideoFileSource | ImageFolderSource = ImageFolderSource(
                path, frames_csv=frames if frames.is_file() else None, fps=fps or 1.0
            )
        clock = "frames.csv" if frames.is_file() else "index / fps"
        return Recording(source, path, len(source.files), clock)
    open_regular(path, limit=VIDEO_LIMIT, what="video").close()
    frames = path.with_name(FRAMES)
    try:
        video = VideoFileSource(
            path, frames_csv=frames if frames.is_file() else None, fps=fps, container_clock=True
        )
    except CameraError as exc:  # a file given by name that is no video: bad input, not a camera fault
        raise BadInput(str(exc).rstrip(".")) from None
    return Recording(video, path, video.frame_count)


@dataclass
class TrackedVideo:
    results: list[TrackResult] = field(default_factory=list)
    interrupted: bool = False

    def counts(self) -> dict[str, int]:
        out = {"ok": 0, "missing": 0, "rejected": 0}
        for r in self.results:
            out[r.status] += 1
        return out

    def poses_csv(self) -> str:
        """The session format's poses.csv, pixel columns included (the LEDs', or the tag's edge midpoints)."""
        rows = [poses_header(True)]
        for r in self.results:
            ok = r.ok
            rows.append(
                pose_row(
                    r.t, r.x if ok else None, r.y if ok else None, r.theta if ok else None, r.status,
                    (r.u_front, r.v_front, r.u_back, r.v_back), with_pixels=True,
                )
            )
        return "\n".join(rows) + "\n"


def track_recording(
    recording: Recording, tracker: MarkerTracker, *, on_frame: Callable[[int], None] | None = None
) -> TrackedVideo:
    """Every frame through `tracker`, in order; Ctrl-C keeps what was tracked (`interrupted`)."""
    out = TrackedVideo()
    last = -float("inf")
    try:
        with device_errors():
            while (item := recording.source.read()) is not None:
                t, frame = item
                if not t > last:
                    raise CameraFailure(
                        f"{recording.path}: frame {len(out.results)} is stamped {t:.6f} s, not after the "
                        f"frame before ({last:.6f} s): fix frames.csv or give --fps"
                    )
                if not out.results:
                    _check_size(recording.path, frame, tracker)
                last = t
                out.results.append(tracker.update(t, frame))
                if on_frame is not None:
                    on_frame(len(out.results))
    except KeyboardInterrupt:
        out.interrupted = True
    finally:
        recording.close()
    if not out.results and not out.interrupted:
        raise CameraFailure(f"{recording.path} holds no frames OpenCV can decode")
    return out


def _check_size(path: Path, frame: object, tracker: MarkerTracker) -> None:
    shape = getattr(frame, "shape", ())
    size = (int(shape[1]), int(shape[0])) if len(shape) >= 2 else None
    if size != tuple(tracker.camera.image_size):
        w, h = tracker.camera.image_size
        raise BadInput(
            f"{path} has {size[0] if size else '?'}x{size[1] if size else '?'} frames, the calibration is "
            f"for {w}x{h}: calibrate the camera at the size it recorded"
        )
