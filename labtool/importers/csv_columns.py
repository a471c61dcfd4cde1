"""Columns of numbers out of any delimited text file: comma, tab, semicolon or space separated.

Labs log wheels and poses in text files of every shape: a CSV with a header, headerless rows of
a public dataset, a microcontroller's log whose lines begin with a record tag (`M 204 20795 ...`
for the motors, `P 378 1850 1897` for a pose). The user names the columns (`csv_columns.ColumnSpec`,
parsed from `FILE[@TAG]:COL,COL,...`) and this module reads just those, as float64 with NaN for
an empty cell, and the line each row came from, so that a later complaint can name it.

Speed: a one-hour 120 Hz motion-capture export is 432 000 rows. The file is read in blocks of
whole lines; a block whose lines all hold the same number of cells is parsed by numpy in one call
(empty cells filled with `nan`, delimiters turned into spaces, `np.fromstring`), and only a block
that does not parse so -- quoted cells, text in some column, ragged lines -- goes line by line
through Python, which then names the line and cell at fault. Memory stays near the size of the
columns asked for: one block of text at a time (docs/benchmarks.md, "CSV import").
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labtool.errors import BadInput
from labtool.files.reading import open_regular
from labtool.files.text import printable

MAX_FILE = 16 << 30  # bytes: a text log larger than this is not one
BLOCK = 4 << 20  # bytes of text parsed at once
HEAD = 1 << 16  # bytes looked at to find the header and the delimiter
DELIMITERS = {"\t": "tab", ";": "semicolon", ",": "comma", " ": "space"}
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^[+-]?(nan|inf|infinity)$", re.IGNORECASE)


def is_number(cell: str) -> bool:
    return bool(_NUMBER.match(cell.strip()))


# --------------------------------------------------------------------------- FILE[@TAG]:COLUMNS


@dataclass(frozen=True)
class ColumnSpec:
    """Where one stream's numbers are: a file, the record tag of its lines, and a column per role.

    A role holds one column, or several joined by `+` (several wheels per side: their mean).
    A column is a header name or a 0-based index; with a tag, column 0 is the tag itself.
    """

    option: str  # the option it came from, for messages: "--wheels"
    text: str  # as the user wrote it
    path: Path
    tag: str | None
    roles: tuple[tuple[str, ...], ...]  # () when the file names its own columns (a Motive export)


def parse_spec(
    text: str, option: str, roles: Sequence[str], several: Sequence[str] = (), optional: int = 0
) -> ColumnSpec:
    """`FILE[@TAG]:A,B,C` for the named roles; roles in `several` may be `a+b`; the last `optional`
    roles may be left out (a pose log without a heading column: TIME,X,Y), and the spec's roles are
    then those given."""
    needed = len(roles) - optional
    shown = ",".join(roles[:needed]) + "".join(f"[,{r}]" for r in roles[needed:])
    usage = f"{option} FILE[@TAG]:{shown}"
    file_part, sep, cols = text.rpartition(":")
    if not sep or not file_part or "/" in cols:  # no column list at all
        file_part, cols = text, ""
    path, tag = Path(file_part), None
    if "@" in path.name and not path.exists():
        name, _, tag = path.name.rpartition("@")
        path = path.with_name(name)
        if not tag or not name or any(c in tag for c in " \t,;"):
            raise BadInput(f"{option} {text}: the record tag after @ must be one word, e.g. {usage}")
    if not cols:
        return ColumnSpec(option, text, path, tag, ())
    cells = [c.strip() for c in cols.split(",")]
    if not needed <= len(cells) <= len(roles) or not all(cells):
        count = f"{len(roles)}" if not optional else f"{needed} to {len(roles)}"
        raise BadInput(
            f"{option} {text}: give {count} columns ({shown}), by header name or 0-based index, e.g. {usage}"
        )
    parsed = []
    for role, cell in zip(roles[: len(cells)], cells, strict=True):
        parts = tuple(p.strip() for p in cell.split("+"))
        if len(parts) > 1 and role not in several:
            raise BadInput(
                f"{option} {text}: {role} is one column; only {'/'.join(several)} may join wheels with +"
            )
        if not all(parts):
            raise BadInput(f"{option} {text}: an empty column name in {cell!r}; write a+b for two wheels")
        parsed.append(parts)
    return ColumnSpec(option, text, path, tag, tuple(parsed))


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Columns:
    """The numbers of the asked columns, one row per data line, and where they came from."""

    values: np.ndarray  # (rows, columns) float64; NaN where a cell was empty
    lines: np.ndarray  # (rows,) 1-based line numbers in the file
    header: tuple[str, ...] | None
    delimiter: str  # "comma", "tab", "semicolon" or "space"
    names: tuple[str, ...]  # each asked column as the file calls it: its header name or "column N"

    def __len__(self) -> int:
        return int(self.lines.size)


@dataclass
class _Layout:
    delimiter: str
    header: tuple[str, ...] | None
    width: int  # cells of the first data line, the tag included
    data_offset: int  # byte offset where the data lines begin
    data_line: int  # 1-based number of the line at data_offset


def _cells(line: str, delimiter: str) -> list[str]:
    if delimiter == " ":
        return line.split()
    if delimiter == "," and '"' in line:
        return next(csv.reader([line]))
    return line.split(delimiter)


def _delimiter(line: str) -> str:
    for d in ("\t", ";", ","):
        if d in line:
            return d
    return " "


def _is_skipped(line: str) -> bool:
    s = line.strip()
    return not s or s.startswith("#")


def _has_tag(line: str, tag: str) -> bool:
    return line.startswith(tag) and line[len(tag) : len(tag) + 1] in (" ", "\t", ",", ";")


def _layout(path: Path, head: bytes, tag: str | None, start_line: int | None) -> _Layout:
    """Delimiter, header and where the data begin, from the first lines of the file."""
    text = head.decode("utf-8", errors="replace")
    complete = text if len(head) < HEAD else text[: text.rfind("\n") + 1]
    lines = complete.splitlines(keepends=True)
    offset, comment = 0, None
    bom = 3 if head.startswith(b"\xef\xbb\xbf") else 0
    for number, raw in enumerate(lines, start=1):
        line = raw.rstrip("\r\n").removeprefix("\ufeff")
        here, offset = offset, offset + len(raw.encode("utf-8"))
        if start_line is not None:
            if number <= start_line or _is_skipped(line):
                continue
        elif _is_skipped(line):
            if line.strip().startswith("#"):
                comment = line.strip().lstrip("#").strip()
            continue
        if tag is not None and not _has_tag(line, tag):
            continue
        delimiter = _delimiter(line)
        cells = _cells(line, delimiter)
        body = cells[1:] if tag is not None else cells
        if start_line is None and not any(is_number(c) for c in body):
            header = tuple(c.strip() for c in cells)
            return _Layout(delimiter, header, len(cells), offset, number + 1)
        header_from_comment = None
        if comment is not None and start_line is None:  # `# time x y theta` above the rows (TUM style)
            named = _cells(comment, delimiter)
            if len(named) != len(cells):
                named = comment.split()
            if len(named) == len(cells) and not any(is_number(c) for c in named):
                header_from_comment = tuple(c.strip() for c in named)
        return _Layout(delimiter, header_from_comment, len(cells), here + (bom if here == 0 else 0), number)
    what = f"no line with the record tag {tag!r}" if tag is not None else "no data lines"
    raise BadInput(f"{path}: {what} (the file is empty, or all comments); check the file and its tag")


def resolve(spec_cols: Sequence[str], layout: _Layout, path: Path, option: str) -> list[int]:
    """Column indices of header names or 0-based indices, with a sentence for each that is not there."""
    out = []
    header = layout.header
    for col in spec_cols:
        if col.isdigit():
            index = int(col)
            if index >= layout.width:
                raise BadInput(
                    f"{option}: {path} has {layout.width} columns (0 to {layout.width - 1}) at line "
                    f"{layout.data_line}; there is no column {index}"
                )
            out.append(index)
            continue
        if header is None:
            raise BadInput(
                f"{option}: {path} has no header line (its first line is numbers), so there is no "
                f"column named {printable(col)!r}; give the columns by 0-based index"
            )
        exact = [i for i, h in enumerate(header) if h == col]
        loose = [i for i, h in enumerate(header) if h.strip().lower() == col.strip().lower()]
        found = exact or loose
        if not found:
            names = ", ".join(printable(h) for h in header if h) or "none"
            raise BadInput(f"{option}: {path} has no column {printable(col)!r} (its header names: {names})")
        out.append(found[0])
    return out


def read_columns(
    path: Path,
    columns: Sequence[str],
    *,
    option: str,
    tag: str | None = None,
    start_line: int | None = None,
) -> Columns:
    """The asked columns of `path` (names or indices) as numbers.

    `start_line`: the data follow that line (a format whose header labtool reads itself); no header.
    """
    with open_regular(path, limit=MAX_FILE, what="text file") as fh:
        head = fh.read(HEAD)
        layout = _layout(path, head, tag, start_line)
        indices = resolve(columns, layout, path, option)
        names = tuple(
            layout.header[i] if layout.header and layout.header[i] else f"column {i}" for i in indices
        )
        fh.seek(layout.data_offset)
        reader = _BlockReader(path, layout, indices, tag, names)
        carry = b""
        line = layout.data_line
        while True:
            chunk = fh.read(BLOCK)
            data = carry + chunk
            if not chunk:
                if data:
                    reader.block(data, line)
                break
            cut = data.rfind(b"\n") + 1
            if cut == 0:
                carry = data
                continue
            block, carry = data[:cut], data[cut:]
            reader.block(block, line)
            line += block.count(b"\n")
    values = np.concatenate(reader.values) if reader.values else np.zeros((0, len(indices)))
    lines = np.concatenate(reader.lines) if reader.lines else np.zeros(0, dtype=np.int64)
    if values.shape[0] == 0:
        raise BadInput(f"{option}: {path} has no data rows{_tagged(tag)}; check the file")
    return Columns(values, lines, layout.header, DELIMITERS[layout.delimiter], names)


def _tagged(tag: str | None) -> str:
    return f" with the tag {tag!r}" if tag is not None else ""


class _BlockReader:
    """Blocks of whole lines into the asked columns: numpy where the block is regular, Python where not."""

    def __init__(
        self, path: Path, layout: _Layout, indices: list[int], tag: str | None, names: tuple[str, ...]
    ):
        self.path, self.layout, self.indices, self.tag, self.names = path, layout, indices, tag, names
        self.values: list[np.ndarray] = []
        self.lines: list[np.ndarray] = []
        d = layout.delimiter.encode()
        self.d = d
        self.tag_b = tag.encode() if tag is not None else None
        # Cells of the parsed text per line: the tag is cut off before numpy sees a line.
        self.width = layout.width - (1 if tag is not None else 0)
        self.shift = 1 if tag is not None else 0

    def block(self, data: bytes, first_line: int) -> None:
        if b"\r" in data:
            data = data.replace(b"\r", b"")
        if self.tag_b is None and not _needs_filter(data):
            if not data.endswith(b"\n"):
                data += b"\n"
            numbers = np.arange(first_line, first_line + data.count(b"\n"), dtype=np.int64)
            body = data
        else:
            lines = data.split(b"\n")
            if lines and lines[-1] == b"":
                lines.pop()
            keep = [i for i, ln in enumerate(lines) if self._wanted(ln)]
            if not keep:
                return
            cut = len(self.tag_b) + 1 if self.tag_b is not None else 0
            body = b"\n".join(lines[i][cut:] for i in keep) + b"\n"
            numbers = np.asarray(keep, dtype=np.int64) + first_line
        fast = self._numpy(body, numbers.size)
        if fast is None:
            fast = self._python(body, numbers)
        self.values.append(fast)
        self.lines.append(numbers)

    def _wanted(self, line: bytes) -> bool:
        s = line.strip()
        if not s or s.startswith(b"#"):
            return False
        if self.tag_b is None:
            return True
        t = self.tag_b
        return line.startswith(t) and line[len(t) : len(t) + 1] in (b" ", b"\t", b",", b";")

    def _numpy(self, body: bytes, rows: int) -> np.ndarray | None:
        """The block in one numpy call, or None when its lines are not all `width` numbers."""
        d = self.d
        cols = [i - self.shift for i in self.indices]
        width = self.width
        if d != b" ":
            buf = np.frombuffer(body, dtype=np.uint8)
            ends = np.flatnonzero(buf == 10)
            if ends.size != rows:
                return None
            marks = np.flatnonzero(buf == d[0])
            per_line = np.diff(np.searchsorted(marks, ends), prepend=0)
            if np.any(per_line != width - 1):
                return None
            last = max(cols)
            if last < width - 1:
                # Only the cells up to the last one asked for are parsed: a motion-capture export's
                # markers and other bodies would otherwise cost more than the robot's columns.
                cuts = marks.reshape(rows, width - 1)[:, last]
                begins = np.concatenate(([0], ends[:-1] + 1))
                inside = np.zeros(buf.size + 1, dtype=np.int32)
                inside[begins] += 1
                inside[cuts] -= 1
                keep = np.cumsum(inside[:-1]) > 0
                keep[ends] = True
                body, width = buf[keep].tobytes(), last + 1
            filled = body
            for _ in range(2):  # ",,," needs two passes of the non-overlapping replace
                filled = filled.replace(d + d, d + b"nan" + d)
            filled = filled.replace(b"\n" + d, b"\nnan" + d).replace(d + b"\n", d + b"nan\n")
            if filled.startswith(d):
                filled = b"nan" + filled
            filled = filled.translate(_TO_SPACE[d])
        else:
            filled = body.replace(b"\t", b" ")
            buf = np.frombuffer(filled, dtype=np.uint8)
            gap = (buf == 32) | (buf == 10)
            starts = np.flatnonzero(~gap & np.concatenate(([True], gap[:-1])))
            ends = np.flatnonzero(buf == 10)
            if ends.size != rows:
                return None
            per_line = np.bincount(np.searchsorted(ends, starts), minlength=rows)
            if per_line.size != rows or np.any(per_line != width):
                return None
        try:
            flat = np.fromstring(filled, sep=" ")  # type: ignore[call-overload]
        except ValueError:
            return None
        if flat.size != rows * width:
            return None
        return flat.reshape(rows, width)[:, cols].copy()

    def _python(self, body: bytes, numbers: np.ndarray) -> np.ndarray:
        """Line by line: cells by the delimiter (quotes allowed); a cell not a number: BadInput."""
        text = body.decode("utf-8", errors="replace")
        delimiter = self.layout.delimiter
        out = np.empty((numbers.size, len(self.indices)))
        rows = text.split("\n")
        for r, line in enumerate(rows[: numbers.size]):
            cells = _cells(line, delimiter)
            for k, index in enumerate(self.indices):
                j = index - self.shift
                if j >= len(cells):
                    raise BadInput(
                        f"{self.path}: line {numbers[r]} has {len(cells) + self.shift} cells, so no "
                        f"column {index} ({printable(self.names[k])}); every line needs the columns asked for"
                    )
                cell = cells[j].strip()
                if not cell:
                    out[r, k] = math.nan
                    continue
                try:
                    out[r, k] = float(cell)
                except ValueError:
                    hint = "; labtool reads '.' as the decimal point" if "," in cell else ""
                    raise BadInput(
                        f"{self.path}: line {numbers[r]}, column {index} ({printable(self.names[k])}): "
                        f"{printable(cell[:40])!r} is not a number{hint}"
                    ) from None
        return out


_TO_SPACE = {d: bytes.maketrans(d, b" ") for d in (b",", b";", b"\t")}


def _needs_filter(data: bytes) -> bool:
    """Whether a block holds blank or comment lines, which numpy must not see."""
    return data.startswith((b"\n", b"#")) or b"\n\n" in data or b"\n#" in data
