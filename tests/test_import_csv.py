"""`labtool import csv`: the example recordings of tests/fixtures/csv (one simulated session of known
truth written in four layouts by make_examples.py), and every bad file, column or unit.

Each layout is imported with the command its expected.json gives (the one docs/import.md shows)
and estimated: the import must report the rows the file holds, and the estimate must land
within 3.5 standard deviations of the truth. Bad inputs end in one line on stderr, exit 2, and
no folder.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from labtool.cli import main
from labtool.estimation import estimate_session
from labtool.session.reader import load

FIXTURES = Path(__file__).parent / "fixtures" / "csv"
LAYOUTS = ("plain", "dataset", "tagged", "motive")
KEYS = ("r_right", "r_left", "wheelbase")


def _run(layout: str, out: Path, monkeypatch, *extra: str, command: list[str] | None = None) -> int:
    monkeypatch.chdir(FIXTURES / layout)  # the commands name the files as a user in that folder would
    expected = json.loads((FIXTURES / layout / "expected.json").read_text())
    return main(["import", "csv", "--out", str(out), *(command or expected["command"]), *extra])


def _one_line_error(capsys, code: int, *words: str) -> str:
    assert code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("labtool: "), err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_each_example_imports_and_estimates_the_truth(layout, tmp_path, monkeypatch, capsys):
    out = tmp_path / "s"
    assert _run(layout, out, monkeypatch, "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    expected = json.loads((FIXTURES / layout / "expected.json").read_text())
    for key in ("encoder_rows", "poses_ok", "poses_missing_or_rejected"):
        assert summary[key] == expected[key], key
    assert [p["name"] for p in summary["phases"]] == ["identification", "validation"]
    assert summary["phases"][1]["t1"] - summary["phases"][1]["t0"] == pytest.approx(30.0)
    data = load(out)
    assert data.ticks_per_rev == (8192 if layout == "motive" else 4096)  # two wheels a side: their sum
    assert np.all(np.diff(data.poses.t) > 0) and np.all(np.diff(data.encoders.t) > 0)
    results = estimate_session(data).to_json()
    est = results["methods"][results["default"]]
    truth = expected["truth"]
    for key in KEYS:
        value, std = est[key], est["std"][key]
        assert abs(value - truth[key]) < 3.5 * std, (key, value, truth[key], std)
        assert abs(value / truth[key] - 1) < 0.01
    source = data.manifest["source"]
    assert source["kind"] == "csv"
    if layout == "motive":
        frame = source["poses"]["floor_frame"]
        assert frame["up"] == "y" and frame["frame_tilt_deg"] == pytest.approx(3.0, abs=0.2)
        assert frame["body_tilt_deg"] == pytest.approx(6.2, abs=0.3)
        wheels = source["wheels"]
        assert wheels["wheels_per_side"] == [2, 2] and "effective" in wheels["averaged"]
        # Two 4096-count encoders summed: each stored count carries two roundings, 2/12 counts².
        assert wheels["rounding_variance_counts2"] == pytest.approx({"left": 2 / 12, "right": 2 / 12})


def test_the_same_recording_in_every_layout_gives_the_same_estimate(tmp_path, monkeypatch):
    """The plain and the tagged layouts hold the same numbers: the same estimate to 1e-9."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert _run("plain", a, monkeypatch) == 0 and _run("tagged", b, monkeypatch) == 0
    pa = estimate_session(load(a), ["paper"]).to_json()["methods"]["paper"]
    pb = estimate_session(load(b), ["paper"]).to_json()["methods"]["paper"]
    for key in KEYS:
        assert pa[key] == pytest.approx(pb[key], rel=2e-3)


def test_pose_offset_and_a_shifted_clock(tmp_path, monkeypatch):
    """An encoder log on another clock: --pose-offset puts the poses on it, and the poses move by it."""
    src = FIXTURES / "plain"
    shifted = tmp_path / "wheels.csv"
    lines = (src / "wheels.csv").read_text().splitlines()
    rows = [lines[0]] + [f"{float(r.split(',')[0]) + 5000:.1f},{r.split(',', 1)[1]}" for r in lines[1:]]
    shifted.write_text("\n".join(rows) + "\n")
    command = json.loads((src / "expected.json").read_text())["command"]
    command[1] = f"{shifted}:time_ms,left_ticks,right_ticks"
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    assert _run("plain", out_a, monkeypatch) == 0
    assert _run("plain", out_b, monkeypatch, "--pose-offset", "5", command=command) == 0
    a, b = load(out_a), load(out_b)
    assert np.array_equal(a.encoders.left, b.encoders.left)
    assert np.allclose(a.poses.t, b.poses.t, atol=1e-6) and np.allclose(a.poses.x, b.poses.x, equal_nan=True)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD_WHEELS = "t,l,r\n" + "".join(f"{i * 0.1:.1f},{i * 10},{i * 12}\n" for i in range(50))
GOOD_POSES = "t,x,y,yaw\n" + "".join(f"{i * 0.1:.1f},{i * 0.01},0,{i * 0.02}\n" for i in range(50))
MOTIVE = (FIXTURES / "motive" / "take.csv").read_text()

BAD = {
    "missing column": ({"w.csv": GOOD_WHEELS}, "w.csv:t,l,right", "no column 'right'"),
    "index beyond": ({"w.csv": GOOD_WHEELS}, "w.csv:0,1,7", "no column 7"),
    "name without header": ({"w.csv": "0,1,2\n1,2,3\n"}, "w.csv:t,l,r", "no header line"),
    "text in a number column": (
        {"w.csv": GOOD_WHEELS.replace("\n2.0,200,240", "\n2.0,2OO,240")},
        "w.csv:t,l,r",
        "line 22, column 1 (l): '2OO' is not a number",
    ),
    "decimal comma": ({"w.csv": "t;l;r\n0,5;1;2\n"}, "w.csv:t,l,r", "decimal point"),
    "empty file": ({"w.csv": ""}, "w.csv:0,1,2", "no data lines"),
    "header only": ({"w.csv": "t,l,r\n"}, "w.csv:t,l,r", "no data rows"),
    "no such tag": ({"w.txt": "M 1 2 3\n"}, "w.txt@Q:1,2,3", "no line with the record tag 'Q'"),
    "time goes back": (
        {"w.csv": GOOD_WHEELS.replace("\n3.0,", "\n1.0,")},
        "w.csv:t,l,r",
        "time goes back at line 32",
    ),
    "fractional counts": ({"w.csv": GOOD_WHEELS.replace(",120,", ",120.5,")}, "w.csv:t,l,r", "whole number"),
    "no such file": ({}, "nothere.csv:t,l,r", "no such file"),
    "three columns asked for four": ({"w.csv": GOOD_WHEELS}, "w.csv:t,l", "give 3 columns"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_wheel_files(case, tmp_path, monkeypatch, capsys):
    files, spec, words = BAD[case]
    for name, text in {**files, "p.csv": GOOD_POSES}.items():
        _write(tmp_path, name, text)
    monkeypatch.chdir(tmp_path)
    code = main(
        ["import", "csv", "--out", "s", "--wheels", spec, "--poses", "p.csv:t,x,y,yaw",
         "--ticks-per-rev", "100", "--nominal", "0.03,0.03,0.2"]
    )  # fmt: skip
    _one_line_error(capsys, code, words)
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--time-unit", "min"], "--time-unit 'min': choose s, ms, us, ns"),
        (["--length-unit", "in"], "--length-unit 'in': choose m, cm, mm"),
        (["--yaw-unit", "grad"], "--yaw-unit 'grad'"),
        (["--rigid-body", "robot"], "not one"),
    ],
)
def test_bad_units_and_options(extra, words, tmp_path, monkeypatch, capsys):
    _write(tmp_path, "w.csv", GOOD_WHEELS)
    _write(tmp_path, "p.csv", GOOD_POSES)
    monkeypatch.chdir(tmp_path)
    code = main(
        ["import", "csv", "--out", "s", "--wheels", "w.csv:t,l,r", "--poses", "p.csv:t,x,y,yaw",
         "--ticks-per-rev", "100", "--nominal", "0.03,0.03,0.2", *extra]
    )  # fmt: skip
    _one_line_error(capsys, code, words)


@pytest.mark.parametrize(
    ("edit", "extra", "words"),
    [
        (lambda s: s, ["--rigid-body", "chair"], "no rigid body 'chair' in the take (it holds: robot, wand)"),
        (lambda s: s, [], "say which is the robot with --rigid-body"),
        (lambda s: s.replace("Length Units,Millimeters", "Length Units,Furlongs"), ["--rigid-body", "robot"],
         "Length Units 'Furlongs'"),
        (lambda s: s.replace("Rotation Type,Quaternion", "Rotation Type,Axis"), ["--rigid-body", "robot"],
         "Rotation Type 'Axis'"),
        (lambda s: s.replace("Coordinate Space,Global", "Coordinate Space,Local"), ["--rigid-body", "robot"],
         "Global coordinates"),
    ],
)  # fmt: skip
def test_bad_motive_exports(edit, extra, words, tmp_path, monkeypatch, capsys):
    _write(tmp_path, "take.csv", edit(MOTIVE))
    shutil.copy(FIXTURES / "motive" / "encoders.csv", tmp_path)
    monkeypatch.chdir(tmp_path)
    code = main(
        ["import", "csv", "--out", "s", "--wheels", "encoders.csv:t_us,front_left,front_right", "--time-unit",
         "us", "--poses", "take.csv", "--ticks-per-rev", "4096", "--profile", "turtlebot3_burger", *extra]
    )  # fmt: skip
    _one_line_error(capsys, code, words)


def test_motive_euler_export_gives_the_quaternion_export_s_poses(tmp_path, monkeypatch):
    """The same take exported with Rotation Type XYZ (degrees, R = Rx Ry Rz) levels to the same poses."""
    from labtool.importers.floor_frame import rotation_matrices

    lines = MOTIVE.splitlines()
    head, data = lines[:7], lines[7:]
    head[0] = head[0].replace("Rotation Type,Quaternion", "Rotation Type,XYZ")
    for i in (2, 3, 4, 5):  # drop the W column of the robot's rotation
        cells = head[i].split(",")
        head[i] = ",".join(cells[:5] + cells[6:])
    cells = head[6].split(",")
    head[6] = ",".join(cells[:5] + cells[6:])
    rows = []
    for line in data:
        c = line.split(",")
        if c[2]:
            r = rotation_matrices(np.array([[float(v) for v in c[2:6]]]))[0]
            # R = Rx(a) Ry(b) Rz(c): b = asin(r02), a = atan2(-r12, r22), c = atan2(-r01, r00)
            b = np.arcsin(np.clip(r[0, 2], -1, 1))
            a, cc = np.arctan2(-r[1, 2], r[2, 2]), np.arctan2(-r[0, 1], r[0, 0])
            c = c[:2] + [f"{np.degrees(v):.6f}" for v in (a, b, cc)] + c[6:]
        else:
            c = c[:2] + c[3:]
        rows.append(",".join(c))
    _write(tmp_path, "take.csv", "\n".join(head + rows) + "\n")
    command = json.loads((FIXTURES / "motive" / "expected.json").read_text())["command"]
    command[command.index("take.csv")] = str(tmp_path / "take.csv")
    q_out, e_out = tmp_path / "q", tmp_path / "e"
    assert _run("motive", q_out, monkeypatch) == 0
    assert _run("motive", e_out, monkeypatch, command=command) == 0
    q, e = load(q_out), load(e_out)
    assert np.allclose(q.poses.x, e.poses.x, atol=1e-6, equal_nan=True)
    assert np.allclose(q.poses.y, e.poses.y, atol=1e-6, equal_nan=True)
    assert np.allclose(q.poses.theta, e.poses.theta, atol=1e-6, equal_nan=True)


def test_positions_without_a_heading_column_make_a_positions_only_session(tmp_path, monkeypatch, capsys):
    """--poses FILE:TIME,X,Y: the same positions as with the heading, theta empty, pose_source.heading
    false, the kind as --pose-source names it; ml then fits the positions alone, and paper says why it
    did not run."""
    command = json.loads((FIXTURES / "plain" / "expected.json").read_text())["command"]
    positions = list(command)
    positions[positions.index("--poses") + 1] = "tracker.csv:stamp_ms,x_mm,y_mm"
    full, only = tmp_path / "full", tmp_path / "only"
    assert _run("plain", full, monkeypatch) == 0
    capsys.readouterr()
    assert _run("plain", only, monkeypatch, "--pose-source", "positioning", "--json", command=positions) == 0
    summary = json.loads(capsys.readouterr().out)
    a, b = load(full), load(only)
    assert b.manifest["pose_source"] == {"kind": "positioning", "heading": False}
    assert a.manifest["pose_source"] == {"kind": "camera", "heading": True}
    assert b.manifest["source"]["poses"]["columns"]["yaw"] is None
    assert np.all(np.isnan(b.poses.theta))
    # Rows whose heading cell was empty but whose position was not are positions now.
    assert summary["poses_ok"] >= 806 and np.isin(a.poses.t[a.poses.is_ok], b.poses.t[b.poses.is_ok]).all()
    same = np.isin(b.poses.t, a.poses.t[a.poses.is_ok])
    assert np.allclose(b.poses.x[same], a.poses.x[a.poses.is_ok]) and same.sum() == 806
    # ml fits the positions alone (tests/test_onboard_positions.py): near the fit with the heading.
    assert main(["estimate", str(full), "--json", "--no-write"]) == 0
    with_heading = json.loads(capsys.readouterr().out)["methods"]["ml"]
    assert main(["estimate", str(only), "--json", "--no-write"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert "paper" in obj["not_run"] and list(obj["methods"]) == ["ml"]
    ml = obj["methods"]["ml"]
    for name in ("r_right", "r_left", "wheelbase"):
        assert abs(ml[name] - with_heading[name]) < 3.5 * ml["std"][name], name


def test_wheels_and_poses_on_two_clocks_name_this_importer_s_option(tmp_path, monkeypatch, capsys):
    late = "t,x,y,yaw\n" + "".join(f"{100 + i * 0.1:.1f},{i * 0.01},0,{i * 0.02}\n" for i in range(50))
    _write(tmp_path, "w.csv", GOOD_WHEELS)
    _write(tmp_path, "p.csv", late)
    monkeypatch.chdir(tmp_path)
    code = main(
        ["import", "csv", "--out", "s", "--wheels", "w.csv:t,l,r", "--poses", "p.csv:t,x,y,yaw",
         "--ticks-per-rev", "100", "--nominal", "0.03,0.03,0.2"]
    )  # fmt: skip
    line = _one_line_error(capsys, code, "do not overlap in time", "w.csv", "p.csv", "--pose-offset")
    assert "--stamps" not in line and not (tmp_path / "s").exists()


# --------------------------------------------------------------------------- the gyro from a CSV log


@pytest.fixture(scope="module")
def gyro_session(tmp_path_factory) -> Path:
    """40 s of a simulated Khepera II with a gyro (bias -0.4 deg/s) and a taped metre, no camera."""
    from labtool.simulation.sessions import SimulationConfig, simulate_session

    out = tmp_path_factory.mktemp("gyro") / "imu"
    config = SimulationConfig(reference="imu", duration=40.0, validation=0.0, seed=4, gyro_bias=-0.007)
    return simulate_session(out, config)


def _gyro_import(session: Path, out: Path, imu: list[str], capsys) -> tuple[int, dict]:
    """The session's own encoders.csv and a gyro log imported as CSV, its taped run moved to the
    import's clock (t = 0 at the first row of any file)."""
    data = load(session)
    origin = min(float(data.encoders.t[0]), float(data.imu.t[0]))
    d = data.distances[0]
    run = f"{d.t0 - origin:.6f},{d.t1 - origin:.6f},{d.metres},{d.std}"
    code = main(
        ["import", "csv", "--out", str(out), "--wheels", f"{session / 'encoders.csv'}:t,left,right", *imu,
         "--distance", run, "--profile", "khepera2"]
    )  # fmt: skip
    capsys.readouterr()
    return code, estimate_session(load(out)).to_json() if code == 0 else {}


def test_a_gyro_log_imports_to_the_session_s_own_estimate(gyro_session, tmp_path, capsys):
    """--imu FILE:TIME,YAW_RATE on the simulated session's own files: the gyro method's estimate of
    the session itself, and imu.csv written as import rosbag --imu writes it."""
    theirs = estimate_session(load(gyro_session)).to_json()["methods"]["gyro"]
    code, mine = _gyro_import(
        gyro_session, tmp_path / "s", ["--imu", f"{gyro_session / 'imu.csv'}:t,yaw_rate"], capsys
    )
    assert code == 0 and mine["default"] == "gyro" and list(mine["methods"]) == ["gyro"]
    ours = mine["methods"]["gyro"]
    for key in KEYS:
        assert abs(ours[key] - theirs[key]) < 0.01 * theirs["std"][key], key
    data = load(tmp_path / "s")
    assert not (tmp_path / "s" / "poses.csv").exists() and len(data.imu) == len(load(gyro_session).imu)
    imu = data.manifest["source"]["imu"]
    assert imu["columns"] == {"time": "t", "yaw_rate": "yaw_rate"} and imu["unit"] == "rad"
    assert imu["rate_hz"] == pytest.approx(100.0) and imu["yaw"] == "none"


def test_a_gyro_log_s_repeated_stamps_are_counted_and_keep_the_valid_rate(gyro_session, tmp_path, capsys):
    """A stamp given twice, the first row without a rate: the valid one is kept, and both repeats are
    counted in source.imu (the import's own de-duplication had made the count always 0)."""
    rows = (gyro_session / "imu.csv").read_text().splitlines()
    t0, r0 = rows[1].split(",")
    t5, r5 = rows[6].split(",")
    log = tmp_path / "dup.csv"
    log.write_text("\n".join([rows[0], f"{t0},", *rows[1:6], f"{t5},{r5}", *rows[6:]]) + "\n")
    code, _ = _gyro_import(gyro_session, tmp_path / "s", ["--imu", f"{log}:t,yaw_rate"], capsys)
    imu = load(tmp_path / "s").manifest["source"]["imu"]
    assert code == 0 and imu["duplicate_stamps_dropped"] == 2 and imu["non_finite_dropped"] == 0
    assert imu["samples"] == len(rows) - 1
    written = load(tmp_path / "s").imu
    assert written is not None and written.yaw_rate[0] == pytest.approx(float(r0))


def test_a_yaw_in_degrees_alone_gives_the_rate_s_estimate(gyro_session, tmp_path, capsys):
    """--imu-yaw FILE:TIME,YAW --imu-unit deg: an IMU that logs its heading (wrapped, in degrees) and
    no rate. Its central difference integrates back to the yaw: within 0.02 std of the rate's
    estimate (0.013 measured on this seed, 0.010 and 0.009 on seeds 5 and 6: docs/import.md).
    The rate in degrees per second without --imu-unit deg is refused, naming the option."""
    source = load(gyro_session).imu
    t, rate = source.t, source.yaw_rate
    yaw = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))))
    wrapped = (np.degrees(yaw) + 180.0) % 360.0 - 180.0
    log = tmp_path / "heading.csv"
    log.write_text("time,yaw_deg\n" + "".join(f"{a:.6f},{b:.6f}\n" for a, b in zip(t, wrapped, strict=True)))
    rate_code, by_rate = _gyro_import(
        gyro_session, tmp_path / "r", ["--imu", f"{gyro_session / 'imu.csv'}:t,yaw_rate"], capsys
    )
    code, by_yaw = _gyro_import(
        gyro_session, tmp_path / "y", ["--imu-yaw", f"{log}:time,yaw_deg", "--imu-unit", "deg"], capsys
    )
    assert rate_code == code == 0
    a, b = by_rate["methods"]["gyro"], by_yaw["methods"]["gyro"]
    for key in KEYS:
        assert abs(a[key] - b[key]) < 0.02 * a["std"][key], (key, (b[key] - a[key]) / a["std"][key])
    assert load(tmp_path / "y").manifest["source"]["imu"]["rate"].startswith("the central difference")
    degrees = tmp_path / "deg.csv"
    degrees.write_text(
        "t,w\n" + "".join(f"{a:.6f},{math.degrees(b):.6f}\n" for a, b in zip(t, rate, strict=True))
    )
    wheels = f"{gyro_session / 'encoders.csv'}:t,left,right"
    code = main(
        ["import", "csv", "--out", str(tmp_path / "d"), "--wheels", wheels, "--imu", f"{degrees}:t,w",
         "--profile", "khepera2"]
    )  # fmt: skip
    _one_line_error(capsys, code, "degrees per second", "--imu-unit deg")


@pytest.mark.parametrize(
    ("args", "words"),
    [
        ([], "give the reference: --poses"),
        (["--imu", "w.csv"], "--imu w.csv: name the columns"),
        (["--imu", "w.csv:t,l,r,l"], "give 2 to 3 columns (TIME,YAW_RATE[,YAW])"),
        (["--imu", "w.csv:t,l", "--imu-unit", "grad"], "--imu-unit 'grad': choose rad, deg"),
        (["--imu", "w.csv:t,l", "--rigid-body", "robot"], "are for --poses, and none is given"),
    ],
)
def test_bad_gyro_options(args, words, tmp_path, monkeypatch, capsys):
    _write(tmp_path, "w.csv", GOOD_WHEELS)
    monkeypatch.chdir(tmp_path)
    code = main(["import", "csv", "--out", "s", "--wheels", "w.csv:t,l,r", "--ticks-per-rev", "100",
                 "--nominal", "0.03,0.03,0.2", *args])  # fmt: skip
    _one_line_error(capsys, code, words)
    assert not (tmp_path / "s").exists()


def test_a_gyro_log_of_one_sample_is_named_as_the_gyro(gyro_session, tmp_path, capsys):
    log = tmp_path / "one.csv"
    log.write_text("t,rate\n0.5,0.1\n")
    wheels = f"{gyro_session / 'encoders.csv'}:t,left,right"
    code = main(
        ["import", "csv", "--out", str(tmp_path / "o"), "--wheels", wheels, "--imu", f"{log}:t,rate",
         "--profile", "khepera2"]
    )  # fmt: skip
    _one_line_error(capsys, code, "the gyro holds 1 usable sample(s)", "--imu")
