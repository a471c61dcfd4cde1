"""Reading a file someone handed us: a regular file, within a size, optionally inside a folder.

The file is opened without blocking (a FIFO opens at once and is then refused), checked with
fstat on the open descriptor (so what is checked is what is read), and never read past its
limit. Inside a session folder a symbolic link is refused outright, wherever it points: the
folder must hold its data, not point at someone else's.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import stat
from pathlib import Path
from typing import Any, BinaryIO

from labtool.errors import BadInput

MiB = 1 << 20


def _describe(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a named pipe"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def within(path: Path, folder: Path) -> bool:
    """Whether `path`, links resolved, lies inside `folder` (links resolved too)."""
    try:
        return Path(os.path.realpath(path)).is_relative_to(os.path.realpath(folder))
    except (OSError, ValueError):
        return False


def open_regular(
    path: Path | str, *, limit: int, what: str = "file", inside: Path | str | None = None
) -> BinaryIO:
    """A binary file object on `path` once it is known to be a regular file of at most `limit` bytes.

    `inside`: `path` must be in that folder and must not be a symbolic link. Raises `BadInput`
    with one sentence naming the file and what it is instead.
    """
    path = Path(path)
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC
    if inside is not None:
        flags |= os.O_NOFOLLOW
        if not within(path.parent, Path(inside)):
            raise BadInput(f"{path}: lies outside the folder {inside}; a session keeps its files inside it")
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise BadInput(f"{path}: no such {what}") from None
    except OSError as exc:
        if inside is not None and path.is_symlink():
            raise BadInput(
                f"{path}: is a symbolic link; a session folder must hold its own files, not links to others"
            ) from None
        if os.path.isdir(path):
            raise BadInput(f"{path}: is a folder, not a {what}") from None
        raise BadInput(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise BadInput(f"{path}: is {_describe(info.st_mode)}, not a {what}")
        if info.st_size > limit:
            raise BadInput(
                f"{path}: is {info.st_size / MiB:.1f} MiB, more than the {limit / MiB:g} MiB a {what} "
                "may hold; it is not one, or it is damaged"
            )
        # Blocking reads from here on: a regular file never blocks.
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(
    path: Path | str, *, limit: int, what: str = "file", inside: Path | str | None = None
) -> bytes:
    with open_regular(path, limit=limit, what=what, inside=inside) as fh:
        # read(n) allocates n bytes before it reads: ask for the file's size (and one byte to see it
        # grow), not the limit (256 MiB for an event log of a few hundred bytes).
        size = os.fstat(fh.fileno()).st_size
        data = fh.read(min(size, limit) + 1)
        if len(data) <= limit and len(data) > size:  # it grew while we read: read the rest, up to the limit
            data += fh.read(limit + 1 - len(data))
    if len(data) > limit:  # it grew while we read
        raise BadInput(f"{path}: is larger than the {limit / MiB:g} MiB a {what} may hold")
    return data


def read_text(path: Path | str, *, limit: int, what: str = "file", inside: Path | str | None = None) -> str:
    """UTF-8 text (a byte-order mark is dropped), or one sentence saying it is not text."""
    data = read_bytes(path, limit=limit, what=what, inside=inside)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise BadInput(f"{path}: line {line}: not UTF-8 text; is this really a {what}?") from None
    return text.removeprefix("\ufeff")


# --------------------------------------------------------------------------- JSON

# Deeper than any file labtool reads (a manifest is 4 levels deep, results.json 5): a deeper one
# is not ours, and would exhaust the recursion of whoever walks it next (json.dumps, a printer).
MAX_JSON_DEPTH = 64


def json_depth(value: object) -> int:
    """How deeply lists and objects nest in `value` (a scalar is 0), without recursing."""
    deepest = 0
    stack: list[tuple[object, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            item = list(item.values())
        if isinstance(item, list):
            depth += 1
            deepest = max(deepest, depth)
            stack.extend((v, depth) for v in item if isinstance(v, dict | list))
    return deepest


def parse_json(text: str, where: str, *, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """JSON text from someone else's file; `where` ("path" or "path: line 3") starts every message.

    NaN and Infinity are refused (they are not JSON, and no labtool file holds them), and so is
    nesting deeper than `max_depth`, which no labtool file has.
    """

    def refuse_constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON number")

    try:
        value = json.loads(text, parse_constant=refuse_constant)
    except json.JSONDecodeError as exc:
        line = f"line {exc.lineno}: " if ": line " not in where else ""
        raise BadInput(f"{where}: {line}not valid JSON ({exc.msg})") from None
    except RecursionError:
        raise BadInput(
            f"{where}: lists or objects nested too deeply (more than {max_depth} levels)"
        ) from None
    except ValueError as exc:  # refuse_constant, or an integer of thousands of digits
        raise BadInput(f"{where}: not valid JSON ({exc})") from None
    if json_depth(value) > max_depth:
        raise BadInput(f"{where}: lists or objects nested too deeply (more than {max_depth} levels)")
    if _SURROGATE_ESCAPE.search(text) and _has_lone_surrogate(value):
        raise BadInput(
            f"{where}: a string holds half of a UTF-16 surrogate pair (\\ud800-\\udfff alone), which is "
            "not text; it cannot be printed or written"
        )
    return value


_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F][0-9a-fA-F]{2}")
_SURROGATE = re.compile("[\ud800-\udfff]")


def _has_lone_surrogate(value: object) -> bool:
    """A pair of escapes decodes to one character; only a lone half is left as a surrogate."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, str):
            if _SURROGATE.search(item):
                return True
        elif isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return False


def read_json(
    path: Path | str, *, limit: int, what: str = "JSON file", inside: Path | str | None = None
) -> Any:
    """A JSON file read with `read_text`'s guarantees and parsed with `parse_json`'s."""
    return parse_json(read_text(path, limit=limit, what=what, inside=inside), str(path))
