"""Session format v1: round trips, folders written by hand and by other tools, crashes, bad input."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from full_disk import InjectedDisk

from labtool.cli import main
from labtool.errors import SessionError, SessionWriteError
from labtool.session.listing import list_sessions
from labtool.session.reader import load, read_manifest
from labtool.session.writer import RESERVE_FILE, Writer

ROBOT = {
    "model": "khepera2",
    "ticks_per_rev": 600,
    "nominal": {"r_right": 0.008, "r_left": 0.008, "wheelbase": 0.053},
}


def _write_small(folder: Path, *, pixels: bool = False) -> None:
    with Writer(
        folder, robot=ROBOT, pose_pixels=pixels, manifest={"operator": "ada", "custom": {"k": 1}}
    ) as w:
        w.begin_phase("identification", 0.0, {"kind": "figure8"})
        for k in range(20):
            t = 0.05 * k
            w.encoder(t, 10 * k, -3 * k, 0.008)
            status = "missing" if k == 7 else "ok"
            w.pose(
                t + 0.01,
                0.001 * k,
                -0.002 * k,
                3.1 + 0.01 * k,
                status,
                (1.0, 2.0, 3.0, 4.0) if pixels else None,
            )
            w.command(t, 5, -5)
        w.end_phase(0.5)
        w.begin_phase("validation", 0.5, {"kind": "generic", "seed": 3})
        w.event(0.7, "warning", message="marker flicker")
        w.end_phase(0.95)


def test_write_then_load_round_trip(tmp_path):
    folder = tmp_path / "s1"
    _write_small(folder, pixels=True)
    data = load(folder)
    assert data.id == "s1" and data.status == "complete"
    assert data.phase_names == ("identification", "validation")
    assert data.phase("validation").path == {"kind": "generic", "seed": 3}
    assert data.encoders.left.dtype == np.int64
    assert list(data.encoders.left[:3]) == [0, 10, 20]
    assert list(data.encoders.right[:3]) == [0, -3, -6]
    assert np.allclose(data.encoders.rtt, 0.008)
    assert data.poses.status[7] == "missing" and np.isnan(data.poses.x[7])
    assert data.poses.x[8] == pytest.approx(0.008)
    assert data.poses.pixels.shape == (20, 4)
    assert len(data.commands) == 20
    kinds = [e["kind"] for e in data.events]
    assert kinds.count("phase_start") == 2 and "warning" in kinds
    assert data.manifest["custom"] == {"k": 1} and data.manifest["operator"] == "ada"
    assert data.warnings == ()
    # Headings crossing pi are unwrapped by ok().
    _, _, _, theta = data.poses.ok()
    assert np.all(np.diff(theta) > 0)


def test_select_restricts_every_stream_to_the_phase(tmp_path):
    _write_small(tmp_path / "s")
    data = load(tmp_path / "s")
    ident = data.select("identification")
    assert ident.phases == (data.phase("identification"),)
    assert ident.encoders.t.max() <= 0.5 and len(ident.encoders) == 11
    assert ident.poses.t.max() <= 0.5
    with pytest.raises(SessionError, match="no 'trajectory' phase"):
        data.select("trajectory")


def test_folder_written_by_hand_loads(tmp_path):
    folder = tmp_path / "by-hand"
    folder.mkdir()
    (folder / "session.json").write_text(
        json.dumps(
            {
                "format": "labtool-session",
                "version": 1,
                "id": "by-hand",
                "status": "aborted",
                "reason": "operator",
                "robot": {
                    "ticks_per_rev": 600,
                    "nominal": {"r_right": 0.008, "r_left": 0.008, "wheelbase": 0.053},
                },
                "phases": [{"name": "identification", "t0": 0, "t1": 2}],
                "future_key": [1, 2, 3],
            }
        )
    )
    # Columns in another order, CRLF line ends, an extra column: all allowed by the spec's reader.
    (folder / "encoders.csv").write_text(
        "left,right,t,temperature\r\n0,0,0.0,20\r\n5,6,1.0,21\r\n9,12,2.0,21\r\n"
    )
    (folder / "poses.csv").write_text("t,x,y,theta,status\n0.5,0.1,0.2,-3.1,ok\n1.5,,,,missing\n")
    data = load(folder)
    assert data.status == "aborted"
    assert list(data.encoders.right) == [0, 6, 12]
    assert data.encoders.extra["temperature"][1] == 21
    assert data.poses.status.tolist() == ["ok", "missing"]
    assert data.manifest["future_key"] == [1, 2, 3]


def test_foreign_session_loads(foreign_session):
    data = load(foreign_session)
    assert data.status == "complete"
    assert data.phase_names == ("identification", "validation")
    assert len(data.encoders) == 501 and len(data.poses) == 599
    assert data.truth is not None and data.truth.wheelbase == pytest.approx(0.054)


def test_cut_short_last_line_is_ignored_and_reported(tmp_path):
    _write_small(tmp_path / "s")
    enc = tmp_path / "s" / "encoders.csv"
    enc.write_bytes(enc.read_bytes() + b"0.96,200,-6")  # no line end: a crash mid-write
    data = load(tmp_path / "s")
    assert len(data.encoders) == 20
    assert any("encoders.csv" in w and "cut short" in w for w in data.warnings)


def test_reading_never_modifies_the_folder(tmp_path):
    _write_small(tmp_path / "s")
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (tmp_path / "s").iterdir()}
    load(tmp_path / "s")
    list(list_sessions(tmp_path))
    after = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (tmp_path / "s").iterdir()}
    assert before == after


def test_recording_status_while_writer_alive_and_interrupted_after(tmp_path):
    w = Writer(tmp_path / "live", robot=ROBOT)
    w.begin_phase("identification", 0.0, {"kind": "circle"})
    for k in range(5):
        w.encoder(0.1 * k, k, k)
    w._flush_all()
    assert load(tmp_path / "live").status == "recording"
    # Simulate a writer that died: release its files and lock without finishing.
    w._stop_flusher.set()
    for stream in w._streams.values():
        stream.close()
    data = load(tmp_path / "live")
    assert data.status == "interrupted"
    assert data.phase("identification").t1 == pytest.approx(0.4)
    assert read_manifest(tmp_path / "live")["status"] == "recording"  # the reader did not rewrite it


def test_aborted_by_exception_records_the_reason(tmp_path):
    with pytest.raises(RuntimeError), Writer(tmp_path / "a", robot=ROBOT) as w:
        w.begin_phase("identification", 0.0, {"kind": "circle"})
        w.encoder(0.0, 0, 0)
        w.encoder(1.0, 5, 5)
        raise RuntimeError("robot link lost")
    data = load(tmp_path / "a")
    assert data.status == "aborted"
    assert data.manifest["reason"] == "robot link lost"
    assert data.phase("identification").t1 == pytest.approx(1.0)


def test_full_disk_is_a_typed_error_and_the_ending_still_reaches_the_disk(tmp_path):
    with InjectedDisk(tmp_path) as disk:
        w = Writer(tmp_path / "full", robot=ROBOT)
        w.begin_phase("identification", 0.0, {"kind": "circle"})
        w.encoder(0.0, 0, 0)
        w.encoder(0.1, 1, 1)
        w.command(0.1, 100, 100)
        w._flush_all()
        disk.fill()  # from now on not a byte more fits
        with pytest.raises(SessionWriteError, match="No space left on device; free disk space"):
            for k in range(100000):
                w.pose(0.2 + 0.01 * k, 0.0, 0.0, 0.0)
        with pytest.raises(SessionWriteError):
            w.encoder(0.3, 2, 2)  # the writer stays failed: the caller must stop ...
        with pytest.raises(SessionWriteError):
            w.command(0.3, 0, 0)  # ... and the rows of its stop are kept for the ending
        with pytest.raises(SessionWriteError):
            w.event(0.3, "robot_stop")
        w.finish("aborted", reason="the disk is full")
    data = load(tmp_path / "full")
    assert data.status == "aborted" and data.manifest["reason"] == "the disk is full"
    assert list(data.encoders.left) == [0, 1, 2]
    assert (data.commands.t[-1], data.commands.left[-1]) == (0.3, 0)
    assert data.events[-1]["kind"] == "robot_stop"
    assert data.warnings == ()
    assert not (tmp_path / "full" / RESERVE_FILE).exists()


def test_a_session_cannot_start_without_room_for_its_ending(tmp_path):
    with InjectedDisk(tmp_path, capacity=1000), pytest.raises(SessionWriteError, match="free some disk"):
        Writer(tmp_path / "s", robot=ROBOT)
    assert not (tmp_path / "s").exists()


KILL_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from labtool.session.writer import Writer
    robot = {"ticks_per_rev": 600, "nominal": {"r_right": 0.008, "r_left": 0.008, "wheelbase": 0.053}}
    w = Writer(sys.argv[1], robot=robot)
    t0 = time.monotonic()
    w.begin_phase("identification", 0.0, {"kind": "generic"})
    print(t0, flush=True)
    k = 0
    while True:
        t = time.monotonic() - t0
        w.encoder(t, k, -k)
        w.pose(t, 0.001 * k, 0.0, 0.0)
        k += 1
        time.sleep(0.01)
    """
)


@pytest.mark.timeout(30)
def test_sigkill_mid_stream_leaves_a_loadable_interrupted_session(tmp_path):
    folder = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILL_SCRIPT, str(folder)], stdout=subprocess.PIPE, text=True
    )
    t0 = float(proc.stdout.readline())
    time.sleep(1.5)  # three flushes (every 0.5 s) into the stream
    killed_at = time.monotonic() - t0
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    data = load(folder)
    assert data.status == "interrupted"
    # Every row older than one second survived; rows are contiguous.
    assert data.encoders.t[-1] >= killed_at - 1.0
    assert np.all(np.diff(data.encoders.left) == 1)
    assert data.poses.t[-1] >= killed_at - 1.0


def test_writer_refuses_to_overwrite_and_create_makes_unique_ids(tmp_path):
    _write_small(tmp_path / "s")
    with pytest.raises(SessionWriteError, match="already exists"):
        Writer(tmp_path / "s", robot=ROBOT)
    from datetime import UTC, datetime

    when = datetime(2026, 12, 13, 10, 15, tzinfo=UTC)
    a = Writer.create(tmp_path, "figure8", created=when, robot=ROBOT)
    b = Writer.create(tmp_path, "figure8", created=when, robot=ROBOT)
    assert a.id == "20261213T101500Z-figure8" and b.id == "20261213T101500Z-figure8.2"
    a.finish("aborted", reason="test")
    b.finish("aborted", reason="test")


# --------------------------------------------------------------------------- bad input via the CLI


def _session_copy(tmp_path: Path) -> Path:
    folder = tmp_path / "bad"
    _write_small(folder)
    return folder


def _edit_manifest(folder: Path, **changes) -> None:
    m = json.loads((folder / "session.json").read_text())
    for k, v in changes.items():
        if v is None:
            m.pop(k, None)
        else:
            m[k] = v
    (folder / "session.json").write_text(json.dumps(m))


def _replace_line(path: Path, lineno: int, text: str) -> None:
    lines = path.read_text().split("\n")
    lines[lineno - 1] = text
    path.write_text("\n".join(lines))


BAD_CASES = {
    "missing manifest": (lambda f: (f / "session.json").unlink(), "session.json: missing"),
    "not JSON": (lambda f: (f / "session.json").write_text("{oops"), "not valid JSON"),
    "wrong format": (lambda f: _edit_manifest(f, format="other"), "not a labtool session"),
    "wrong version": (lambda f: _edit_manifest(f, version=2), "version 2 is not supported"),
    "unknown status": (lambda f: _edit_manifest(f, status="done"), "status 'done' is unknown"),
    "id with slash": (lambda f: _edit_manifest(f, id="../etc"), "is not allowed"),
    "id with dots": (lambda f: _edit_manifest(f, id="a..b"), "is not allowed"),
    "no phases": (lambda f: _edit_manifest(f, phases=[]), "at least one phase"),
    "phase outside data": (
        lambda f: _edit_manifest(f, phases=[{"name": "identification", "t0": 50, "t1": 60}]),
        "lies outside the data",
    ),
    "time backwards": (
        lambda f: _replace_line(f / "encoders.csv", 5, "0.01,30,-9,0.008"),
        "encoders.csv: line 5: time goes backwards",
    ),
    "non-integer count": (
        lambda f: _replace_line(f / "encoders.csv", 3, "0.05,10.5,-3,0.008"),
        "encoders.csv: line 3: left '10.5' is not an integer count",
    ),
    "NaN time": (
        lambda f: _replace_line(f / "encoders.csv", 4, "nan,20,-6,0.008"),
        "encoders.csv: line 4: t is 'nan'",
    ),
    "NaN pose": (
        lambda f: _replace_line(f / "poses.csv", 2, "0.01,nan,0,0,ok"),
        "poses.csv: line 2: x is 'nan', not a finite number",
    ),
    "bad status": (
        lambda f: _replace_line(f / "poses.csv", 2, "0.01,0,0,0,found"),
        "poses.csv: line 2: status 'found'",
    ),
    "missing column": (
        lambda f: _replace_line(f / "encoders.csv", 1, "t,left,rtt"),
        "header lacks column(s) right",
    ),
    "short row": (
        lambda f: _replace_line(f / "encoders.csv", 3, "0.05,10"),
        "encoders.csv: line 3: 2 fields",
    ),
    "no encoders": (lambda f: (f / "encoders.csv").unlink(), "encoders.csv: missing"),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_session_gives_one_line_and_exit_2(tmp_path, capsys, case):
    folder = _session_copy(tmp_path)
    damage, message = BAD_CASES[case]
    damage(folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    code = main(["info", str(folder)])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_cli_subprocess_has_no_traceback(tmp_path):
    folder = _session_copy(tmp_path)
    (folder / "session.json").write_text("[]")
    proc = subprocess.run(
        [sys.executable, "-m", "labtool", "info", str(folder)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("labtool: ") and "Traceback" not in proc.stderr


def test_sessions_listing(tmp_path, capsys):
    _write_small(tmp_path / "20261213T101500Z-figure8")
    shutil.copytree(tmp_path / "20261213T101500Z-figure8", tmp_path / "broken")
    (tmp_path / "broken" / "session.json").write_text("{}")
    shutil.copytree(tmp_path / "20261213T101500Z-figure8", tmp_path / "no-wheelbase")
    lacking = {"ticks_per_rev": 600, "nominal": {"r_right": 1, "r_left": 1}}
    _edit_manifest(tmp_path / "no-wheelbase", robot=lacking)
    results = {
        "session": "20261213T101500Z-figure8",
        "default": "ml",
        "methods": {"ml": {"r_right": 0.00795, "r_left": 0.00803, "wheelbase": 0.0542}},
        "nominal": {"r_right": 0.008, "r_left": 0.008, "wheelbase": 0.053},
        "validation": {"ml": {"pos_rms": 0.004}},
    }
    (tmp_path / "20261213T101500Z-figure8" / "results.json").write_text(json.dumps(results))
    assert main(["sessions", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "20261213T101500Z-figure8" in out and "complete" in out and "7.950" in out and "54.200" in out
    # Each unreadable session is a row and a line with its whole reason; neither hides the others.
    reasons = [line for line in out.splitlines() if line.startswith("unreadable: ")]
    assert len(reasons) == 2
    assert any("broken/session.json: required key 'format' is missing" in line for line in reasons)
    assert any("robot.nominal.wheelbase is missing" in line for line in reasons)
    assert main(["sessions", str(tmp_path), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert {r["id"] for r in rows} == {"20261213T101500Z-figure8", "broken", "no-wheelbase"}
    assert os.path.isdir(rows[0]["folder"])


@pytest.mark.parametrize("columns", [{}, {"pose_pixels": True, "encoder_rtt": True}], ids=["plain", "wide"])
def test_rows_written_in_blocks_are_the_bytes_of_rows_written_one_by_one(tmp_path, columns):
    """An import writes its rows in blocks (Writer.encoders, Writer.poses): the files must be the
    ones the row-by-row calls write, across block boundaries, with poses that are not ok."""
    from datetime import UTC, datetime

    from labtool.session.writer import BLOCK_ROWS

    rng = np.random.default_rng(3)
    n = 2 * BLOCK_ROWS + 17
    t = np.cumsum(rng.uniform(0.001, 0.05, n)).tolist()
    left, right = rng.integers(-(2**31), 2**31, (2, n)).tolist()
    x, y, theta = rng.normal(0, 0.3, (3, n)).tolist()
    status = rng.choice(["ok", "ok", "ok", "missing", "rejected"], n).tolist()
    created = datetime(2026, 12, 22, 5, 0, tzinfo=UTC)
    folders = []
    for name, blocks in (("rows", False), ("blocks", True)):
        folder = tmp_path / name
        with Writer(folder, session_id="20261222T050000Z-x", robot=ROBOT, created=created, **columns) as w:
            if blocks:
                w.encoders(t, left, right)
                w.poses(t, x, y, theta, status)
            else:
                for row in zip(t, left, right, strict=True):
                    w.encoder(*row)
                for a, b, c, d, s in zip(t, x, y, theta, status, strict=True):
                    w.pose(a, b, c, d) if s == "ok" else w.pose(a, None, None, None, s)
            w.begin_phase("trajectory", 0.0)
            w.end_phase(t[-1])
            w.finish("complete")
        folders.append(folder)
    for file in ("encoders.csv", "poses.csv"):
        assert (folders[0] / file).read_bytes() == (folders[1] / file).read_bytes()
    assert read_manifest(folders[0]) == read_manifest(folders[1])
    data = load(folders[1])
    assert data.encoders.left.tolist() == left and len(data.poses.t) == n


def test_a_block_with_a_value_that_is_not_finite_is_refused(tmp_path):
    with Writer(tmp_path / "s", robot=ROBOT) as w:
        with pytest.raises(ValueError, match="non-finite"):
            w.encoders([0.0, float("nan")], [1, 2], [3, 4])
        with pytest.raises(ValueError, match="non-finite"):
            w.poses([0.0], [float("inf")], [0.0], [0.0], ["ok"])
        with pytest.raises(ValueError, match="status"):
            w.poses([0.0], [0.0], [0.0], [0.0], ["lost"])
        w.finish("aborted", reason="test")
