"""Format version 1 of a session folder (docs/session-format.md): its files, statuses and ids.

The names are written down once here, for the writer, the reader, the listing
and the exporters alike.
"""

from __future__ import annotations

import math
import re
from datetime import UTC, datetime

from labtool.errors import SessionError
from labtool.files.reading import MiB

FORMAT = "labtool-session"
VERSION = 1
STATUSES = ("recording", "complete", "aborted", "interrupted")
POSE_STATUSES = ("ok", "missing", "rejected")
PIXEL_COLUMNS = ("u_front", "v_front", "u_back", "v_back")
_ID_RE = re.compile(r"[A-Za-z0-9._-]+")

MANIFEST = "session.json"
ENCODERS = "encoders.csv"
POSES = "poses.csv"
COMMANDS = "commands.csv"
EVENTS = "events.jsonl"
CAMERA = "camera.json"
FRAMES = "frames.csv"
RESULTS = "results.json"
IMU = "imu.csv"  # the robot's own gyro: a heading reference without a camera (an addition)
DISTANCES = "distances"  # session.json key: tape-measured straight runs (an addition)
TAPE_PHASE = "tape"  # a phase of the app's: one straight run between two rests, for the tape to measure

# The most a reader takes of each file (docs/session-format.md, "Limits"): a day of recording
# fits with room to spare (encoders at 100 Hz, about 300 MB a day; poses with pixels at 50 Hz,
# about 400 MB), and a link to /dev/zero or a file of another kind is refused at once.
LIMITS = {
    MANIFEST: 16 * MiB,
    ENCODERS: 1024 * MiB,
    POSES: 1024 * MiB,
    COMMANDS: 1024 * MiB,
    FRAMES: 1024 * MiB,
    EVENTS: 256 * MiB,
    CAMERA: 1 * MiB,
    IMU: 1024 * MiB,  # t,yaw_rate,yaw at 200 Hz: about 600 MB a day
    RESULTS: 256 * MiB,  # rls keeps its series: about 1.7 kB per second of identification
}
VIDEO_LIMIT = 64 * 1024 * MiB  # video.*, raw frames kept for re-tracking


# --------------------------------------------------------------------------- ids and small helpers


def check_session_id(session_id: object, where: str = MANIFEST) -> str:
    """An id is a folder name: letters, digits, '-', '_', '.', and never a path."""
    if (
        not isinstance(session_id, str)
        or not _ID_RE.fullmatch(session_id)
        or ".." in session_id
        or session_id.startswith(".")
    ):
        raise SessionError(
            f"{where}: id {session_id!r} is not allowed; use letters, digits, '-', '_' and '.' only "
            "(no '/', no '..')"
        )
    return session_id


def make_session_id(start: datetime, path_kind: str) -> str:
    """'20261213T101500Z-figure8': sorts by time, says what was driven."""
    stamp = start.astimezone(UTC).strftime("%Y%m%dT%H%M%SZ")
    kind = re.sub(r"[^A-Za-z0-9._-]+", "-", path_kind).strip("-.") or "session"
    return f"{stamp}-{kind}"


def iso_utc(moment: datetime) -> str:
    return moment.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{moment.microsecond // 1000:03d}Z"


def is_number(value: object) -> bool:
    """A finite JSON number: not a bool, and not an integer too large for a float (a t0 of 1 followed by
    400 zeros parses as a Python int whose isfinite overflows). Every number a session's JSON holds is
    tested by this one rule, so that no reader of it ends in an OverflowError traceback."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False
