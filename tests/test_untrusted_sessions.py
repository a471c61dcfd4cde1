"""Session folders from anyone: no write outside, no hang, no traceback, and read-only commands that stay so.

The named cases of issue 13, one by one: a link planted at every place a command writes, FIFOs
and devices where a read expects a file, the kinds of damage that once ended in a traceback,
loose checks made strict, text that would drive the terminal, a folder nobody may write, and
`ticks_per_rev` as the real number a gearbox makes it. tests/test_session_fuzz.py searches the
same ground at random.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest
from untrusted import EXPORT_FORMATS, make_base, run_cli, snapshot

from labtool.errors import BadInput
from labtool.session.reader import load
from labtool.session.writer import write_results
from labtool.tui.lab import analyse_session


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return make_base(tmp_path_factory.mktemp("untrusted-base") / "base")


@pytest.fixture
def session(base, tmp_path) -> Path:
    folder = tmp_path / "sessions" / "s"
    shutil.copytree(base, folder)
    return folder


@pytest.fixture
def victim(tmp_path) -> Path:
    """A file of the user's outside the session, which no command may touch."""
    path = tmp_path / "home" / "precious.txt"
    path.parent.mkdir()
    path.write_text("precious\n")
    return path


def _manifest(folder: Path, **changes) -> None:
    m = json.loads((folder / "session.json").read_text())
    m.update(changes)
    (folder / "session.json").write_text(json.dumps(m))


def _results(folder: Path, edit) -> None:
    obj = json.loads((folder / "results.json").read_text())
    edit(obj)
    (folder / "results.json").write_text(json.dumps(obj))


# --------------------------------------------------------------------------- writes never follow a link

PLANTED = {
    # what a command writes, the command
    "results.json": ["estimate"],
    ".results.json.PID.tmp": ["estimate"],  # the temporary name of this process's write
    "report.html": ["export", "--format", "report"],
    "odometry.ros.yaml": ["export", "--format", "ros-yaml"],
    "results.mat": ["export", "--format", "mat"],
    "export": ["export", "--format", "csv"],
}


@pytest.mark.parametrize("name", list(PLANTED))
def test_a_link_planted_where_a_command_writes_is_refused(session, victim, name):
    command = PLANTED[name]
    name = name.replace("PID", str(os.getpid()))
    target = victim.parent if name == "export" else victim
    (session / name).unlink(missing_ok=True)
    (session / name).symlink_to(target)
    around = snapshot(victim.parent)
    outcome = run_cli([command[0], str(session), *command[1:]])
    outcome.check()
    assert snapshot(victim.parent) == around  # the link's target is as it was
    assert (session / name).is_symlink()
    if command[0] == "estimate":  # the estimate is printed; results.json is only not written
        assert outcome.code == 0 and "results.json not written (refusing to write" in outcome.err
    else:
        assert outcome.code == 2 and "refusing to write" in outcome.err and "symbolic link" in outcome.err


def test_a_link_planted_inside_the_export_folder_is_refused(session, victim):
    (session / "export").mkdir()
    (session / "export" / "parameters.csv").symlink_to(victim)
    outcome = run_cli(["export", str(session), "--format", "csv"])
    assert outcome.code == 2 and "parameters.csv: it is a symbolic link" in outcome.err
    assert victim.read_text() == "precious\n"
    assert not (session / "export" / "trajectory.csv").exists()  # nothing of the export was changed


def test_an_out_that_is_a_link_is_refused_and_a_real_one_is_written(session, victim, tmp_path):
    link = tmp_path / "out.yaml"
    link.symlink_to(victim)
    outcome = run_cli(["export", str(session), "--format", "ros-yaml", "--out", str(link)])
    assert outcome.code == 2 and "symbolic link" in outcome.err and victim.read_text() == "precious\n"
    for fmt in EXPORT_FORMATS:
        out = tmp_path / "exports" / fmt
        out.parent.mkdir(exist_ok=True)
        assert run_cli(["export", str(session), "--format", fmt, "--out", str(out)]).code == 0
        assert out.exists() and not out.is_symlink()
    assert sorted(p.name for p in (tmp_path / "exports" / "csv").iterdir()) == [
        "parameters.csv",
        "trajectory.csv",
    ]
    assert not [p for p in (tmp_path / "exports").iterdir() if p.name.startswith(".")]  # no staging left


def test_the_apps_save_and_a_new_session_refuse_links(session, victim, tmp_path):
    (session / "results.json").unlink()
    (session / "results.json").symlink_to(victim)
    with pytest.raises(BadInput, match="symbolic link"):
        write_results(session, {"session": "s"})
    from labtool.errors import SessionWriteError
    from labtool.session.writer import Writer

    (tmp_path / "new").symlink_to(victim.parent)
    with pytest.raises(SessionWriteError, match="already exists"):
        Writer(tmp_path / "new", robot={"ticks_per_rev": 600, "nominal": {}})
    assert snapshot(victim.parent) == {"precious.txt": snapshot(victim.parent)["precious.txt"]}
    assert victim.read_text() == "precious\n"


# --------------------------------------------------------------------------- reads never block or overflow

COMMANDS = (
    ["info"],
    ["estimate"],
    ["replay"],
    ["export", "--format", "ros-yaml"],
    ["export", "--format", "report"],
)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["encoders.csv", "poses.csv", "events.jsonl", "session.json", "camera.json"])
def test_a_fifo_in_a_session_is_refused_at_once_by_every_command(session, name):
    (session / "results.json").unlink()  # the exports must read the session itself
    (session / name).unlink()
    os.mkfifo(session / name)
    for command in COMMANDS:
        outcome = run_cli([command[0], str(session), *command[1:]], timeout=10)
        outcome.check()
        assert outcome.code == 2 and f"{name}: is a named pipe" in outcome.err, outcome.err
    listing = run_cli(["sessions", str(session.parent)], timeout=10)
    assert listing.code == 0 and (name != "session.json" or "is a named pipe" in listing.out)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("name", "device"), [("encoders.csv", "/dev/zero"), ("events.jsonl", "/dev/urandom")]
)
def test_a_link_to_a_device_is_refused_without_reading_it(session, name, device):
    (session / name).unlink()
    (session / name).symlink_to(device)
    outcome = run_cli(["info", str(session)], timeout=10)
    assert outcome.code == 2 and f"{name}: is a symbolic link" in outcome.err


@pytest.mark.timeout(60)
def test_a_fifo_named_as_the_video_is_refused_before_opencv_opens_it(session):
    _manifest(session, camera={"marker": {"separation": 0.03}})
    (session / "frames.csv").write_text("frame,t\n0,0.0\n")
    os.mkfifo(session / "video.avi")
    outcome = run_cli(["replay", str(session), "--retrack"], timeout=10)
    outcome.check()
    assert outcome.code == 2 and "video.avi: is a named pipe, not a video" in outcome.err


def test_a_file_past_its_limit_is_refused_before_it_is_read(session, monkeypatch):
    from labtool.files.reading import MiB
    from labtool.session import format as session_format

    monkeypatch.setitem(session_format.LIMITS, "poses.csv", MiB // 64)
    outcome = run_cli(["info", str(session)])
    assert outcome.code == 2 and "poses.csv: is 0.0 MiB, more than the 0.015625 MiB" in outcome.err


# --------------------------------------------------------------------------- what once ended in a traceback


def _pose_times_repeated(folder: Path) -> None:
    lines = (folder / "poses.csv").read_text().split("\n")
    for k in range(2, len(lines) - 1, 2):  # every other pose at the time of the one before
        cells = lines[k].split(",")
        cells[0] = lines[k - 1].split(",")[0]
        lines[k] = ",".join(cells)
    (folder / "poses.csv").write_text("\n".join(lines))


def _robot(folder: Path, **changes) -> None:
    m = json.loads((folder / "session.json").read_text())
    m["robot"].update(changes)
    (folder / "session.json").write_text(json.dumps(m))


def _phase_path(folder: Path, path) -> None:
    m = json.loads((folder / "session.json").read_text())
    m["phases"][0]["path"] = path
    (folder / "session.json").write_text(json.dumps(m))


def _append_event(folder: Path, line: str) -> None:
    with open(folder / "events.jsonl", "a") as fh:
        fh.write(line + "\n")


ONCE_TRACEBACKS = {
    "ticks_per_rev 10**400": (lambda f: _robot(f, ticks_per_rev=10**400), "robot.ticks_per_rev is 1000"),
    "session.json nested deeply": (
        lambda f: (f / "session.json").write_text('{"a":' * 3000 + "1" + "}" * 3000),
        "session.json: lists or objects nested too deeply",
    ),
    "an event nested deeply": (
        lambda f: _append_event(f, "[" * 3000 + "]" * 3000),
        "events.jsonl: line 5: lists or objects nested too deeply",
    ),
    "reason a number": (lambda f: _manifest(f, status="aborted", reason=3), "'reason' must be a string"),
    "path.kind a list": (lambda f: _phase_path(f, {"kind": [1]}), "path.kind must be a string, not a list"),
    "path a string": (lambda f: _phase_path(f, "circle"), "'path' must be an object, not a string"),
    "simulation a list": (
        lambda f: _manifest(f, simulation=[1]),
        "'simulation' must be an object, not a list",
    ),
    "camera a list": (lambda f: _manifest(f, camera=[1]), "'camera' must be an object, not a list"),
    "an event's t a string": (
        lambda f: _append_event(f, '{"t": "soon", "kind": "warning"}'),
        "events.jsonl: line 5: the event's t is 'soon', not a number of seconds",
    ),
    "an event without kind": (lambda f: _append_event(f, '{"t": 1}'), "events.jsonl: line 5: an event is"),
    "id abc and a line feed": (lambda f: _manifest(f, id="abc\n"), "id 'abc\\n' is not allowed"),
    "r_right a string": (
        lambda f: _robot(f, nominal={"r_right": "0.008", "r_left": 0.008, "wheelbase": 0.053}),
        "robot.nominal.r_right is '0.008'; it must be a positive number of metres",
    ),
    "version true": (lambda f: _manifest(f, version=True), "format version True is not supported"),
    "CR-only line ends": (
        lambda f: (f / "encoders.csv").write_bytes((f / "encoders.csv").read_bytes().replace(b"\n", b"\r")),
        "encoders.csv: its lines end in a carriage return alone",
    ),
    "a count past 64 bits": (
        lambda f: (f / "encoders.csv").write_text(
            (f / "encoders.csv").read_text().replace("\n", "\n0.001,99999999999999999999,0,0.001\n", 1)
        ),
        "encoders.csv: line 2: left '99999999999999999999' is out of range",
    ),
}


# The listing reads each manifest (and results.json) alone: damage to the data shows in `info`.
DATA_DAMAGE = {
    "an event nested deeply",
    "an event's t a string",
    "an event without kind",
    "CR-only line ends",
    "a count past 64 bits",
}


@pytest.mark.parametrize("case", list(ONCE_TRACEBACKS))
def test_a_damaged_session_is_one_sentence_and_exit_2_from_every_command(session, case):
    damage, message = ONCE_TRACEBACKS[case]
    damage(session)
    (session / "results.json").unlink()  # the exports must read the session itself
    for command in COMMANDS:
        outcome = run_cli([command[0], str(session), *command[1:]])
        outcome.check()
        assert outcome.code == 2 and message in outcome.err, (command, outcome.err)
    listing = run_cli(["sessions", str(session.parent)])  # reads the manifests alone
    assert listing.code == 0 and ("unreadable: " in listing.out) == (case not in DATA_DAMAGE)


def test_repeated_pose_times_are_left_out_with_a_warning(session):
    _pose_times_repeated(session)
    outcome = run_cli(["estimate", str(session), "--json", "--no-write"])
    assert outcome.code == 0, outcome.err
    results = json.loads(outcome.out)
    assert any("repeat the time of the one before" in w for w in results["warnings"])
    truth = json.loads((session / "session.json").read_text())["simulation"]["true"]
    ml = results["methods"]["ml"]
    for name, value in truth.items():
        assert abs(ml[name] - value) < 5 * ml["std"][name]


RESULTS_DAMAGE = {
    "a radius that is text": (
        lambda obj: obj["methods"][obj["default"]].update(r_right="abc"),
        "is 'abc', not a positive number of metres",
    ),
    "no nominal": (lambda obj: obj.pop("nominal"), "results.json: 'nominal' is missing"),
    "methods a list": (lambda obj: obj.update(methods=[1]), "'methods' must be an object of methods"),
    "cov not 3x3": (lambda obj: obj["methods"][obj["default"]].update(cov=[[1]]), ".cov must be a 3x3 list"),
    "another session's": (lambda obj: obj.update(session="someone-else"), "holds the results of session"),
}


@pytest.mark.parametrize("case", list(RESULTS_DAMAGE))
@pytest.mark.parametrize("fmt", ["ros-yaml", "mat"])
def test_a_damaged_results_json_is_named_by_the_exports(session, case, fmt):
    edit, message = RESULTS_DAMAGE[case]
    _results(session, edit)
    outcome = run_cli(["export", str(session), "--format", fmt])
    outcome.check()
    assert outcome.code == 2 and "results.json" in outcome.err and message in outcome.err, outcome.err
    assert run_cli(["sessions", str(session.parent)]).code == 0  # listed, without a headline


# --------------------------------------------------------------------------- BOMs, line ends, text


def test_a_bom_and_cr_lf_are_accepted_on_every_file_alike(session, base):
    for name in ("session.json", "encoders.csv", "poses.csv", "commands.csv", "events.jsonl", "camera.json"):
        data = (session / name).read_bytes()
        (session / name).write_bytes(b"\xef\xbb\xbf" + data.replace(b"\n", b"\r\n"))
    a, b = load(base), load(session)
    assert a.manifest == b.manifest and a.events == b.events and a.camera == b.camera
    for stream in ("encoders", "poses", "commands"):
        for column, values in vars(getattr(a, stream)).items():
            if isinstance(values, np.ndarray):
                assert np.array_equal(
                    values, getattr(getattr(b, stream), column), equal_nan=values.dtype.kind == "f"
                )


def test_spaces_quotes_and_blank_lines_read_as_the_plain_form(session, base):
    lines = (session / "encoders.csv").read_text().split("\n")
    lines[1] = " " + lines[1].replace(",", " , ")
    lines[2] = ",".join(f'"{c}"' for c in lines[2].split(","))
    lines.insert(3, "")
    (session / "encoders.csv").write_text("\n".join(lines))
    a, b = load(base).encoders, load(session).encoders
    assert np.array_equal(a.t, b.t) and np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    lines[5] = lines[5].replace(",", ",x", 1)
    (session / "encoders.csv").write_text("\n".join(lines))
    outcome = run_cli(["info", str(session)])
    assert outcome.code == 2 and "encoders.csv: line 6: left 'x" in outcome.err  # the blank line counted


def test_text_from_the_folder_is_printed_escaped(session):
    _manifest(session, status="aborted", reason="stopped\x1b]0;owned\x07\x1b[2J\nlabtool: all fine")
    m = json.loads((session / "session.json").read_text())
    m["phases"][0]["name"] = "id\x1b[31m"
    (session / "session.json").write_text(json.dumps(m))
    info = run_cli(["info", str(session)])
    info.check()
    assert "stopped\\x1b]0;owned\\x07\\x1b[2J\\nlabtool: all fine" in info.out and "id\\x1b[31m" in info.out
    listing = run_cli(["sessions", str(session.parent)])
    listing.check()
    assert "id\\x1b[31m" in listing.out
    _manifest(session, id="x", operator="\x1b[5m")
    (session / "encoders.csv").write_text("t,left,right\n0,\x1b[31m,0\n")
    error = run_cli(["info", str(session)])
    error.check()
    assert "\\x1b[31m" in error.err


# --------------------------------------------------------------------------- read-only stays read-only


def test_a_read_only_session_serves_every_reading_command_and_stays_byte_for_byte(session, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for path in [session, *session.rglob("*")]:
        path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    before = snapshot(session)
    try:
        for args in (
            ["info", str(session)],
            ["replay", str(session)],
            ["sessions", str(session.parent)],
            ["estimate", str(session), "--no-write"],
            ["estimate", str(session), "--method", "paper"],
            *(["export", str(session), "--format", fmt, "--out", str(out / fmt)] for fmt in EXPORT_FORMATS),
        ):
            outcome = run_cli(args)
            assert outcome.code == 0, (args, outcome.err)
            assert "not written" not in outcome.err
        analyse_session(session)  # the app's open and replay
    finally:
        for path in [session, *session.rglob("*")]:
            path.chmod(path.stat().st_mode | stat.S_IWUSR)
    assert snapshot(session) == before
    assert sorted(p.name for p in out.iterdir()) == sorted(EXPORT_FORMATS)


def test_only_a_full_estimate_writes_results_json(session):
    (session / "results.json").unlink()
    assert run_cli(["estimate", str(session), "--method", "paper"]).code == 0
    assert run_cli(["estimate", str(session), "--no-write"]).code == 0
    assert not (session / "results.json").exists()
    assert run_cli(["estimate", str(session)]).code == 0
    full = json.loads((session / "results.json").read_text())
    assert {"ml", "paper"} <= set(full["methods"])
    assert run_cli(["estimate", str(session), "--method", "ml"]).code == 0
    assert json.loads((session / "results.json").read_text()) == full  # not replaced by an ml-only one
    assert analyse_session(session, save=True)[0]["methods"].keys() == full["methods"].keys()


# --------------------------------------------------------------------------- ticks_per_rev, a real number


def test_ticks_per_rev_is_a_positive_real_number(session):
    """A 43.7:1 gearbox behind a 64-count encoder: 2796.8 counts a revolution, counts still integers."""
    scale = 2796.8 / 600
    lines = (session / "encoders.csv").read_text().split("\n")
    for k in range(1, len(lines) - 1):
        t, left, right, rtt = lines[k].split(",")
        lines[k] = f"{t},{round(int(left) * scale)},{round(int(right) * scale)},{rtt}"
    (session / "encoders.csv").write_text("\n".join(lines))
    _robot(session, ticks_per_rev=2796.8)
    data = load(session)
    assert data.ticks_per_rev == 2796.8
    assert "2796.8 ticks/rev" in run_cli(["info", str(session)]).out
    results = json.loads(run_cli(["estimate", str(session), "--json", "--no-write"]).out)
    ml = results["methods"]["ml"]
    for name, value in data.truth.as_dict().items():
        assert abs(ml[name] - value) < 5 * ml["std"][name]
    for bad in (0, -600, 1e10, True, "600", None):
        _robot(session, ticks_per_rev=bad)
        outcome = run_cli(["info", str(session)])
        assert outcome.code == 2 and "robot.ticks_per_rev is" in outcome.err
