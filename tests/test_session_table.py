"""The CSV table parser: the vectorised and the line-by-line paths agree, and line numbers cross chunks."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from labtool.errors import SessionError
from labtool.session import table
from labtool.session.table import Column, read_table

SPEC = {
    "t": Column(float, required=True),
    "left": Column(int, required=True),
    "x": Column(float, required=True, may_be_empty=True),
    "status": Column(str, required=True, choices=("ok", "missing", "rejected")),
}


def _rows(n: int) -> list[str]:
    rng = np.random.default_rng(1)
    rows = []
    for k in range(n):
        status = ("ok", "missing", "rejected")[k % 3]
        x = "" if status != "ok" else f"{rng.normal():.7f}"
        rows.append(f"{k * 0.05:.6f},{int(rng.integers(-(2**40), 2**40))},{x},{status},{rng.uniform():.3e}")
    return rows


def _read(path: Path, **kw) -> table.Table:
    return read_table(path, SPEC, [], limit=1 << 30, inside=None, **kw)


@pytest.mark.parametrize("chunk", [64, 1000, 1 << 22])
def test_the_vectorised_and_the_line_parser_read_the_same_columns(tmp_path, monkeypatch, chunk):
    monkeypatch.setattr(table, "CHUNK", chunk)
    rows = _rows(500)
    (tmp_path / "plain.csv").write_text("t,left,x,status,extra\n" + "\n".join(rows) + "\n")
    # The same data in the forms only the line parser reads: quotes, blank lines of spaces.
    messy = [
        f'"{r.split(",")[0]}",{",".join(r.split(",")[1:])}' if k % 7 == 0 else r for k, r in enumerate(rows)
    ]
    messy.insert(250, "   ")
    (tmp_path / "messy.csv").write_text("\ufefft,left,x,status,extra\r\n" + "\r\n".join(messy) + "\r\n")
    plain, other = _read(tmp_path / "plain.csv"), _read(tmp_path / "messy.csv")
    assert list(plain.columns) == ["t", "left", "x", "status", "extra"]
    for name, values in plain.columns.items():
        assert values.dtype == other.columns[name].dtype
        assert np.array_equal(values, other.columns[name], equal_nan=values.dtype.kind == "f"), name
    assert plain.columns["left"].dtype == np.int64 and plain.columns["status"][:3].tolist() == [
        "ok",
        "missing",
        "rejected",
    ]
    assert other.blank_lines == [252] and other.line(250) == 253  # rows after the blank line shift by one


@pytest.mark.parametrize("chunk", [64, 1 << 22])
@pytest.mark.parametrize(
    ("cell", "message"),
    [
        ("10.5", "left '10.5' is not an integer count"),
        ("1e3", "left '1e3' is not an integer count"),
        ("1_000", "left '1_000' is not an integer count"),
        ("\u0661\u0662", "left '\u0661\u0662' is not an integer count"),
        ("", "left '' is not an integer count"),
    ],
)
def test_an_error_names_its_line_wherever_the_chunks_fall(tmp_path, monkeypatch, chunk, cell, message):
    monkeypatch.setattr(table, "CHUNK", chunk)
    rows = _rows(300)
    cells = rows[200].split(",")
    cells[1] = cell
    rows[200] = ",".join(cells)
    (tmp_path / "bad.csv").write_text(
        "t,left,x,status\n" + "\n".join(r.rsplit(",", 1)[0] for r in rows) + "\n"
    )
    with pytest.raises(SessionError, match=re.escape(f"bad.csv: line 202: {message}")):
        _read(tmp_path / "bad.csv")


def test_a_cut_short_last_line_is_left_out_with_a_warning(tmp_path):
    (tmp_path / "a.csv").write_text("t,left,x,status\n0.1,1,0.5,ok\n0.2,2,0.")
    warnings: list[str] = []
    t = read_table(tmp_path / "a.csv", SPEC, warnings, limit=1 << 20, inside=None)
    assert len(t) == 1 and warnings == [
        "a.csv: ignored its last line (line 3), cut short by an interrupted write"
    ]


@pytest.mark.parametrize(
    ("cell", "column", "message"),
    [
        # What numpy's C reader accepts and the format does not: each is refused, with its line.
        ("nan", 2, "x is 'nan', not a finite number"),
        ("inf", 0, "t is 'inf', not a finite number"),
        ("1e999", 2, "x is '1e999', not a finite number"),
        ("", 0, "t '' is not a number"),
        ("2.5", 1, "left '2.5' is not an integer count"),
        ("okay", 3, "status 'okay' is not one of ok, missing, rejected"),
        ("missingmissingmissing", 3, "status 'missingmissingmissing' is not one of"),
    ],
)
def test_what_the_c_reader_would_take_and_the_format_does_not_is_named(tmp_path, cell, column, message):
    rows = _rows(300)
    cells = rows[100].split(",")
    cells[column] = cell
    rows[100] = ",".join(cells)
    (tmp_path / "bad.csv").write_text("t,left,x,status,extra\n" + "\n".join(rows) + "\n")
    with pytest.raises(SessionError, match=re.escape(f"bad.csv: line 102: {message}")):
        _read(tmp_path / "bad.csv")


def test_a_blank_line_in_a_plain_file_keeps_the_line_numbers(tmp_path):
    rows = _rows(300)
    rows.insert(150, "")
    (tmp_path / "blank.csv").write_text("t,left,x,status,extra\n" + "\n".join(rows) + "\n")
    read = _read(tmp_path / "blank.csv")
    assert len(read) == 300 and read.blank_lines == [152] and read.line(150) == 153
    assert read.columns["t"][150] == pytest.approx(150 * 0.05)


SEPARATORS = [(";", "semicolons"), ("\t", "tabs"), ("|", "bars"), (" ", "spaces")]


@pytest.mark.parametrize(("sep", "name"), SEPARATORS)
def test_a_spreadsheets_other_separator_is_named(tmp_path, sep, name):
    path = tmp_path / "poses.csv"
    rows = [["t", "left", "x", "status"], ["0,5", "3", "0,1", "ok"]]  # a decimal comma, as such files have
    path.write_text("".join(sep.join(r) + "\n" for r in rows))
    with pytest.raises(SessionError) as err:
        _read(path)
    assert str(err.value) == (
        f"{path}: line 1: header lacks column(s) t, left, x, status (expected t,left,x,status); its columns "
        f"are separated by {name}: save it comma-separated, with '.' for decimals"
    )


def test_a_header_that_only_lacks_a_column_gets_no_separator_hint(tmp_path):
    path = tmp_path / "poses.csv"
    path.write_text("t;left;status\n0;3;ok\n")
    with pytest.raises(SessionError, match=r"header lacks column\(s\) t, left, x, status") as err:
        _read(path)
    assert "separated by" not in str(err.value)
