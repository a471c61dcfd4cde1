"""Camera sources: a live OpenCV device, a video file, a folder of images.

All share one small interface, `CameraSource` (`read()` -> (t, BGR frame) or
None at the end, `close()`, iteration, context manager), so the experiment
engine uses a webcam, a recorded video and the simulated camera
(drivers/sim/camera.py) interchangeably.

A live camera is read by a grab thread that keeps only the newest frame:
OpenCV's capture otherwise queues frames, and a tracker that falls behind
would see the past with fresh timestamps. Timestamps come from the driver
(V4L2's buffer time, on the monotonic clock) when it provides them, so that the
stamp is the exposure rather than the moment Python got round to it; else from
the host's clock as the frame is received. `FrameClock` decides which at the
first frame and keeps to it, since a stream stamped half by one clock and half
by the other would carry two latencies, and the estimator's time offset absorbs
one constant latency only.

Failures raise `CameraError`, whose message is a sentence for the operator;
labtool maps it to its own `CameraFailure` (drivers never import labtool).
"""

from __future__ import annotations

import csv
import math
import os
import re
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from drivers.clock import Clock, MonotonicClock

Frame = tuple[float, np.ndarray]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")


class CameraError(Exception):
    """A camera could not be opened or read; the message says what to do."""


@runtime_checkable
class CameraSource(Protocol):
    def read(self) -> Frame | None: ...

    def close(self) -> None: ...

    def __iter__(self) -> Iterator[Frame]: ...

    def __enter__(self) -> CameraSource: ...

    def __exit__(self, *exc: object) -> None: ...


class _Source:
    """Iteration and the context manager on top of `read()` and `close()`."""

    def read(self) -> Frame | None:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def __iter__(self) -> Iterator[Frame]:
        while (item := self.read()) is not None:
            yield item

    def __enter__(self) -> _Source:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_frame_times(path: str | Path) -> list[float]:
    """Timestamps from a `frames.csv` (columns frame,t) of the session format, by frame index."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise CameraError(f"cannot read {p}: {exc.strerror or exc}.") from exc
    rows = list(csv.reader(lines))
    if not rows or [h.strip() for h in rows[0][:2]] != ["frame", "t"]:
        raise CameraError(f"{p}, line 1: expected the header 'frame,t'.")
    times: dict[int, float] = {}
    for lineno, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            times[int(row[0])] = float(row[1])
        except (IndexError, ValueError):
            if lineno == len(rows):  # a last line cut short by a crash is ignored
                break
            raise CameraError(f"{p}, line {lineno}: expected an integer frame and a time.") from None
    if not times:
        return []
    n = max(times) + 1
    if len(times) != n:
        missing = next(k for k in range(n) if k not in times)
        raise CameraError(f"{p}: no time for frame {missing}; frames must be numbered 0, 1, 2, ...")
    return [times[k] for k in range(n)]


class FrameClock:
    """Whose clock stamps a live camera's frames: decided at the first frame, then kept.

    `device`: the driver gives each frame a time on the host's monotonic clock (V4L2's buffer
    timestamp, which OpenCV's V4L2 backend reports as CAP_PROP_POS_MSEC), less than a second
    old when received; `host`: it does not (a backend whose POS_MSEC is the position in a
    stream, or none), and the frame is stamped when received. A device stamp missing or
    implausible later (older than a second, in the future) falls back to the receive time for
    that frame, counted in `fallbacks`.
    """

    MAX_AGE = 1.0

    def __init__(self) -> None:
        self.kind: str | None = None
        self.fallbacks = 0

    def stamp(self, arrival: float, device_msec: float | None, monotonic_now: float) -> float:
        """The frame's time on the caller's clock, which read `arrival` when time.monotonic() read
        `monotonic_now`; `device_msec` is the driver's stamp in ms on the monotonic clock."""
        age = None
        if device_msec is not None and device_msec > 0:
            age = monotonic_now - device_msec / 1000.0
            if not 0.0 <= age < self.MAX_AGE:
                age = None
        if self.kind is None:
            self.kind = "device" if age is not None else "host"
        if self.kind == "device":
            if age is not None:
                return arrival - age
            self.fallbacks += 1
        return arrival


class OpenCVCamera(_Source):
    """A live camera through OpenCV: a V4L2 index or device path (or any URL OpenCV opens).

    `settings` are extra `cv2.CAP_PROP_*` values to set, e.g. a fixed exposure
    and white balance so that the LEDs do not saturate.
    """

    def __init__(
        self,
        device: int | str,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        settings: dict[int, float] | None = None,
        clock: Clock | None = None,
        buffer_size: int = 1,
        timeout: float = 2.0,
    ) -> None:
        self.device = device
        self.fps = fps
        self.stamps = FrameClock()
        self.clock: Clock = clock or MonotonicClock()
        self.timeout = float(timeout)
        self.frames_dropped = 0
        self._cap = _open_capture(device)
        self._cap.set(cv2.CAP_PROP_BUFFERSIZE, buffer_size)
        for prop, value in (
            (cv2.CAP_PROP_FRAME_WIDTH, width),
            (cv2.CAP_PROP_FRAME_HEIGHT, height),
            (cv2.CAP_PROP_FPS, fps),
            *((settings or {}).items()),
        ):
            if value is not None:
                self._cap.set(prop, float(value))
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._seq = 0
        self._taken = 0
        self._ended = False
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab_loop, name=f"camera-{device}", daemon=True)
        self._thread.start()

    @property
    def frame_clock(self) -> str | None:
        """`device` or `host` (FrameClock), None before the first frame."""
        return self.stamps.kind

    def _stamp(self) -> float:
        """The frame's time on `clock`: the driver's buffer time when it is on the monotonic clock."""
        arrival = self.clock.now()
        return self.stamps.stamp(arrival, self._cap.get(cv2.CAP_PROP_POS_MSEC), time.monotonic())

    def _grab_loop(self) -> None:
        try:
            while not self._stop.is_set():
                if not self._cap.grab():
                    with self._cond:
                        self._ended = True
                        self._cond.notify_all()
                    return
                stamp = self._stamp()
                ok, frame = self._cap.retrieve()
                if not ok or frame is None:
                    continue
                with self._cond:
                    if self._seq > self._taken:
                        self.frames_dropped += 1
                    self._latest = (stamp, frame)
                    self._seq += 1
                    self._cond.notify_all()
        except Exception as exc:  # reported on the reader's thread
            with self._cond:
                self._error = f"camera {self.device} failed while grabbing: {exc}"
                self._cond.notify_all()

    def read(self) -> Frame | None:
        """The newest frame not yet read; None once the stream has ended."""
        deadline = time.monotonic() + self.timeout
        with self._cond:
            while self._seq == self._taken:
                if self._error:
                    raise CameraError(self._error)
                if self._ended or self._stop.is_set():
                    return None
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise CameraError(
                        f"camera {self.device} sent no frame for {self.timeout:g} s: check its "
                        "cable, and that no other program is using it."
                    )
                self._cond.wait(remaining)
            self._taken = self._seq
            assert self._latest is not None
            return self._latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=max(1.0, self.timeout))
        self._cap.release()
        with self._cond:
            self._cond.notify_all()


def _v4l2_index(device: int | str) -> int | str:
    """/dev/video2 (or a /dev/v4l/by-id/... link to it) as the index 2.

    OpenCV's V4L2 backend opens cameras by index only ("can't be used to capture by name"):
    a path given as a string would never open, however well the camera works.
    """
    if isinstance(device, int):
        return device
    resolved = device if "://" in device else os.path.realpath(device)
    match = re.fullmatch(r"/dev/video(\d+)", resolved)
    return int(match.group(1)) if match else device


def _open_capture(device: int | str) -> cv2.VideoCapture:
    target = _v4l2_index(device)
    is_v4l2 = isinstance(target, int) or str(target).startswith("/dev/")
    backend = cv2.CAP_V4L2 if is_v4l2 and sys.platform.startswith("linux") else cv2.CAP_ANY
    with quiet_opencv():  # the sentence below says what OpenCV's warnings would
        cap = cv2.VideoCapture(target, backend)
        opened = cap.isOpened()
    if not opened:
        cap.release()
        raise CameraError(
            f"cannot open camera {device}: check that it is plugged in, that you may read it "
            "(group 'video') and that no other program is using it."
        )
    return cap


@contextmanager
def quiet_opencv(level: int = cv2.utils.logging.LOG_LEVEL_ERROR) -> Iterator[None]:
    """OpenCV's own log below `level` silenced for the block: a probe that fails is our message to say.

    OpenCV writes its log straight to the process's stderr, where an app's screen is; the app
    also sends that file descriptor to its log (labtool/tui/terminal.py), this only keeps the
    expected warnings of a failed probe out of a command's output.
    """
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(min(previous, level))  # lower is quieter (0 is silent)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(previous)


class VideoFileSource(_Source):
    """Frames of a video file, stamped from frames.csv, explicit times, or frame index / fps.

    With `container_clock`, a video without frames.csv is stamped by its container's own
    presentation times (CAP_PROP_POS_MSEC), which stay right where a recorder dropped frames or
    the rate varied; a container that gives none (each frame's time not after the last) falls
    back to index / fps from there on. `clock` says which was used.
    """

    frame_clock = "file"

    def __init__(
        self,
        path: str | Path,
        *,
        timestamps: Sequence[float] | None = None,
        frames_csv: str | Path | None = None,
        fps: float | None = None,
        container_clock: bool = False,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise CameraError(f"video {self.path} does not exist.")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise CameraError(f"cannot open video {self.path}: not a format OpenCV can decode.")
        if timestamps is None and frames_csv is not None:
            timestamps = load_frame_times(frames_csv)
        self._times = list(timestamps) if timestamps is not None else None
        rate = fps if fps is not None else self._cap.get(cv2.CAP_PROP_FPS)
        if self._times is None and not (rate and rate > 0):
            self._cap.release()
            raise CameraError(f"video {self.path} does not say its frame rate: give the fps.")
        self._period = 1.0 / rate if rate and rate > 0 else 0.0
        self._index = 0
        self._container = container_clock and self._times is None
        self._last: float | None = None
        self.clock = "frames.csv" if self._times is not None else "index / fps"

    @property
    def frame_count(self) -> int | None:
        """The frames the container says it holds (an estimate for some codecs), None if it does not say."""
        n = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
        return int(n) if n and n > 0 and math.isfinite(n) else None

    def read(self) -> Frame | None:
        if self._times is not None and self._index >= len(self._times):
            return None
        ok, frame = self._cap.read()
        if not ok or frame is None:
            return None
        if self._times is not None:
            t = self._times[self._index]
        elif self._container:
            t = self._container_time()
        else:
            t = self._index * self._period
        self._index += 1
        self._last = t
        return t, frame

    def _container_time(self) -> float:
        msec = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        t = msec / 1000.0 if math.isfinite(msec) and msec >= 0 else math.nan
        if self._last is None and t == t:
            self.clock = "container"
            return t
        if self._last is not None and t > self._last and self.clock == "container":
            return t
        self._container = False  # no clock of its own: index / fps from here on
        self.clock = "index / fps" if self._index <= 1 else "container, then index / fps"
        return self._index * self._period if self._last is None else self._last + self._period

    def close(self) -> None:
        self._cap.release()


def _natural_key(path: Path) -> list[object]:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


class ImageFolderSource(_Source):
    """Images of a folder in natural order (img2 before img10), stamped like `VideoFileSource`."""

    frame_clock = "file"

    def __init__(
        self,
        folder: str | Path,
        *,
        timestamps: Sequence[float] | None = None,
        frames_csv: str | Path | None = None,
        fps: float = 1.0,
    ) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise CameraError(f"image folder {self.folder} does not exist.")
        self.files = sorted(
            (p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key
        )
        if not self.files:
            raise CameraError(
                f"no images in {self.folder} (looked for {', '.join(IMAGE_SUFFIXES)})."
            )
        if timestamps is None and frames_csv is not None:
            timestamps = load_frame_times(frames_csv)
        self._times = list(timestamps) if timestamps is not None else None
        if fps <= 0:
            raise CameraError("the frame rate of an image folder must be positive.")
        self._period = 1.0 / fps
        self._index = 0

    def read(self) -> Frame | None:
        if self._index >= len(self.files) or (
            self._times is not None and self._index >= len(self._times)
        ):
            return None
        path = self.files[self._index]
        data = np.fromfile(str(path), dtype=np.uint8)
        frame = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if frame is None:
            raise CameraError(f"cannot read image {path}: not an image file OpenCV can decode.")
        t = self._times[self._index] if self._times is not None else self._index * self._period
        self._index += 1
        return t, frame

    def close(self) -> None:
        self._index = len(self.files)


def open_source(spec: str, *, clock: Clock | None = None, fps: float | None = None) -> CameraSource:
    """A source from the operator's words: '0' or '/dev/video2', a video file, an image folder."""
    text = spec.strip()
    if text.isdigit():
        return OpenCVCamera(int(text), clock=clock, fps=fps)
    if text.startswith("/dev/"):
        return OpenCVCamera(text, clock=clock, fps=fps)
    path = Path(text)
    if path.is_dir():
        frames = path / "frames.csv"
        return ImageFolderSource(
            path, frames_csv=frames if frames.is_file() else None, fps=fps or 1.0
        )
    if path.is_file():
        frames = path.with_name("frames.csv")
        return VideoFileSource(path, frames_csv=frames if frames.is_file() else None, fps=fps)
    if "://" in text:
        return OpenCVCamera(text, clock=clock, fps=fps)
    raise CameraError(
        f"camera source {spec!r} is not a device number, a /dev/video path, a video file or an "
        "image folder."
    )
