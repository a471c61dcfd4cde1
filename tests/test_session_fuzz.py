"""Fuzz: a valid session damaged in every way a folder from someone else can be, and every command run on it.

Each kind of damage (truncation, NaN and inf, cells that are not numbers, missing and extra
columns, repeated and backward times, empty files, huge numbers, a BOM, CR and CR LF line ends,
JSON of the wrong type, deep nesting, unicode and control characters, links inside and out of
the folder, FIFOs, devices, folders where files belong) is a hypothesis strategy over which
file, which line, which value. On each damaged copy `info`, `replay` and `sessions` run (and
must leave the folder as it was), then `estimate --json` and `export` in every format. Every
command must end with exit 0, 2 or 5, without a traceback, within its watchdog, printing
nothing a terminal would act on and writing nothing outside the session folder; an estimate
that exits 0 must lie within its reported uncertainty of the truth, or carry a warning.

The examples are derandomised (the same ones on every run): 18 per kind, 162 damaged folders in
all (the issue asked for at least 160), about 0.2 s each; raise FUZZ_EXAMPLES to search longer.
The report draws its figures for the first example of each kind only (FIGURES_PER_KIND):
matplotlib takes half a second a report, and the rest of the report (its data, its HTML) is
still made for every example.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from untrusted import EXPORT_FORMATS, make_base, run_cli, snapshot

from labtool.kinematics.params import PARAM_NAMES

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "18"))
CSV_FILES = ("encoders.csv", "poses.csv", "commands.csv")
JSON_FILES = ("session.json", "camera.json", "results.json")
ALL_FILES = (*CSV_FILES, *JSON_FILES, "events.jsonl")
SIGMAS = 5.0  # "within its uncertainty": the estimate's own std, with room for a damaged sample
FIGURES_PER_KIND = 1  # examples of each kind whose report draws its figures (matplotlib) for real


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return make_base(tmp_path_factory.mktemp("fuzz-base") / "base")


# --------------------------------------------------------------------------- the damage


class Damage:
    """What was done to the folder (shown by hypothesis when a case fails) and the doing of it."""

    def __init__(self, what: str, apply: Callable[[Path, Path], None]) -> None:
        self.what, self.apply = what, apply

    def __call__(self, folder: Path, outside: Path) -> None:  # (session folder, a folder outside it)
        self.apply(folder, outside)

    def __repr__(self) -> str:
        return self.what


ODD_CELLS = (
    "nan",
    "NaN",
    "inf",
    "-inf",
    "Infinity",
    "1e999",
    "-1e999",
    "",
    " ",
    "abc",
    "1,5",
    '"7"',
    '"a,b"',
    "0x10",
    "1_000",
    "\u0661\u0662",
    "\x00",
    "1e",
    "--1",
    "+.5",
    "5.",
    "1e308",
    "-1e308",
    "9e18",
    "1" + "0" * 30,
    "1e-320",
    "-0",
    "12 ",
    " 12",
    "\x1b[31m",
    "é",
    "\ufeff1",
    "1\r",
    "true",
)
ODD_JSON = (
    None,
    True,
    False,
    0,
    -1,
    1.5,
    1e308,
    10**30,
    "",
    "0.008",
    "x\n\x1b]0;owned\x07",
    "\u202egnp.exe",
    [],
    [1],
    {},
    {"a": 1},
    [[[[]]]],
    "\ud800",
)


def _describe(names: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in names.items() if k not in ("draw", "damage"))


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().split(b"\n")


def _write_lines(path: Path, lines: list[bytes]) -> None:
    path.write_bytes(b"\n".join(lines))


@st.composite
def truncation(draw) -> Damage:
    name = draw(st.sampled_from(ALL_FILES))
    fraction = draw(st.floats(0.0, 1.0))

    def damage(folder: Path, outside: Path) -> None:
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[: int(len(data) * fraction)])

    return Damage(_describe(locals()), damage)


@st.composite
def odd_cell(draw) -> Damage:
    """One cell of a CSV file replaced: NaN, inf, text, empty, huge, a control character ..."""
    name = draw(st.sampled_from(CSV_FILES))
    row = draw(st.integers(0, 400))
    column = draw(st.integers(0, 8))
    cell = draw(st.sampled_from(ODD_CELLS))

    def damage(folder: Path, outside: Path) -> None:
        lines = _lines(folder / name)
        i = min(row, len(lines) - 2)
        cells = lines[i].split(b",")
        cells[column % len(cells)] = cell.encode("utf-8", "surrogatepass")
        lines[i] = b",".join(cells)
        _write_lines(folder / name, lines)

    return Damage(_describe(locals()), damage)


@st.composite
def columns(draw) -> Damage:
    """A column dropped, renamed, duplicated or added (numbers, text or nothing in it)."""
    name = draw(st.sampled_from(CSV_FILES))
    column = draw(st.integers(0, 8))
    how = draw(st.sampled_from(("drop", "rename", "duplicate", "add-number", "add-text", "add-empty")))

    def damage(folder: Path, outside: Path) -> None:
        lines = _lines(folder / name)
        out = []
        for k, line in enumerate(lines):
            if not line:
                out.append(line)
                continue
            cells = line.split(b",")
            j = column % len(cells)
            if how == "drop":
                del cells[j]
            elif how == "rename" and k == 0:
                cells[j] = b"x" + cells[j]
            elif how == "duplicate":
                cells.append(cells[j])
            elif how.startswith("add"):
                value = {"add-number": b"1.5", "add-text": b"abc", "add-empty": b""}[how]
                cells.append(b"extra" if k == 0 else value)
            out.append(b",".join(cells))
        _write_lines(folder / name, out)

    return Damage(_describe(locals()), damage)


@st.composite
def times(draw) -> Damage:
    """Times repeated (up to every pose at one time), sent backwards, or rows duplicated and swapped."""
    name = draw(st.sampled_from(("encoders.csv", "poses.csv", "commands.csv")))
    start = draw(st.integers(1, 500))
    length = draw(st.integers(1, 700))
    how = draw(
        st.sampled_from(("repeat", "every-other", "every-other", "backward", "duplicate", "swap", "constant"))
    )

    def damage(folder: Path, outside: Path) -> None:
        lines = _lines(folder / name)
        body = [k for k in range(1, len(lines)) if lines[k]]
        chosen = [k for k in body if start <= k < start + length]
        if not chosen:
            return
        first_t = lines[chosen[0]].split(b",")[0]
        for n, k in enumerate(chosen):
            cells = lines[k].split(b",")
            if how == "repeat" or how == "constant" or (how == "every-other" and n % 2):
                cells[0] = first_t if how != "every-other" else lines[k - 1].split(b",")[0]
            elif how == "backward" and n == len(chosen) - 1:
                cells[0] = b"%.6f" % (float(first_t) - 1.0)
            lines[k] = b",".join(cells)
        if how == "duplicate":
            lines[start:start] = lines[start : start + 3]
        if how == "swap" and len(chosen) > 1:
            a, b = chosen[0], chosen[-1]
            lines[a], lines[b] = lines[b], lines[a]
        _write_lines(folder / name, lines)

    return Damage(_describe(locals()), damage)


@st.composite
def empty(draw) -> Damage:
    name = draw(st.sampled_from(ALL_FILES))
    what = draw(st.sampled_from((b"", b"\n", b"\n\n\n", b"t,left,right\n", b"{}", b"[]", b"null", b" ")))
    remove = draw(st.booleans()) and what == b""

    def damage(folder: Path, outside: Path) -> None:
        if remove:
            (folder / name).unlink()
        else:
            (folder / name).write_bytes(what)

    return Damage(_describe(locals()), damage)


@st.composite
def encoding(draw) -> Damage:
    """A BOM (at the start or inside), CR-only, CR LF or mixed line ends, Latin-1, blank lines."""
    name = draw(st.sampled_from(ALL_FILES))
    how = draw(st.sampled_from(("bom", "bom-inside", "cr", "crlf", "mixed", "latin1", "blank-lines", "nul")))
    where = draw(st.integers(0, 300))

    def damage(folder: Path, outside: Path) -> None:
        path = folder / name
        data = path.read_bytes()
        if how == "bom":
            data = b"\xef\xbb\xbf" + data
        elif how == "bom-inside":
            k = data.find(b"\n", min(where * 10, len(data) - 1)) + 1
            data = data[:k] + b"\xef\xbb\xbf" + data[k:]
        elif how == "cr":
            data = data.replace(b"\n", b"\r")
        elif how == "crlf":
            data = data.replace(b"\n", b"\r\n")
        elif how == "mixed":
            half = len(data) // 2
            data = data[:half] + data[half:].replace(b"\n", b"\r\n")
        elif how == "latin1":
            data = data[: where * 5] + b"\xe9\xff" + data[where * 5 :]
        elif how == "blank-lines":
            data = data.replace(b"\n", b"\n\n", 3)
        elif how == "nul":
            data = data[: where * 5] + b"\x00" + data[where * 5 :]
        path.write_bytes(data)

    return Damage(_describe(locals()), damage)


def _json_paths(value: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _json_paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value[:4]):
            out += _json_paths(v, (*prefix, i))
    return out


@st.composite
def json_value(draw) -> Damage:
    """A value anywhere in session.json, results.json, camera.json or an event replaced by another type,
    a huge number, a string with control characters, or a list or object nested too deeply."""
    name = draw(st.sampled_from((*JSON_FILES, "session.json", "session.json", "events.jsonl")))
    pick = draw(st.integers(0, 10**6))
    deep = draw(st.sampled_from((None, None, None, 60, 70, 5000)))
    value = draw(st.sampled_from(ODD_JSON))
    drop = draw(st.integers(0, 9)) == 0

    def damage(folder: Path, outside: Path) -> None:
        path = folder / name
        lines = path.read_text().split("\n") if name.endswith(".jsonl") else [path.read_text()]
        k = pick % max(1, len([line for line in lines if line.strip()]))
        doc = json.loads(lines[k])
        paths = _json_paths(doc)
        target = paths[pick % len(paths)]
        new: object = value
        if deep:
            new = 1
            for _ in range(deep):
                new = [new]
        if not target:
            text = json.dumps(new) if deep is None or deep < 900 else "[" * deep + "]" * deep
            lines[k] = text
        else:
            parent = doc
            for key in target[:-1]:
                parent = parent[key]
            if drop and isinstance(parent, dict):
                del parent[target[-1]]
            else:
                parent[target[-1]] = new
            try:
                lines[k] = json.dumps(doc)
            except RecursionError:
                lines[k] = "[" * 5000 + "]" * 5000
        path.write_text("\n".join(lines) if name.endswith(".jsonl") else lines[0])

    return Damage(_describe(locals()), damage)


@st.composite
def unicode_text(draw) -> Damage:
    """Terminal escapes, bidirectional overrides, newlines, emoji in the strings a command prints."""
    text = draw(
        st.text(
            st.characters(codec="utf-8", categories=["Cc", "Cf", "Lo", "So", "Zs", "Ll"]),
            min_size=1,
            max_size=12,
        )
    )
    where = draw(st.sampled_from(("reason", "phase", "kind", "id", "header", "event", "operator")))

    def damage(folder: Path, outside: Path) -> None:
        m = json.loads((folder / "session.json").read_text())
        if where == "reason":
            m["reason"] = "\x1b[2J\x1b]0;" + text
            m["status"] = "aborted"
        elif where == "phase":
            m["phases"][0]["name"] = text
        elif where == "kind":
            m["phases"][0]["path"]["kind"] = "\x1b[31m" + text
        elif where == "id":
            m["id"] = "abc" + text
        elif where == "operator":
            m["operator"] = text
        elif where == "header":
            lines = _lines(folder / "poses.csv")
            lines[0] += b"," + text.encode()
            _write_lines(
                folder / "poses.csv", [lines[0]] + [line + b",1" if line else line for line in lines[1:]]
            )
        elif where == "event":
            with open(folder / "events.jsonl", "a") as fh:
                fh.write(json.dumps({"t": 1.0, "kind": text, "message": "\x1b[5m" + text}) + "\n")
        (folder / "session.json").write_text(json.dumps(m))

    return Damage(_describe(locals()), damage)


@st.composite
def file_kind(draw) -> Damage:
    """A file replaced by a link (inside, outside, dangling, to itself, to a device), a FIFO or a folder;
    or a link planted where a command writes (results.json, the exports, their temporary names)."""
    name = draw(st.sampled_from((*ALL_FILES, "report.html", "export", "odometry.ros.yaml", "results.mat")))
    how = draw(
        st.sampled_from(
            (
                "link-inside",
                "link-outside-file",
                "link-outside-dir",
                "dangling",
                "loop",
                "fifo",
                "folder",
                "/dev/zero",
                "/dev/urandom",
                "/dev/null",
                "link-parent",
            )
        )
    )

    def damage(folder: Path, outside: Path) -> None:
        path = folder / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif os.path.lexists(path):
            path.unlink()
        if how == "link-inside":
            path.symlink_to("encoders.csv" if name != "encoders.csv" else "poses.csv")
        elif how == "link-outside-file":
            path.symlink_to(outside / "victim.txt")
        elif how in ("link-outside-dir", "link-parent"):
            path.symlink_to(outside if how == "link-outside-dir" else "..")
        elif how == "dangling":
            path.symlink_to(outside / "nothing-here")
        elif how == "loop":
            path.symlink_to(name)
        elif how == "fifo":
            os.mkfifo(path)
        elif how == "folder":
            path.mkdir()
        else:
            path.symlink_to(how)

    return Damage(_describe(locals()), damage)


KINDS = {
    "truncation": truncation(),
    "odd cell": odd_cell(),
    "columns": columns(),
    "times": times(),
    "empty": empty(),
    "encoding": encoding(),
    "json value": json_value(),
    "unicode": unicode_text(),
    "file kind": file_kind(),
}


# --------------------------------------------------------------------------- the commands on each


def _exercise(base: Path, root: Path, damage: Damage, truth: dict[str, float]) -> None:
    if root.exists():
        shutil.rmtree(root)
    outside = root / "outside"
    outside.mkdir(parents=True)
    (outside / "victim.txt").write_text("precious\n")
    shutil.copytree(base, root / "sessions" / "good")
    folder = root / "sessions" / "case"
    shutil.copytree(base, folder)
    damage(folder, outside)
    around = snapshot(root, skip=(folder,))

    before = snapshot(folder)
    for args in (
        ["info", str(folder)],
        ["replay", str(folder)],
        ["replay", str(folder), "--retrack"],  # reads camera.json (the base has no pixels to re-map)
        ["validate", str(folder), "--params", "0.008,0.008,0.053"],
        ["sessions", str(root / "sessions")],
    ):
        outcome = run_cli(args)
        outcome.check()
        assert snapshot(folder) == before, f"labtool {' '.join(args[:1] + args[2:])} modified the session"
    listing = run_cli(["sessions", str(root / "sessions"), "--json"])
    assert any(json.loads(line)["folder"].endswith("good") for line in listing.out.splitlines())  # not hidden

    # ros-yaml and mat take results.json as it is (estimate would replace it); report and csv estimate.
    run_cli(["export", str(folder), "--format", "ros-yaml", "--out", str(root / "out.yaml")]).check()
    run_cli(["export", str(folder), "--format", "mat"]).check()
    estimate = run_cli(["estimate", str(folder), "--json"])
    estimate.check()
    if estimate.code == 0:
        _check_accuracy(json.loads(estimate.out), truth)
    for fmt in EXPORT_FORMATS:
        run_cli(["export", str(folder), "--format", fmt]).check()

    after = snapshot(root, skip=(folder,))
    after.pop("out.yaml", None)
    assert after == around, "a command wrote outside the session folder"
    left = {p.name for p in folder.iterdir()} - {n.split("/")[0] for n in before} - set(OUTPUTS)
    assert not left, f"left behind in the session: {left}"


OUTPUTS = ("results.json", "report.html", "odometry.ros.yaml", "results.mat", "export")


def _check_accuracy(results: dict, truth: dict[str, float]) -> None:
    """Within its reported uncertainty of the simulator's truth, or it says why it may not be."""
    estimate = results["methods"][results["default"]]
    if results.get("warnings") or "r_right" not in estimate:
        return
    for name in PARAM_NAMES:
        std = estimate["std"][name]
        error = abs(estimate[name] - truth[name])
        assert error <= SIGMAS * std + 1e-9, (name, estimate[name], truth[name], std)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("kind", list(KINDS))
def test_every_command_survives_a_damaged_session(base, tmp_path, kind, monkeypatch):
    truth = json.loads((base / "session.json").read_text())["simulation"]["true"]
    drawn = []

    @settings(
        max_examples=EXAMPLES,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(KINDS[kind])
    def case(damage: Damage) -> None:
        drawn.append(damage)
        with monkeypatch.context() as m:
            if len(drawn) > FIGURES_PER_KIND:  # the report's figures cost half a second each
                m.setattr("labtool.export.report._figures", lambda *args: [])
            _exercise(base, tmp_path / "case", damage, truth)

    case()
