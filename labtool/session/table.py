"""A session's CSV tables (encoders.csv, poses.csv, ...) parsed in bounded memory, every error with its line.

A day's encoders.csv is hundreds of megabytes, so a table is never held whole as text, let alone
as Python strings: the file is read twice through one descriptor (`labtool.files.reading`, so a
FIFO or a link is refused first). The first pass counts the lines, so that every column is
allocated once at its final size; the second parses chunks of a few megabytes straight into
those columns. Peak memory is the columns plus one chunk (bench/session_read.py).

A chunk in the format's plain form (numbers, without quotes, LF or CR LF line ends) is
parsed by numpy alone, in one of two ways. What labtool itself writes (no spaces, no blank
lines) goes to numpy's C reader (`np.loadtxt`), four times faster than the other way, once
the bytes show that whatever it accepts the format accepts too: nothing but the characters
of decimal numbers and pose statuses, no literal nan or inf, every empty cell spelt out as
nan so that a NaN in a column marks an empty cell and nothing else. Otherwise the separators
are found as bytes, each column's fields are gathered into a fixed-width byte array and
converted at once, after a check that the chunk holds nothing but the characters of decimal
numbers, pose statuses and spaces. Anything else -- a quoted field, a blank line of spaces,
an empty cell where none may be, a letter, a conversion that fails -- sends that chunk to the
line-by-line parser, which accepts what the format allows and names the file and line of
anything it does not.
"""

from __future__ import annotations

import csv
import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from labtool.errors import SessionError
from labtool.files.reading import MiB, open_regular

CHUNK = 4 * MiB
BOM = b"\xef\xbb\xbf"
MAX_HEADER = 64 * 1024
# Counts are read as 64-bit integers. A count no robot reaches (beyond 2**53, where floats round) is
# still read: it is an encoder glitch, which the estimation screens out and names as such.
MAX_COUNT = 2**63 - 1
_WIDEST_NUMBER = 40  # characters; a longer field goes to the line-by-line parser


def _lut(chars: bytes) -> np.ndarray:
    table = np.zeros(256, dtype=bool)
    table[np.frombuffer(chars, dtype=np.uint8)] = True
    return table


# Every byte of a chunk the vectorised parser takes: the characters of a decimal number, the
# lower-case letters of a pose status, spaces, the separators. A letter or a '.' in a count, a
# word or a space inside a number, a cell of spaces alone, is then refused by the conversion
# (and left to the line parser); 'nan' and 'inf' by the finiteness check.
_PLAIN = _lut(b"0123456789+-.eE,\n \t" + bytes(range(ord("a"), ord("z") + 1)))
# What numpy's C reader is given: numbers, separators and the lower-case letters of statuses.
_NUMBER_BYTES = b"0123456789+-.eE,\n"
_LOWER = bytes(range(ord("a"), ord("z") + 1))


@dataclass(frozen=True)
class Column:
    """What a column holds: `float`, `int` (a count) or `str` (one of `choices`)."""

    kind: type = float
    required: bool = False
    may_be_empty: bool = False  # an empty cell reads as NaN
    choices: tuple[str, ...] = ()


EXTRA = Column(float, required=False, may_be_empty=True)  # a column the format does not name


@dataclass
class Table:
    """The columns of one CSV file, by header name, and where each row was in the file."""

    path: Path
    columns: dict[str, np.ndarray]
    blank_lines: list[int] = field(default_factory=list)  # line numbers of blank lines, ascending

    def __len__(self) -> int:
        return int(next(iter(self.columns.values())).size) if self.columns else 0

    def line(self, row: int) -> int:
        """The line number (1 is the header) of data row `row`."""
        line = row + 2
        for blank in self.blank_lines:
            if blank > line:
                break
            line += 1
        return line


def read_table(
    path: Path,
    spec: dict[str, Column],
    warnings: list[str],
    *,
    limit: int,
    inside: Path | None,
) -> Table:
    """Parse `path` into columns; raises `SessionError` naming the file and line of the first problem.

    A last line without its line end (a crash mid-write) is left out and `warnings` says so.
    """
    with open_regular(path, limit=limit, what="CSV file", inside=inside) as fh:
        end, lines = _survey(fh, path, limit, warnings)
        fh.seek(0)
        header, body_start = _read_header(fh, path, spec, end)
        kinds = [spec.get(name, EXTRA) for name in header]
        rows = max(lines - 1, 0)
        columns = [_allocate(col, rows) for col in kinds]
        blank: list[int] = []
        filled = 0
        line0 = 2
        pos = body_start
        carry = b""
        while pos < end:
            data = fh.read(min(CHUNK, end - pos))
            if not data:
                raise SessionError(f"{path}: shrank while it was read; read it again once nothing writes it")
            pos += len(data)
            buf = carry + data if carry else data
            cut = buf.rfind(b"\n") + 1
            buf, carry = buf[:cut], buf[cut:]
            if not buf:
                continue
            newlines = buf.count(b"\n")
            parsed = _c_chunk(buf, kinds, newlines)
            if parsed is None:
                parsed = _fast_chunk(buf, kinds)
            if parsed is None:
                parsed = _slow_chunk(buf, kinds, header, path, line0)
            values, blank_rel = parsed
            blank.extend(line0 + int(i) for i in blank_rel)
            n = values[0].size if values else 0
            for column, chunk in zip(columns, values, strict=True):
                column[filled : filled + n] = chunk
            filled += n
            line0 += newlines
    out: dict[str, np.ndarray] = {}
    for name, col, column in zip(header, kinds, columns, strict=True):
        column = column[:filled]
        out[name] = column.astype("<U8") if col.kind is str else column
    return Table(path, out, blank)


# --------------------------------------------------------------------------- the two passes


def _survey(fh: BinaryIO, path: Path, limit: int, warnings: list[str]) -> tuple[int, int]:
    """(offset just after the last line end, number of complete lines); a cut-short last line is noted."""
    lines = 0
    size = 0
    last_newline = -1
    saw_cr = False
    while chunk := fh.read(CHUNK):
        k = chunk.rfind(b"\n")
        if k >= 0:
            last_newline = size + k
            lines += chunk.count(b"\n")
        saw_cr = saw_cr or b"\r" in chunk
        size += len(chunk)
        if size > limit:
            raise SessionError(f"{path}: grew past {limit / MiB:g} MiB while it was read")
    if size == 0:
        raise SessionError(f"{path}: empty; it needs a header line")
    if lines == 0 and saw_cr:
        raise SessionError(
            f"{path}: its lines end in a carriage return alone (CR, an old Mac convention); "
            "save it with LF (or CR LF) line ends"
        )
    if last_newline + 1 < size:
        warnings.append(
            f"{path.name}: ignored its last line (line {lines + 1}), cut short by an interrupted write"
        )
    if lines == 0:
        raise SessionError(f"{path}: empty; it needs a header line")
    return last_newline + 1, lines


def _read_header(fh: BinaryIO, path: Path, spec: dict[str, Column], end: int) -> tuple[list[str], int]:
    raw = fh.read(min(MAX_HEADER, end))
    k = raw.find(b"\n")
    if k < 0:
        raise SessionError(f"{path}: line 1: the header line is longer than {MAX_HEADER // 1024} KiB")
    fh.seek(k + 1)
    line = raw[:k].removeprefix(BOM).removesuffix(b"\r")
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise SessionError(
            f"{path}: line 1: the header is not UTF-8 text; is this really a CSV file?"
        ) from None
    if "\r" in text:
        raise SessionError(f"{path}: line 1: a carriage return inside the line; save it with LF line ends")
    header = [h.strip() for h in next(csv.reader([text]))] if text else [""]
    required = [name for name, col in spec.items() if col.required]
    missing = [c for c in required if c not in header]
    if missing:
        raise SessionError(
            f"{path}: line 1: header lacks column(s) {', '.join(missing)} (expected {','.join(required)})"
            + _separator_hint(text, required)
        )
    if len(set(header)) != len(header):
        raise SessionError(f"{path}: line 1: a column name appears twice in the header")
    return header, k + 1


def _separator_hint(text: str, required: list[str]) -> str:
    """What a spreadsheet's export usually got wrong: the columns are there, split by another character."""
    for sep, name in ((";", "semicolons"), ("\t", "tabs"), ("|", "bars"), (" ", "spaces")):
        cells = [c.strip() for c in text.split(sep)]
        if len(cells) > 1 and all(c in cells for c in required):
            return f"; its columns are separated by {name}: save it comma-separated, with '.' for decimals"
    return ""


def _allocate(col: Column, rows: int) -> np.ndarray:
    if col.kind is int:
        return np.empty(rows, dtype=np.int64)
    if col.kind is str:
        return np.empty(rows, dtype="S8")
    return np.empty(rows, dtype=np.float64)


# --------------------------------------------------------------------------- the vectorised parser


def _c_chunk(buf: bytes, kinds: list[Column], lines: int) -> tuple[list[np.ndarray], np.ndarray] | None:
    """The chunk's `lines` rows read by numpy's C reader, or None when the bytes do not show it safe to."""
    if b" " in buf or b"\t" in buf:  # found at memchr speed: a spaced file costs its chunks nothing here
        return None
    if b"\r" in buf:
        buf = buf.replace(b"\r\n", b"\n")
    # The C reader takes nan, inf and an overflowing 1e999 as floats, and a status with spaces as it
    # stands; the format takes none of them. Beside the characters of numbers only the lower-case
    # letters of statuses may remain, and none that spell nan or inf.
    letters = buf.translate(None, _NUMBER_BYTES)
    if letters.translate(None, _LOWER) or b"nan" in letters or b"inf" in letters:
        return None
    table = _loadtxt(buf, kinds)
    if table is None:  # the likeliest cause, an empty cell: spelt nan, so that a NaN marks one and no more
        spelt = b"nan" + buf if buf.startswith(b",") else buf
        while b",," in spelt:
            spelt = spelt.replace(b",,", b",nan,")
        spelt = spelt.replace(b",\n", b",nan\n").replace(b"\n,", b"\nnan,")
        table = _loadtxt(spelt, kinds) if spelt != buf else None
    if table is None or table.size != lines:  # a blank line, which the C reader skips without a word
        return None
    out = []
    for j, col in enumerate(kinds):
        values = _c_column(table[f"c{j}"], col)
        if values is None:
            return None
        out.append(values)
    return out, np.empty(0, dtype=np.intp)


def _loadtxt(buf: bytes, kinds: list[Column]) -> np.ndarray | None:
    dtype = [(f"c{j}", _C_DTYPES[col.kind]) for j, col in enumerate(kinds)]
    with warnings.catch_warnings():
        # numpy 1.23-1.26 read "2.5" as the integer 2, with a DeprecationWarning; the format refuses it.
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.loadtxt(io.BytesIO(buf), delimiter=",", dtype=dtype, comments=None, ndmin=1)
        except (ValueError, OverflowError, DeprecationWarning):
            return None


_C_DTYPES = {float: np.float64, int: np.int64, str: "S16"}


def _c_column(values: np.ndarray, col: Column) -> np.ndarray | None:
    if col.kind is str:
        ok = np.isin(values, [c.encode() for c in col.choices]).all()  # a longer cell cut to 16 is none
        return values.astype("S8") if ok else None
    if col.kind is int:
        return np.ascontiguousarray(values) if np.abs(values).max(initial=0) <= MAX_COUNT else None
    finite = np.isfinite(values)
    if not finite.all() and not (col.may_be_empty and np.isnan(values[~finite]).all()):
        return None  # an empty cell where none may be, or an overflow to inf
    return np.ascontiguousarray(values)


def _fast_chunk(buf: bytes, kinds: list[Column]) -> tuple[list[np.ndarray], np.ndarray] | None:
    """The chunk's columns and the indices of its blank lines, or None to use the line parser."""
    if b"\r" in buf:
        buf = buf.replace(b"\r\n", b"\n")
        if b"\r" in buf:
            return None
    arr = np.frombuffer(buf, dtype=np.uint8)
    if not _PLAIN[arr].all():
        return None
    ends = np.flatnonzero(arr == 10)
    starts = np.concatenate(([0], ends[:-1] + 1))
    blank = np.flatnonzero(ends == starts)
    if blank.size:
        arr = np.delete(arr, ends[blank])
        ends = np.flatnonzero(arr == 10)
    n, width = ends.size, len(kinds)
    if n == 0:
        return [_allocate(col, 0) for col in kinds], blank
    seps = np.flatnonzero((arr == 44) | (arr == 10))
    if seps.size != n * width:
        return None
    seps = seps.reshape(n, width)
    if not np.array_equal(seps[:, -1], ends):  # some line has too many fields, another too few
        return None
    first = np.empty_like(seps)
    first.flat[0] = 0
    first.flat[1:] = seps.flat[:-1] + 1
    lengths = seps - first
    out = []
    for j, col in enumerate(kinds):
        values = _fast_column(arr, first[:, j], lengths[:, j], col)
        if values is None:
            return None
        out.append(values)
    return out, blank


def _fast_column(arr: np.ndarray, first: np.ndarray, lengths: np.ndarray, col: Column) -> np.ndarray | None:
    n = first.size
    width = int(lengths.max())
    empty = lengths == 0
    if width > _WIDEST_NUMBER or (empty.any() and not col.may_be_empty):
        return None
    if width == 0:
        return np.full(n, np.nan) if col.kind is float else None
    # Each field's bytes in a row of `width`, padded with NUL: a fixed-width byte string per cell.
    offsets = np.arange(width, dtype=np.int32)
    index = first.astype(np.int32)[:, None] + offsets
    np.minimum(index, arr.size - 1, out=index)
    gathered = arr[index]
    gathered *= offsets < lengths[:, None].astype(np.int32)
    cells = gathered.view(f"S{width}").ravel()
    try:
        if col.kind is str:
            if width > 8 or not np.isin(cells, [c.encode() for c in col.choices]).all():
                return None
            return cells.astype("S8")
        if col.kind is int:
            values = cells.astype(np.int64)
            return values if np.abs(values).max(initial=0) <= MAX_COUNT else None
        out = np.full(n, np.nan)
        full = ~empty
        out[full] = cells[full].astype(np.float64)
    except (ValueError, OverflowError):
        return None
    return out if np.isfinite(out[full]).all() else None


# --------------------------------------------------------------------------- the line parser


def _slow_chunk(
    buf: bytes, kinds: list[Column], header: list[str], path: Path, line0: int
) -> tuple[list[np.ndarray], list[int]]:
    """Line by line: what the format allows (spaces, quotes, blank lines) is read, the rest is an error."""
    try:
        text = buf.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = line0 + buf[: exc.start].count(b"\n")
        raise SessionError(f"{path}: line {line}: not UTF-8 text; is this really a CSV file?") from None
    lines = text.split("\n")[:-1]
    if "\r" in text:
        lines = [line.removesuffix("\r") for line in lines]
        for i, line in enumerate(lines):
            if "\r" in line:
                raise SessionError(
                    f"{path}: line {line0 + i}: a carriage return inside the line; save it with LF line ends"
                )
    if '"' in text:
        for i, line in enumerate(lines):  # a quoted cell ends on its line: a row never spans two
            if line.count('"') % 2:
                raise SessionError(f"{path}: line {line0 + i}: a quoted cell is not closed on its line")
        rows = csv.reader(lines)
    else:
        rows = (line.split(",") for line in lines)
    width = len(kinds)
    table = list(rows)
    blank = [i for i, line in enumerate(lines) if not line.strip()]
    if blank:
        gone = set(blank)
        table = [row for i, row in enumerate(table) if i not in gone]
        numbers = [line0 + i for i in range(len(lines)) if i not in gone]
    else:
        numbers = list(range(line0, line0 + len(lines)))
    if any(len(row) != width for row in table):
        k = next(k for k, row in enumerate(table) if len(row) != width)
        raise SessionError(f"{path}: line {numbers[k]}: {len(table[k])} fields where the header has {width}")
    columns = list(zip(*table, strict=True)) if table else [() for _ in kinds]
    spaced = " " in text or "\t" in text
    cells = [[c.strip() for c in column] if spaced else list(column) for column in columns]
    values = [
        _slow_column(path, name, column, numbers, col)
        for name, column, col in zip(header, cells, kinds, strict=True)
    ]
    return values, blank


def _slow_column(path: Path, name: str, cells: list[str], numbers: list[int], col: Column) -> np.ndarray:
    if col.kind is str:
        for lineno, v in zip(numbers, cells, strict=True):
            if v not in col.choices:
                raise SessionError(
                    f"{path}: line {lineno}: {name} {v!r} is not one of {', '.join(col.choices)}"
                )
        return np.array(cells, dtype="S8") if cells else np.empty(0, dtype="S8")
    dtype = np.int64 if col.kind is int else np.float64
    may_be_empty = col.may_be_empty and col.kind is float
    values = [v or "nan" for v in cells] if may_be_empty else cells
    joined = "".join(values)
    if values and "_" not in joined and joined.isascii():  # what Python reads and the format does not
        try:
            out = np.array(values, dtype=dtype)
        except (ValueError, OverflowError):
            pass
        else:
            written = np.array([v != "" for v in cells]) if may_be_empty else np.ones(out.size, dtype=bool)
            if col.kind is int and np.abs(out).max(initial=0) <= MAX_COUNT:
                return out
            if col.kind is float and np.isfinite(out[written]).all():
                return out
    out = np.empty(len(cells), dtype=dtype)  # one by one, to name the line at fault
    for k, (lineno, v) in enumerate(zip(numbers, cells, strict=True)):
        out[k] = np.nan if (v == "" and may_be_empty) else _number(path, lineno, name, v, col.kind)
    return out


def _number(path: Path, lineno: int, name: str, v: str, kind: type) -> float:
    try:
        if "_" in v or not v.isascii():  # Python reads 1_000 and Arabic-Indic digits; the format does not
            raise ValueError(v)
        if kind is int:
            count = int(v)
            if abs(count) > MAX_COUNT:
                raise SessionError(
                    f"{path}: line {lineno}: {name} {v!r} is out of range for an encoder count "
                    "(a 64-bit integer at most)"
                )
            return count
        value = float(v)
    except ValueError:
        what = "an integer count" if kind is int else "a number"
        raise SessionError(f"{path}: line {lineno}: {name} {v!r} is not {what}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise SessionError(f"{path}: line {lineno}: {name} is {v!r}, not a finite number")
    return value
