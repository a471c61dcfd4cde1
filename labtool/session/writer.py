"""The session writer: streams one session to a folder so that a crash loses at most a second.

Writing follows the Bluesky idea that every run has a start, a stream of
timestamped rows and a stop with an exit status: the manifest says
`recording` from the first moment, rows are appended and flushed by a
background thread at least twice a second, and the manifest is only ever
replaced atomically. While a `Writer` is alive it holds an advisory lock on
`encoders.csv`, so that a reader can tell a live session from an interrupted one.

Every file is created new in a new folder (`labtool.files.writing`: O_EXCL, O_NOFOLLOW), and
the space the ending needs is set aside when the session starts: a full disk stops the run,
but the rows written up to then, the final stop and the manifest saying `aborted` and why still
reach the disk.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import math
import os
import threading
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from labtool.errors import LabtoolError, SessionWriteError
from labtool.files.writing import create_new, reserve_space, write_atomic
from labtool.session.format import (
    CAMERA,
    COMMANDS,
    ENCODERS,
    EVENTS,
    FORMAT,
    FRAMES,
    IMU,
    MANIFEST,
    PIXEL_COLUMNS,
    POSE_STATUSES,
    POSES,
    RESULTS,
    VERSION,
    check_session_id,
    iso_utc,
    make_session_id,
)

# Set aside on the disk when a session starts, and given back to write its ending: the rows
# still buffered (a stream flushes at STREAM_BUFFER), those that came after a write failed (up
# to LATE_ROWS), and the final manifest twice over (the new one is written before the old goes).
RESERVE_FILE = ".labtool-reserve"
RESERVE = 256 * 1024
STREAM_BUFFER = 16 * 1024
LATE_ROWS = 64 * 1024
BLOCK_ROWS = 2000  # rows a block of `encoders` / `poses` formats and appends at once


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """JSON into `path` inside its folder, atomically and never through a planted link."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    try:
        write_atomic(path, text, inside=path.parent)
    except LabtoolError as exc:
        raise SessionWriteError(f"{exc} (the data recorded so far is kept in {path.parent})") from None


def _finite(values: Sequence[float]) -> None:
    if not all(map(math.isfinite, values)):
        raise ValueError("non-finite value")


def _fmt(value: float, digits: int) -> str:
    if not math.isfinite(value):
        raise ValueError("non-finite value")
    return f"{value:.{digits}f}"


def poses_header(with_pixels: bool) -> str:
    return "t,x,y,theta,status" + ("," + ",".join(PIXEL_COLUMNS) if with_pixels else "")


def pose_row(
    t: float,
    x: float | None,
    y: float | None,
    theta: float | None,
    status: str = "ok",
    pixels: tuple[float, float, float, float] | None = None,
    *,
    with_pixels: bool = False,
) -> str:
    """One line of poses.csv (no newline): x, y, theta empty unless ok, pixel columns when kept."""
    if status not in POSE_STATUSES:
        raise ValueError(f"pose status must be one of {POSE_STATUSES}")
    if status == "ok":
        if x is None or y is None:
            raise ValueError("an ok pose needs x and y")
        # theta None: a position without a heading (a pose source of positions only)
        row = f"{_fmt(t, 6)},{_fmt(x, 7)},{_fmt(y, 7)},{'' if theta is None else _fmt(theta, 7)},ok"
    else:
        row = f"{_fmt(t, 6)},,,,{status}"
    if with_pixels:
        if pixels is None:
            row += ",,,,"
        else:
            row += "," + ",".join("" if not math.isfinite(p) else f"{p:.3f}" for p in pixels)
    return row


# --------------------------------------------------------------------------- writer


class _Stream:
    """One append-only CSV or JSONL file of the new folder, with its own buffer, under the writer's lock.

    A failed write keeps what it could not write in the buffer, so that once space is given back
    the file goes on exactly where it stopped (no row lost, none written twice).
    """

    def __init__(self, path: Path, header: str | None) -> None:
        self.path = path
        self.header = header
        self.fd: int | None = None
        self.buffer = bytearray()

    def open(self) -> int:
        if self.fd is None:
            self.fd = create_new(self.path)
            if self.header is not None:
                self.buffer += (self.header + "\n").encode()
        return self.fd

    def write(self, row: str) -> None:
        self.open()
        self.buffer += row.encode("utf-8") + b"\n"

    def flush(self, sync: bool = False) -> None:
        if self.fd is None:
            return
        while self.buffer:
            n = os.write(self.fd, self.buffer)
            del self.buffer[:n]
        if sync:
            os.fsync(self.fd)

    def close(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None


class Writer:
    """Streams one session to a folder, so that a crash loses at most the last second.

    Rows are appended as they come (from any thread); a flusher thread pushes
    them to the operating system every `flush_interval` seconds, and phase
    boundaries and `finish` flush and fsync. A failed write (a full disk, a
    removed folder) raises `SessionWriteError` on that call and on every row
    after it, so that the caller stops; those rows (the final stop) are kept
    all the same, and `finish` writes them and the ending into the space set
    aside at the start (`RESERVE` bytes in `RESERVE_FILE`, deleted then). The
    rows already on disk stay readable whatever happens.
    """

    def __init__(
        self,
        folder: Path | str,
        *,
        session_id: str | None = None,
        robot: dict[str, Any],
        created: datetime | None = None,
        manifest: dict[str, Any] | None = None,
        pose_pixels: bool = False,
        encoder_rtt: bool = True,
        flush_interval: float = 0.5,
        camera_poses: bool = True,
        imu_yaw: bool = False,
    ) -> None:
        self.folder = Path(folder)
        self.id = check_session_id(session_id or self.folder.name, where="session id")
        created = created or datetime.now(UTC)
        for key in ("ticks_per_rev", "nominal"):
            if key not in robot:
                raise ValueError(f"robot description needs '{key}'")
        try:
            self.folder.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            raise SessionWriteError(
                f"{self.folder} already exists; choose another --out folder or remove the old one"
            ) from None
        except OSError as exc:
            raise SessionWriteError(
                f"could not create {self.folder}: {exc.strerror or exc}; check the path and permissions"
            ) from None
        self._reserve = self.folder / RESERVE_FILE
        try:
            reserve_space(self._reserve, RESERVE)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.rmdir(self.folder)
            raise SessionWriteError(
                f"could not start a session in {self.folder}: {exc.strerror or exc}"
                + ("; free some disk space first" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "")
            ) from None
        self._manifest: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "id": self.id,
            "created": iso_utc(created),
            "status": "recording",
            "robot": dict(robot),
            "phases": [],
        }
        if manifest:
            self._manifest.update(manifest)
        self._lock = threading.RLock()
        self._last_t = 0.0  # latest row time: where an open phase ends if finish() is not told
        self._first_t: float | None = None
        self._phase_encoders = 0  # encoder rows since the open phase began
        self._error: SessionWriteError | None = None
        self._late = 0  # bytes of rows kept since a write failed, for the ending to write
        self._finished = False
        self._pose_pixels = pose_pixels
        self._encoder_rtt = encoder_rtt
        self._streams = {
            ENCODERS: _Stream(self.folder / ENCODERS, "t,left,right" + (",rtt" if encoder_rtt else "")),
            POSES: _Stream(self.folder / POSES, poses_header(pose_pixels)),
            COMMANDS: _Stream(self.folder / COMMANDS, "t,left,right"),
            EVENTS: _Stream(self.folder / EVENTS, None),
            FRAMES: _Stream(self.folder / FRAMES, "frame,t"),
            # The robot's gyro (an addition to the format): created with its first row.
            IMU: _Stream(self.folder / IMU, "t,yaw_rate" + (",yaw" if imu_yaw else "")),
        }
        self._imu_yaw = imu_yaw
        self._guard(self._streams[ENCODERS].open)
        if camera_poses:  # a session with a gyro as its only reference has no poses.csv at all
            self._guard(self._streams[POSES].open)
        # The lock tells readers a process is still writing (released by the kernel on any death).
        fcntl.flock(self._streams[ENCODERS].open(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        self._guard(self._flush_all)
        self._write_manifest()
        self._stop_flusher = threading.Event()
        self._flusher = threading.Thread(
            target=self._flush_loop, args=(flush_interval,), name=f"session-flush-{self.id}", daemon=True
        )
        self._flusher.start()

    @classmethod
    def create(
        cls, root: Path | str, path_kind: str, *, created: datetime | None = None, **kwargs: Any
    ) -> Writer:
        """A new session folder under `root` named from the UTC start time and the path."""
        created = created or datetime.now(UTC)
        base = make_session_id(created, path_kind)
        root = Path(root)
        session_id, n = base, 1
        while (root / session_id).exists():
            n += 1
            session_id = f"{base}.{n}"
        return cls(root / session_id, session_id=session_id, created=created, **kwargs)

    # -- context manager: an exception leaving the block aborts the session with its message
    def __enter__(self) -> Writer:
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if not self._finished:
            if exc is None:
                self.finish("complete")
            else:
                reason = str(exc) or exc.__class__.__name__
                with contextlib.suppress(SessionWriteError):
                    self.finish("aborted", reason=reason)

    @property
    def manifest(self) -> dict[str, Any]:
        with self._lock:
            return json.loads(json.dumps(self._manifest))

    @property
    def finished(self) -> bool:
        return self._finished

    # -- rows
    def encoder(self, t: float, left: int, right: int, rtt: float | None = None) -> None:
        row = f"{_fmt(t, 6)},{int(left)},{int(right)}"
        if self._encoder_rtt:
            row += "," + ("" if rtt is None else _fmt(rtt, 6))
        self._append(ENCODERS, row, t)
        self._phase_encoders += 1

    def pose(
        self,
        t: float,
        x: float | None,
        y: float | None,
        theta: float | None,
        status: str = "ok",
        pixels: tuple[float, float, float, float] | None = None,
    ) -> None:
        self._append(POSES, pose_row(t, x, y, theta, status, pixels, with_pixels=self._pose_pixels), t)

    # -- many rows at once (an import): the same bytes as the calls above, row for row. A lock, a
    # check and a buffer write a block instead of each row: an hour of a ROS bag (180 000 encoder
    # rows, 360 000 poses) took 4.3 s row by row on a 2 GHz core.
    def encoders(self, t: Sequence[float], left: Sequence[int], right: Sequence[int]) -> None:
        _finite(t)
        tail = "," if self._encoder_rtt else ""  # the rtt column, empty: not measured
        for lo in range(0, len(t), BLOCK_ROWS):
            ts = t[lo : lo + BLOCK_ROWS]
            rows = zip(ts, left[lo : lo + BLOCK_ROWS], right[lo : lo + BLOCK_ROWS], strict=True)
            text = "\n".join([f"{a:.6f},{int(b)},{int(c)}{tail}" for a, b, c in rows])
            self._append(ENCODERS, text, max(ts), first=ts[0])
            self._phase_encoders += len(ts)

    def poses(
        self,
        t: Sequence[float],
        x: Sequence[float],
        y: Sequence[float],
        theta: Sequence[float],
        status: Sequence[str],
    ) -> None:
        """Poses without pixel columns' values; a pose that is not ok has no x, y, theta."""
        _finite(t)
        if not set(status) <= set(POSE_STATUSES):
            raise ValueError(f"pose status must be one of {POSE_STATUSES}")
        tail = ",,,," if self._pose_pixels else ""
        for lo in range(0, len(t), BLOCK_ROWS):
            hi = lo + BLOCK_ROWS
            ts = t[lo:hi]
            rows = []
            for a, b, c, d, s in zip(ts, x[lo:hi], y[lo:hi], theta[lo:hi], status[lo:hi], strict=True):
                if s == "ok" and not math.isfinite(d):  # a position without a heading
                    _finite((b, c))
                    rows.append(f"{a:.6f},{b:.7f},{c:.7f},,ok{tail}")
                elif s == "ok":
                    _finite((b, c, d))
                    rows.append(f"{a:.6f},{b:.7f},{c:.7f},{d:.7f},ok{tail}")
                else:
                    rows.append(f"{a:.6f},,,,{s}{tail}")
            self._append(POSES, "\n".join(rows), max(ts), first=ts[0])

    def imu(self, t: Sequence[float], yaw_rate: Sequence[float], yaw: Sequence[float] | None = None) -> None:
        """Gyro rows (imu.csv): yaw rate in rad/s and, with `imu_yaw`, the yaw in rad (NaN: empty)."""
        _finite(t)
        _finite(yaw_rate)
        if self._imu_yaw != (yaw is not None):
            raise ValueError("give yaw exactly when the writer was made with imu_yaw")
        for lo in range(0, len(t), BLOCK_ROWS):
            hi = lo + BLOCK_ROWS
            ts = t[lo:hi]
            if yaw is None:
                rows = [f"{a:.6f},{b:.8f}" for a, b in zip(ts, yaw_rate[lo:hi], strict=True)]
            else:
                rows = [
                    f"{a:.6f},{b:.8f}," + (f"{c:.7f}" if math.isfinite(c) else "")
                    for a, b, c in zip(ts, yaw_rate[lo:hi], yaw[lo:hi], strict=True)
                ]
            self._append(IMU, "\n".join(rows), max(ts), first=ts[0])

    def command(self, t: float, left: int, right: int) -> None:
        self._append(COMMANDS, f"{_fmt(t, 6)},{int(left)},{int(right)}", t)

    def frame(self, index: int, t: float) -> None:
        self._append(FRAMES, f"{int(index)},{_fmt(t, 6)}", t)

    def event(self, t: float, kind: str, **fields: Any) -> None:
        record = {"t": round(float(t), 6), "kind": kind, **fields}
        self._append(EVENTS, json.dumps(record, allow_nan=False, default=str), float(t))

    # -- phases and manifest
    def begin_phase(self, name: str, t0: float, path: dict[str, Any] | None = None, **extra: Any) -> None:
        with self._lock:
            phases = self._manifest["phases"]
            if phases and "t1" not in phases[-1]:
                raise ValueError(f"phase '{phases[-1]['name']}' is still open")
            if phases and t0 < phases[-1]["t1"]:
                raise ValueError("phases must not overlap")
            phases.append({"name": name, "t0": round(float(t0), 6), "path": dict(path or {}), **extra})
            self._phase_encoders = 0
            self.event(t0, "phase_start", phase=name)
            self._boundary()

    def end_phase(self, t1: float, **extra: Any) -> None:
        with self._lock:
            phase = self._open_phase()
            if phase is None:
                raise ValueError("no phase is open")
            phase["t1"] = max(round(float(t1), 6), phase["t0"] + 1e-6)
            phase.update(extra)
            self.event(t1, "phase_end", phase=phase["name"])
            self._boundary()

    def update_manifest(self, **keys: Any) -> None:
        """Add or replace top-level manifest keys (robot.firmware, camera, simulation, ...)."""
        with self._lock:
            for key, value in keys.items():
                if key in ("format", "version", "id", "status", "phases"):
                    raise ValueError(f"'{key}' is managed by the writer")
                self._manifest[key] = value
            self._write_manifest()

    def write_camera(self, camera: dict[str, Any]) -> None:
        write_json_atomic(self.folder / CAMERA, camera)

    def finish(
        self,
        status: str = "complete",
        reason: str | None = None,
        t: float | None = None,
        *,
        summary: dict[str, Any] | None = None,
    ) -> None:
        """Close any open phase, flush everything, and record how the run ended (and its `summary`)."""
        if status not in ("complete", "aborted"):
            raise ValueError("a writer finishes a session as 'complete' or 'aborted'")
        with self._lock:
            if self._finished:
                return
            self._finished = True
            self._stop_flusher.set()
            phase = self._open_phase()
            if phase is not None:
                end = self._last_t if t is None else float(t)
                phase["t1"] = max(round(end, 6), phase["t0"] + 1e-6)
                if len(self._manifest["phases"]) == 1 and self._phase_encoders < 2:
                    # Stopped as the first phase began: a reader leaves out a phase without two
                    # readings, which would leave none; the rows at rest go in `setup` below.
                    self._manifest["phases"].clear()
            if not self._manifest["phases"] and self._first_t is not None:
                # Stopped before any motion (a refused path, a robot that never answered): the
                # format needs a phase, and the rows recorded at rest are worth keeping.
                end = max(self._last_t, self._first_t + 1e-6)
                self._manifest["phases"].append(
                    {
                        "name": "setup",
                        "t0": round(self._first_t, 6),
                        "t1": round(end, 6),
                        "path": {"kind": "rest"},
                    }
                )
            self._manifest["status"] = status
            if reason:
                self._manifest["reason"] = reason
            if summary:
                self._manifest["summary"] = summary
            errors = self._write_ending()
            if errors:
                raise errors[0]

    def _write_ending(self) -> list[SessionWriteError]:
        """Give back the reserved space, then write what is left: after a failed write (a full
        disk) the final command and events first, then the manifest, then the other rows."""
        with contextlib.suppress(OSError):
            os.unlink(self._reserve)
        errors: list[SessionWriteError] = []

        def attempt(action: Any) -> None:
            try:
                self._guard(action)
            except SessionWriteError as exc:
                errors.append(exc)

        failed = self._error is not None
        first = [COMMANDS, EVENTS] if failed else list(self._streams)
        for name in first:
            attempt(lambda stream=self._streams[name]: stream.flush(sync=True))
        try:
            self._write_manifest()
        except SessionWriteError as exc:
            errors.append(exc)
        for name in self._streams:
            if name not in first:
                attempt(lambda stream=self._streams[name]: stream.flush(sync=True))
        for stream in self._streams.values():
            stream.close()
        return errors

    # -- internals
    def _open_phase(self) -> dict[str, Any] | None:
        phases = self._manifest["phases"]
        return phases[-1] if phases and "t1" not in phases[-1] else None

    def _append(self, name: str, row: str, t: float, first: float | None = None) -> None:
        """One row, or a block of rows joined by line ends (`first`: the time of its first row)."""
        with self._lock:
            if self._finished:
                raise ValueError(f"session {self.id} is finished; no more rows can be written")
            stream = self._streams[name]
            if self._error is not None:
                # The run is stopping: the rows it still sends (the final 0,0, robot_stop, the error)
                # are kept for the ending, which writes them into the space set aside.
                with contextlib.suppress(OSError):
                    stream.open()
                if self._late + len(row) < LATE_ROWS and stream.fd is not None:
                    stream.write(row)
                    self._late += len(row) + 1
                    self._last_t = max(self._last_t, t)
                raise self._error
            self._last_t = max(self._last_t, t)
            if self._first_t is None:
                self._first_t = t if first is None else first
            self._guard(lambda: stream.write(row))
            if len(stream.buffer) >= STREAM_BUFFER:
                self._guard(stream.flush)

    def _guard(self, action: Any) -> Any:
        try:
            return action()
        except OSError as exc:
            self._error = SessionWriteError(
                f"could not write to {self.folder}: {exc.strerror or exc}; free disk space or check the "
                "drive, then start a new session (the data recorded so far is kept and loads)"
            )
            raise self._error from None

    def _flush_all(self, sync: bool = False) -> None:
        for stream in self._streams.values():
            self._guard(lambda stream=stream: stream.flush(sync))

    def _boundary(self) -> None:
        self._flush_all(sync=True)
        self._write_manifest()

    def _write_manifest(self) -> None:
        try:
            write_json_atomic(self.folder / MANIFEST, self._manifest)
        except SessionWriteError as exc:
            self._error = exc
            raise

    def _flush_loop(self, interval: float) -> None:
        while not self._stop_flusher.wait(interval):
            with self._lock:
                if self._finished or self._error is not None:
                    return
                with contextlib.suppress(SessionWriteError):
                    self._flush_all()


def write_results(folder: Path | str, results: dict[str, Any]) -> Path:
    """results.json is derived: replaced atomically, never appended, never through a planted link.

    Raises `WriteFailed` (a full disk, a read-only folder) or `BadInput` (a link or a folder in
    the way), naming the file.
    """
    return _replace_json(Path(folder), RESULTS, results)


def rewrite_manifest(folder: Path | str, manifest: dict[str, Any]) -> Path:
    """session.json of a session no writer holds, replaced whole (what was measured after the run:
    labtool/session/amend.py), so that a reader sees the old manifest or the new one, never half.

    Raises as `write_results` does; the recorded rows are never touched.
    """
    return _replace_json(Path(folder), MANIFEST, manifest)


def _replace_json(folder: Path, name: str, data: dict[str, Any]) -> Path:
    path = folder / name
    write_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n", inside=folder)
    return path
