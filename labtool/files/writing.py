"""Writing a file without following what someone planted: atomic, never through a link, never outside.

A derived file (results.json, an export) replaces its old version by a rename, so a reader sees
the old file or the new one, never half of either. The temporary file is created with O_EXCL
and O_NOFOLLOW (a link planted under its name is refused, not followed), the target is refused
when it exists as anything but a regular file (a symbolic link to ~/.bashrc, a folder, a FIFO),
and, given `inside`, a path that resolves outside that folder is refused.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path

from labtool.errors import BadInput, WriteFailed
from labtool.files.reading import within


def check_target(path: Path, *, inside: Path | None = None) -> None:
    """Refuse to write `path` if it is a link or not a regular file, or if it lies outside `inside`."""
    if inside is not None and not within(path.parent, inside):
        raise BadInput(f"refusing to write {path}: it lies outside {inside}")
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise WriteFailed(f"cannot write {path} ({exc.strerror or exc})") from None
    if stat.S_ISLNK(info.st_mode):
        raise BadInput(
            f"refusing to write {path}: it is a symbolic link (to {os.readlink(path)}); remove the link "
            "or write elsewhere with --out"
        )
    if not stat.S_ISREG(info.st_mode):
        raise BadInput(f"refusing to write {path}: it exists and is not a regular file")


def write_atomic(path: Path | str, data: str | bytes, *, inside: Path | str | None = None) -> Path:
    """Replace `path` with `data` (str is written as UTF-8): temporary file, fsync, rename."""
    path = Path(path)
    folder = Path(inside) if inside is not None else None
    check_target(path, inside=folder)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except FileExistsError:
        raise BadInput(
            f"refusing to write {path}: {tmp.name} is in the way (a leftover or a planted file); remove it"
        ) from None
    except OSError as exc:
        raise WriteFailed(
            f"could not write {path}: {exc.strerror or exc}; check the folder and its permissions"
        ) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise WriteFailed(
            f"could not write {path}: {exc.strerror or exc}; free disk space or check permissions "
            "(nothing else was changed)"
        ) from None
    return path
