"""Writing a file without following what someone planted: atomic, never through a link, never outside.

A derived file (results.json, an export) replaces its old version by a rename, so a reader sees
the old file or the new one, never half of either. The temporary file is created with O_EXCL
and O_NOFOLLOW (a link planted under its name is refused, not followed), the target is refused
when it exists as anything but a regular file (a symbolic link to ~/.bashrc, a folder, a FIFO),
and, given `inside`, a path that resolves outside that folder is refused.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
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


def write_all(fd: int, data: bytes | bytearray | memoryview) -> None:
    """os.write until every byte is written; an OSError (ENOSPC) leaves the rest unwritten."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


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
        try:
            write_all(fd, raw)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise WriteFailed(
            f"could not write {path}: {exc.strerror or exc}; free disk space or check permissions "
            "(nothing else was changed)"
        ) from None
    return path


def make_folder(path: Path | str, *, inside: Path | str | None = None) -> Path:
    """`path` as a folder of its own to write into: made if missing, refused if it is a link or a file.

    An export folder planted as a link to ~/somewhere would otherwise receive the export; a folder
    that exists already (an earlier export) is written into again.
    """
    path = Path(path)
    if inside is not None and not within(path.parent, Path(inside)):
        raise BadInput(f"refusing to write into {path}: it lies outside {inside}")
    try:
        os.mkdir(path, 0o755)
    except FileExistsError:
        pass
    except OSError as exc:
        raise WriteFailed(f"could not create the folder {path}: {exc.strerror or exc}") from None
    info = os.lstat(path)
    if stat.S_ISLNK(info.st_mode):
        raise BadInput(
            f"refusing to write into {path}: it is a symbolic link (to {os.readlink(path)}); remove the "
            "link or write elsewhere with --out"
        )
    if not stat.S_ISDIR(info.st_mode):
        raise BadInput(f"refusing to write into {path}: it exists and is not a folder")
    return path


def create_new(path: Path | str, *, append: bool = True) -> int:
    """A descriptor on a file that did not exist (O_EXCL, O_NOFOLLOW): a planted file or link is refused.

    For the files a session writer streams into its new folder; raises `OSError` as os.open does,
    `FileExistsError` when anything is in the way.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    return os.open(path, flags | (os.O_APPEND if append else 0), 0o644)


def reserve_space(path: Path | str, size: int) -> None:
    """A new file of `size` bytes allocated on the disk, to be deleted when the space is needed.

    posix_fallocate where the file system has it (the blocks are then really taken), else zeros
    written out. Raises `OSError` (ENOSPC) when the disk cannot hold it.
    """
    fd = create_new(path, append=False)
    try:
        try:
            os.posix_fallocate(fd, 0, size)
        except OSError as exc:
            if exc.errno not in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                raise
            write_all(fd, bytes(size))
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(path)
        raise
    os.close(fd)


@contextlib.contextmanager
def staged(target: Path | str, *, inside: Path | str | None = None) -> Iterator[Path]:
    """A private path to write `target`'s new content at (a file or a folder of files), moved into place.

    For writers that write by name (scipy's savemat, matplotlib, a csv.writer, an export format
    added later): the path given to them lies in a fresh folder only this process made (mkdtemp,
    beside `target`), so whatever they do there follows no planted link. When the block ends,
    a file replaces `target` by a rename (which replaces a link, never writes through it); a
    folder has each of its files renamed into `target`, made with `make_folder`. `target` is
    checked first (`check_target`, or `make_folder`'s checks for a folder) and nothing of it is
    changed if the block fails.
    """
    target = Path(target)
    folder = Path(inside) if inside is not None else None
    if folder is not None and not within(target.parent, folder):
        raise BadInput(f"refusing to write {target}: it lies outside {folder}")
    try:
        work = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    except OSError as exc:
        raise WriteFailed(
            f"could not write {target}: {exc.strerror or exc}; check the folder and its permissions"
        ) from None
    try:
        staging = work / target.name
        yield staging
        try:
            if staging.is_dir() and not staging.is_symlink():
                _publish_folder(staging, target, folder)
            elif staging.is_file() and not staging.is_symlink():
                check_target(target, inside=folder)
                _sync(staging)
                os.replace(staging, target)
            else:
                raise WriteFailed(f"could not write {target}: nothing was written")
        except OSError as exc:
            raise WriteFailed(
                f"could not write {target}: {exc.strerror or exc}; free disk space or check permissions"
            ) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _publish_folder(staging: Path, target: Path, inside: Path | None) -> None:
    make_folder(target, inside=inside)
    for item in sorted(staging.iterdir()):
        if item.is_symlink() or not item.is_file():
            raise WriteFailed(f"could not write {target}: {item.name} is not a regular file")
        check_target(target / item.name, inside=target)
    for item in sorted(staging.iterdir()):
        _sync(item)
        os.replace(item, target / item.name)


def _sync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
