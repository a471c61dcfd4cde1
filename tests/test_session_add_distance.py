"""`labtool session add-distance` (issue 23): a tape-measured run recorded in a saved session.

A simulated session without a camera (`simulate --reference imu`), its measured run taken out of
session.json, then given back with the command: a fresh reader loads it, the gyro estimate takes
its scale from it and recovers the truth, and every bad run is one line, exit 2, and leaves
session.json as it was.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from full_disk import InjectedDisk

from labtool.cli import main
from labtool.errors import BadInput, WriteFailed
from labtool.session.amend import add_distances
from labtool.session.data import Distance
from labtool.session.reader import load
from labtool.session.writer import Writer
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tape") / "imu"
    return simulate_session(out, SimulationConfig(reference="imu", duration=30.0, validation=0.0, seed=5))


@pytest.fixture
def untaped(measured: Path, tmp_path: Path) -> Path:
    """The session with its measured run taken out of session.json, as if the tape came later."""
    folder = tmp_path / "untaped"
    shutil.copytree(measured, folder)
    manifest = json.loads((folder / "session.json").read_text())
    manifest.pop("distances")
    manifest["id"] = folder.name
    (folder / "session.json").write_text(json.dumps(manifest, indent=2))
    return folder


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def _text(d: Distance) -> str:
    return f"{d.t0},{d.t1},{d.metres},{d.std}"


def test_the_added_run_is_loaded_and_gives_the_gyro_its_scale(
    measured: Path, untaped: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tape = load(measured).distances[0]
    rc, _, err = _run(capsys, "estimate", str(untaped), "--no-write")
    assert rc == 5 and "No tape-measured distance" in err
    before = json.loads((untaped / "session.json").read_text())
    rc, out, err = _run(capsys, "session", "add-distance", str(untaped), _text(tape), "--json")
    assert rc == 0 and not err
    assert json.loads(out) == {"session": "untaped", "added": 1, "distances": [tape.record()]}
    after = json.loads((untaped / "session.json").read_text())
    assert after == {**before, "distances": [tape.record()]}  # nothing else changed
    assert sorted(p.name for p in untaped.iterdir()) == sorted(p.name for p in measured.iterdir())
    data = load(untaped)  # a fresh reader
    assert data.distances == (tape,)
    rc, out, _ = _run(capsys, "estimate", str(untaped), "--no-write", "--json", "--method", "gyro")
    gyro = json.loads(out)["methods"]["gyro"]
    assert rc == 0 and gyro["diagnostics"]["distances"][0]["source"] == "session"
    truth = data.truth
    assert truth is not None
    est = np.array([gyro["r_right"], gyro["r_left"], gyro["wheelbase"]])
    std = np.array([gyro["std"][k] for k in ("r_right", "r_left", "wheelbase")])
    z = (est - truth.as_array()) / std
    assert np.all(np.abs(z) < 3.5), z


def test_the_table_lists_every_run_and_a_stale_results_file_is_named(
    measured: Path, untaped: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tape = load(measured).distances[0]
    (untaped / "results.json").write_text("{}")
    rc, out, err = _run(capsys, "session", "add-distance", str(untaped), f"{tape.t0},{tape.t1},{tape.metres}")
    assert rc == 0
    assert out == f"distances[0]: {tape.t0:g} s to {tape.t1:g} s, {tape.metres:.10g} m (std 0.001 m)\n"
    assert "results.json was estimated without the new run" in err and err.count("\n") == 1


def test_info_lists_the_added_run_and_the_gyro(
    measured: Path, untaped: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`info` shows what the gyro method needs: imu.csv's span, and each run as add-distance says it."""
    tape = load(measured).distances[0]
    rc, before, _ = _run(capsys, "info", str(untaped), "--json")
    assert rc == 0 and json.loads(before)["distances"] == []
    _run(capsys, "session", "add-distance", str(untaped), _text(tape))
    rc, out, _ = _run(capsys, "info", str(untaped))
    imu = load(untaped).imu
    assert rc == 0 and imu is not None
    lines = out.splitlines()
    said = f"distances[0]: {tape.t0:g} s to {tape.t1:g} s, {tape.metres:.10g} m (std 0.001 m)"
    assert f"taped     {said}" in lines  # as add-distance prints it
    span = f"{imu.t[0]:.2f} s to {imu.t[-1]:.2f} s"
    assert f"imu       imu.csv: {len(imu)} yaw-rate samples, {span}" in lines
    rc, out, _ = _run(capsys, "info", str(untaped), "--json")
    summary, old = json.loads(out), json.loads(before)
    assert summary["distances"] == [tape.record()]
    assert summary["imu"] == {"samples": len(imu), "t0": imu.t[0], "t1": imu.t[-1], "yaw": False}
    summary.pop("distances"), old.pop("distances")
    assert summary == old  # the run added, nothing else changed
    contract = "session status reason ticks_per_rev nominal phases encoders poses poses_ok commands camera"
    assert {*contract.split(), "truth", "warnings"} <= set(summary)  # additions only


@pytest.mark.parametrize(
    ("distance", "words"),
    [
        ("5,16,1.0", "was moving at 5 s"),
        ("1.5,1.6,1.0", "rolled only"),
        ("1.5,16", "is not T0,T1,METRES"),
        ("1.5,16,1.0,0", "std 0 must be a positive"),
        ("16,1.5,1.0", "must be before t1"),
        ("1.5,999,1.0", "outside the encoder data"),
        ("1.5,16,nan", "is not T0,T1,METRES"),
        ("1.5,16,104.46", "104.46 m is more than 50% off the 1.04"),  # centimetres typed as metres
    ],
)
def test_a_bad_run_is_one_line_exit_2_and_writes_nothing(
    untaped: Path, capsys: pytest.CaptureFixture[str], distance: str, words: str
) -> None:
    before = (untaped / "session.json").read_bytes()
    rc, out, err = _run(capsys, "session", "add-distance", str(untaped), distance)
    assert rc == 2 and not out and words in err and err.count("\n") == 1, err
    assert (untaped / "session.json").read_bytes() == before


def test_a_run_is_measured_once_and_all_or_nothing_is_written(
    measured: Path, untaped: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tape = load(measured).distances[0]
    before = (untaped / "session.json").read_bytes()
    # Two runs given at once, the second bad: neither is written.
    rc, _, err = _run(capsys, "session", "add-distance", str(untaped), _text(tape), "5,16,1.0")
    assert rc == 2 and "distance 5,16,1.0: the robot was moving" in err
    assert (untaped / "session.json").read_bytes() == before
    assert _run(capsys, "session", "add-distance", str(untaped), _text(tape))[0] == 0
    rc, _, err = _run(capsys, "session", "add-distance", str(untaped), _text(tape))
    assert rc == 2 and err.count("\n") == 1
    assert "overlaps distances[0], already in the session (1.5 s to 16 s" in err
    assert len(load(untaped).distances) == 1


def test_a_session_being_recorded_or_missing_is_refused(tmp_path: Path, capsys) -> None:
    nominal = {"r_right": 0.008, "r_left": 0.008, "wheelbase": 0.053}
    tape = Distance(0.5, 4.8, 0.05, 0.001)
    with Writer(tmp_path / "live", robot={"ticks_per_rev": 600, "nominal": nominal}) as writer:
        writer.begin_phase("identification", 0.0, {"kind": "straight"})
        for k in range(100):  # still for 1 s, 3 s straight, still again
            counts = 10 * min(max(k - 20, 0), 60)
            writer.encoder(0.05 * k, counts, counts)
        with pytest.raises(BadInput, match="is still being recorded; add the distance once its run"):
            add_distances(tmp_path / "live", [tape])
    assert load(tmp_path / "live").distances == ()
    assert add_distances(tmp_path / "live", [tape]) == (tape,)
    rc, _, err = _run(capsys, "session", "add-distance", str(tmp_path / "nowhere"), "1,2,3")
    assert rc == 2 and "is not a session folder" in err


def test_a_full_disk_leaves_the_old_manifest(measured: Path, untaped: Path) -> None:
    tape = load(measured).distances[0]
    before = (untaped / "session.json").read_bytes()
    with InjectedDisk(untaped) as disk:
        disk.fill()
        with pytest.raises(WriteFailed, match="could not write"):
            add_distances(untaped, [tape])
    assert (untaped / "session.json").read_bytes() == before
    assert sorted(p.name for p in untaped.iterdir()) == sorted(p.name for p in measured.iterdir())


# --------------------------------------------------------------------------- remove-distance


@pytest.fixture
def two_runs(measured: Path, untaped: Path) -> tuple[Path, Distance, Distance]:
    """The untaped session with two runs: the measured one, added as add-distance adds it, and after
    it one written into session.json by hand (not checked against the wheels: removing one must not
    need them)."""
    tape = load(measured).distances[0]
    second = Distance(tape.t1 + 1.0, tape.t1 + 2.0, 0.5, 0.001)
    add_distances(untaped, [tape])
    manifest = json.loads((untaped / "session.json").read_text())
    manifest["distances"].append(second.record())
    (untaped / "session.json").write_text(json.dumps(manifest, indent=2))
    assert load(untaped).distances == (tape, second)
    return untaped, tape, second


@pytest.mark.parametrize("index", ["0", "distances[1]"])  # a number, or the run as info prints it
def test_removing_one_of_two_runs_leaves_the_other(
    two_runs: tuple[Path, Distance, Distance], capsys: pytest.CaptureFixture[str], index: str
) -> None:
    folder, tape, second = two_runs
    left = second if index == "0" else tape
    before = json.loads((folder / "session.json").read_text())
    rc, out, err = _run(capsys, "session", "remove-distance", str(folder), index)
    assert rc == 0 and not err
    assert out == f"distances[0]: {left.t0:g} s to {left.t1:g} s, {left.metres:.10g} m (std 0.001 m)\n"
    after = json.loads((folder / "session.json").read_text())
    assert after == {**before, "distances": [left.record()]}  # nothing else changed
    assert load(folder).distances == (left,)  # a fresh reader
    rc, out, _ = _run(capsys, "info", str(folder))
    assert f"taped     distances[0]: {left.t0:g} s to {left.t1:g} s" in out and "distances[1]" not in out


def test_the_json_has_the_shape_of_add_distances(
    two_runs: tuple[Path, Distance, Distance], capsys: pytest.CaptureFixture[str]
) -> None:
    folder, tape, _ = two_runs
    rc, out, err = _run(capsys, "session", "remove-distance", str(folder), "1", "--json")
    assert rc == 0 and not err
    assert json.loads(out) == {"session": "untaped", "removed": 1, "distances": [tape.record()]}
    rc, out, _ = _run(capsys, "session", "remove-distance", str(folder), "0", "--json")
    assert json.loads(out) == {"session": "untaped", "removed": 1, "distances": []}
    rc, out, _ = _run(capsys, "session", "add-distance", str(folder), _text(tape), "--json")
    assert rc == 0 and set(json.loads(out)) == {"session", "added", "distances"}  # the same but its count


def test_removing_every_run_leaves_an_empty_list_and_a_stale_results_file_is_named(
    two_runs: tuple[Path, Distance, Distance], capsys: pytest.CaptureFixture[str]
) -> None:
    folder, _, _ = two_runs
    (folder / "results.json").write_text("{}")
    rc, out, err = _run(capsys, "session", "remove-distance", str(folder), "1", "0", "--json")
    assert rc == 0
    assert json.loads(out) == {"session": "untaped", "removed": 2, "distances": []}
    assert "results.json was estimated with the removed run; 'labtool estimate" in err
    assert err.count("\n") == 1
    assert json.loads((folder / "session.json").read_text())["distances"] == []
    assert load(folder).distances == ()
    rc, out, err = _run(capsys, "session", "remove-distance", str(folder), "0")
    assert rc == 2 and not out and err.count("\n") == 1
    assert "index 0 is not a run there; session untaped holds no tape-measured runs to remove" in err


def test_removing_the_last_run_in_text_says_so_on_stderr_and_prints_no_run(
    two_runs: tuple[Path, Distance, Distance], capsys: pytest.CaptureFixture[str]
) -> None:
    folder, _, _ = two_runs
    rc, out, err = _run(capsys, "session", "remove-distance", str(folder), "0", "1")
    assert rc == 0 and out == ""
    assert err.strip().endswith("holds no tape-measured runs now")
    assert load(folder).distances == ()


@pytest.mark.parametrize(
    ("indexes", "words"),
    [
        (["2"], "index 2 is not a run there; session untaped holds 2 runs, distances[0] to distances[1]"),
        (["-1"], "index -1 is not an index"),
        (["1.0"], "index 1.0 is not an index"),
        (["one"], "index one is not an index"),
        ([" 1"], "index  1 is not an index"),
        (["+1"], "index +1 is not an index"),
        (["\u0663"], "is not an index"),  # an Arabic-Indic three: a digit to int(), not as printed
        (["9" * 5000], "is not an index"),  # int() refuses 4300 digits with a traceback
        (["distances[7]"], "index distances[7] is not a run there"),
        (["0", "1", "distances[0]"], "index distances[0] names distances[0] again; give each run once"),
    ],
)
def test_a_bad_index_is_one_line_exit_2_and_writes_nothing(
    two_runs: tuple[Path, Distance, Distance],
    capsys: pytest.CaptureFixture[str],
    indexes: list[str],
    words: str,
) -> None:
    folder, _, _ = two_runs
    before = (folder / "session.json").read_bytes()
    rc, out, err = _run(capsys, "session", "remove-distance", str(folder), *indexes)
    assert rc == 2 and not out and words in err and err.count("\n") == 1, err
    assert "give 0 to 1" in err  # the valid range, whatever was wrong
    assert (folder / "session.json").read_bytes() == before


def test_a_link_at_session_json_is_refused_and_left_as_it_was(
    two_runs: tuple[Path, Distance, Distance], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder, _, _ = two_runs
    elsewhere = tmp_path / "elsewhere.json"
    (folder / "session.json").rename(elsewhere)
    (folder / "session.json").symlink_to(elsewhere)
    before = elsewhere.read_bytes()
    rc, out, err = _run(capsys, "session", "remove-distance", str(folder), "0")
    assert rc == 2 and not out and err.count("\n") == 1 and "link" in err, err
    assert (folder / "session.json").is_symlink() and elsewhere.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere.json", "untaped"]  # no stray file


def test_removing_from_a_session_being_recorded_or_missing_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    nominal = {"r_right": 0.008, "r_left": 0.008, "wheelbase": 0.053}
    tape = Distance(0.5, 4.8, 0.05, 0.001)
    folder = tmp_path / "live"
    with Writer(folder, robot={"ticks_per_rev": 600, "nominal": nominal}) as writer:
        writer.begin_phase("identification", 0.0, {"kind": "straight"})
        for k in range(100):  # still for 1 s, 3 s straight, still again
            counts = 10 * min(max(k - 20, 0), 60)
            writer.encoder(0.05 * k, counts, counts)
        before = (folder / "session.json").read_bytes()
        rc, out, err = _run(capsys, "session", "remove-distance", str(folder), "0")
        assert rc == 2 and not out and err.count("\n") == 1
        assert "is still being recorded; remove the distance once its run has ended" in err
        assert (folder / "session.json").read_bytes() == before
    add_distances(folder, [tape])
    rc, out, _ = _run(capsys, "session", "remove-distance", str(folder), "0", "--json")
    assert rc == 0 and json.loads(out)["distances"] == [] and load(folder).distances == ()
    rc, out, err = _run(capsys, "session", "remove-distance", str(tmp_path / "nowhere"), "0")
    assert rc == 2 and not out and "is not a session folder" in err and err.count("\n") == 1
    (tmp_path / "empty").mkdir()
    rc, out, err = _run(capsys, "session", "remove-distance", str(tmp_path / "empty"), "0")
    assert rc == 2 and not out and "session.json manifest" in err and err.count("\n") == 1
    assert list((tmp_path / "empty").iterdir()) == []
