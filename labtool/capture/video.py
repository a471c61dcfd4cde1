"""The raw frames of a run, kept beside the session (`labtool run --record-video`).

A session's poses are what the tracker made of the frames with the calibration and the marker
of the day; the frames themselves let a later calibration, or another marker, track the run
again (`labtool replay --retrack --source video`). They are written by a thread of their own,
so that the control loop never waits on a codec or a disk:

- `offer(t, frame)` is called where the frames are tracked (the camera's thread, or the
  engine's for the stepped simulated camera); it only puts the frame in a bounded queue. A
  full queue drops the frame from the video and counts it: the robot's tick never waits.
- the thread encodes each frame into `video.<ext>` and then writes its row of `frames.csv`
  (`frame,t`: the index in the video and the session time), so that frames.csv holds exactly
  the frames the video holds, in order, numbered 0, 1, 2, ...
- the video lives within the session's disk budget: it stops, with a line in events.jsonl
  (kind `video`) and its reason in session.json, before it would leave less than `headroom`
  free on the disk for the tables (the encoders, poses, commands and the ending, which the
  session writer's reserve protects) or grow past the reader's limit for video files. A disk
  that fills up stops the video first; the run goes on.

The codec must not move a corner or an LED's centre: lossless HuffYUV in Matroska by default
(12 ms a 1024x768 frame on this machine; FFV1, also lossless, took 111 ms -- slower than the
20 Hz camera), FFV1 where HuffYUV cannot be written, MJPG (lossy, its error recorded) only when
asked or when neither lossless codec can be. docs/camera.md has the measurements.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from labtool.errors import BadInput, SessionWriteError
from labtool.files.reading import MiB
from labtool.files.writing import create_new
from labtool.session.format import VIDEO_LIMIT


@dataclass(frozen=True)
class Codec:
    name: str  # as `--record-video` takes it
    fourcc: str
    suffix: str
    lossless: bool


CODECS = {
    "huffyuv": Codec("huffyuv", "HFYU", ".mkv", True),
    "ffv1": Codec("ffv1", "FFV1", ".mkv", True),
    "mjpg": Codec("mjpg", "MJPG", ".avi", False),
}
AUTO = ("huffyuv", "ffv1", "mjpg")  # what "auto" tries, in order
# Free space the video leaves on the disk: the tables of a run grow by about 2 kB/s (encoders at
# 16 Hz, poses with pixels at 20 Hz), so this is days of them, besides the writer's own reserve.
HEADROOM = 64 * MiB
QUEUE_FRAMES = 32  # 75 MB of 1024x768 frames, 1.6 s of a 20 Hz camera
NICE = 10  # the video thread's niceness: a tenth of the control loop's share of a busy CPU


def free_bytes(folder: Path) -> int:
    """Space an unprivileged writer may still use on the disk that holds `folder`."""
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


class VideoRecorder:
    """Encodes offered frames into `folder/video.*` on its own thread; see the module docstring.

    `frame_row(index, t)` records a frame's row (the session writer's `frame`); it is called
    on the video's thread, after the frame is in the video. `origin()` is the clock reading of
    session time 0, None until the run has started (frames before it are not kept, as the
    engine keeps no pose before it). `free_space` and `limit` are the disk budget's measures,
    injectable for the tests' full disks.
    """

    def __init__(
        self,
        folder: Path,
        *,
        frame_row: Callable[[int, float], None],
        origin: Callable[[], float | None],
        fps: float,
        codec: str = "auto",
        queue_frames: int = QUEUE_FRAMES,
        headroom: int = HEADROOM,
        limit: int = VIDEO_LIMIT,
        free_space: Callable[[], int] | None = None,
        event: Callable[..., None] | None = None,
    ) -> None:
        if codec != "auto" and codec not in CODECS:
            raise BadInput(f"--record-video {codec}: choose auto, {', '.join(CODECS)}")
        self.folder = Path(folder)
        self._choices = AUTO if codec == "auto" else (codec,)
        self._frame_row = frame_row
        self._origin = origin
        self._fps = float(fps) if fps and fps > 0 else 20.0
        self._headroom = int(headroom)
        self._limit = int(limit)
        self._free = free_space or (lambda: free_bytes(self.folder))
        self._event = event
        self._queue: queue.Queue[tuple[float, np.ndarray] | None] = queue.Queue(maxsize=queue_frames)
        self._writer: cv2.VideoWriter | None = None
        self.codec: Codec | None = None
        self.path: Path | None = None
        self.image_size: tuple[int, int] | None = None
        self.frames = 0  # in the video (and in frames.csv)
        self.dropped = 0  # offered while the queue was full
        self.stopped: str | None = None  # why the video ended before the run did
        self._stopped_at: float | None = None
        self._largest = 0  # the largest growth of the file by one frame, bytes
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="session-video", daemon=True)
        self._thread.start()

    # -- the producer's side: never blocks
    def offer(self, t: float, frame: np.ndarray) -> None:
        origin = self._origin()
        if origin is None or t < origin or self._closed.is_set() or self.stopped is not None:
            return
        try:
            self._queue.put_nowait((t - origin, np.array(frame, copy=True)))
        except queue.Full:
            self.dropped += 1

    # -- the end
    def close(self, timeout: float = 30.0) -> dict[str, Any]:
        """Encode what is queued, close the file and return the manifest's `video` record."""
        if not self._closed.is_set():
            self._closed.set()
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=timeout)
            self._thread.join(timeout)
            if self._thread.is_alive():  # a disk that hangs: the frames still queued are lost
                self._stop("the video did not finish writing in time", None)
        return self.record()

    def record(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "file": self.path.name if self.path is not None else None,
            "codec": self.codec.fourcc if self.codec else None,
            "lossless": self.codec.lossless if self.codec else None,
            "fps": self._fps,
            "image_size": list(self.image_size) if self.image_size else None,
            "frames": self.frames,
            "dropped": self.dropped,
        }
        if self.stopped is not None:
            out["stopped"] = self.stopped
            out["stopped_at"] = self._stopped_at
        return out

    # -- the thread
    def _run(self) -> None:
        # Below the control loop for the scheduler: on a busy machine the video falls behind and
        # drops frames rather than take the CPU from the robot's tick (the encoder's own threads,
        # started from this one, inherit it). Linux nice is per thread; raising it needs no right.
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)
        while True:
            item = self._queue.get()
            if item is None:
                break
            if self.stopped is not None:
                continue  # stopped: what is still queued is not kept
            t, frame = item
            try:
                self._write(t, frame)
            except SessionWriteError as exc:  # frames.csv could not be written: the disk is full
                self._stop(f"frames.csv could not be written ({exc})", t)
            except Exception as exc:  # an encoder failure stops the video, never the run
                self._stop(f"the video failed: {type(exc).__name__}: {exc}", t)
        self._release()

    def _write(self, t: float, frame: np.ndarray) -> None:
        if self._writer is None:
            self._open(frame)
        assert self._writer is not None and self.path is not None
        size = self._size()
        need = self._largest or frame.nbytes  # the next frame's growth: the largest yet, or raw
        if self._free() - need < self._headroom:
            self._stop(
                f"the disk is nearly full: the video stopped to leave {self._headroom // MiB} MiB "
                "for the session's tables",
                t,
            )
            return
        if size + need > self._limit:
            self._stop(f"the video reached its limit of {self._limit // MiB} MiB", t)
            return
        if frame.shape[1::-1] != self.image_size:
            self._stop(f"the camera changed its frame size to {frame.shape[1]}x{frame.shape[0]}", t)
            return
        self._writer.write(frame)
        self._largest = max(self._largest, self._size() - size)
        self._frame_row(self.frames, t)
        self.frames += 1

    def _open(self, frame: np.ndarray) -> None:
        height, width = frame.shape[:2]
        self.image_size = (width, height)
        for name in self._choices:
            codec = CODECS[name]
            path = self.folder / f"video{codec.suffix}"
            # Created new first (O_EXCL, O_NOFOLLOW), as every file of a session is; OpenCV then
            # opens it by name and writes into that regular file.
            if not path.exists():
                os.close(create_new(path))
            fourcc = cv2.VideoWriter_fourcc(*codec.fourcc)
            writer = cv2.VideoWriter(str(path), fourcc, self._fps, (width, height))
            if writer.isOpened():
                self._writer, self.codec, self.path = writer, codec, path
                return
            writer.release()
            with contextlib.suppress(OSError):
                path.unlink()
        raise RuntimeError(f"this OpenCV cannot write {', '.join(self._choices)} video")

    def _size(self) -> int:
        try:
            return os.stat(self.path).st_size if self.path is not None else 0
        except OSError:
            return 0

    def _stop(self, reason: str, t: float | None) -> None:
        if self.stopped is not None:
            return
        self.stopped, self._stopped_at = reason, None if t is None else round(t, 6)
        if self._event is not None:
            with contextlib.suppress(Exception):  # the disk may be full: the manifest says it too
                self._event(t or 0.0, "video", event="stopped", detail=reason, frames=self.frames)

    def _release(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.release()


class FrameTap:
    """Between a frame source and its tracker: shows each frame to `sink` (a `VideoRecorder`)
    before it is tracked, so the video holds the raw frame the pose was made from."""

    def __init__(self, tracker: Any) -> None:
        self.tracker = tracker
        self.sink: VideoRecorder | None = None

    def update(self, t: float, frame: Any) -> Any:
        sink = self.sink
        if sink is not None:
            sink.offer(t, frame)
        return self.tracker.update(t, frame)
