"""The app's log: what C libraries write to stderr goes there, never over the screen.

OpenCV (`[ WARN:0@4.363] global cap.cpp:212 ...` when a /dev/video device is probed),
libv4l, GStreamer and FFmpeg write their diagnostics straight to file descriptor 2, the
terminal the app draws on, and Ctrl-L does not clear them. Textual draws through
`sys.__stderr__`, so while the app runs that name is given a duplicate of the terminal,
and descriptor 2 itself is pointed at the log file: Textual's frames still reach the
terminal, every native library's line lands in the log. Python's own `sys.stderr` (a
worker's stray traceback) follows descriptor 2 into the log too. Descriptor 1 is left
alone: the terminal's size is read from it.

The log is `$LABTOOL_LOG`, else `$XDG_STATE_HOME/labtool/app.log` (`~/.local/state/...`);
when it cannot be opened the lines go to the null device -- still never the screen.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

QUIET_ENOUGH = ("SILENT", "FATAL", "ERROR", "WARNING")  # OPENCV_LOG_LEVEL values that keep stdout clean


def keep_opencv_off_stdout() -> None:
    """OpenCV writes its INFO and DEBUG lines to stdout, which is the terminal: at most WARNING.

    Warnings and errors go to stderr, which `native_output_to_log` sends to the log. Set before
    OpenCV is first imported (the app imports it only after its first screen).
    """
    if os.environ.get("OPENCV_LOG_LEVEL", "").upper() not in QUIET_ENOUGH:
        os.environ["OPENCV_LOG_LEVEL"] = "WARNING"
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(min(level, cv2.utils.logging.LOG_LEVEL_WARNING))


def log_path() -> Path:
    given = os.environ.get("LABTOOL_LOG")
    if given:
        return Path(given).expanduser()
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "labtool" / "app.log"


def _open_log(path: Path) -> tuple[int, Path | None]:
    """A descriptor to append to (the log, else the null device) and the log's path if it opened."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
    except OSError:
        return os.open(os.devnull, os.O_WRONLY | os.O_CLOEXEC), None
    os.write(fd, f"--- labtool app, pid {os.getpid()}, {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode())
    return fd, path


@contextlib.contextmanager
def native_output_to_log(path: Path | None = None) -> Iterator[Path | None]:
    """While the block runs, file descriptor 2 writes to the log and `sys.__stderr__` to the terminal.

    Yields the log's path (None when it could not be opened). Does nothing when stderr is not
    a terminal (tests, pipes): there is no screen to protect.
    """
    try:
        is_terminal = sys.__stderr__ is not None and os.isatty(2)
    except (OSError, ValueError):
        is_terminal = False
    if not is_terminal:
        yield None
        return
    sys.stderr.flush()
    terminal_fd = os.dup(2)
    terminal = os.fdopen(terminal_fd, "w", encoding=sys.__stderr__.encoding or "utf-8", errors="replace")
    log_fd, opened = _open_log(path or log_path())
    saved = (sys.__stderr__, sys.stderr)
    os.dup2(log_fd, 2)
    os.close(log_fd)
    sys.__stderr__ = terminal  # type: ignore[misc]  # Textual's driver draws on sys.__stderr__
    try:
        yield opened
    finally:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        with contextlib.suppress(Exception):
            terminal.flush()
        os.dup2(terminal_fd, 2)  # the terminal is fd 2 again
        sys.__stderr__, sys.stderr = saved  # type: ignore[misc]
        terminal.close()
