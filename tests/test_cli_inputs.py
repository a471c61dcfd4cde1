"""Every option that takes a file or a number, given what an operator may type: one sentence, exit 2.

A binary file, a folder, a missing file, a FIFO (which must not block), a number out of range
or not a number: each ends in one line on stderr naming the option or the file, and the exit
code of docs/cli.md -- never a traceback. Also: a bad choice in one line with the valid ones,
lengths with their unit, and the real robot's port blamed before the camera.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from labtool.cli import main
from labtool.simulation.sessions import SimulationConfig, simulate_session


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("labtool: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("inputs") / "20261213T101500Z-generic"
    return simulate_session(folder, SimulationConfig(duration=20, validation=10, seed=3))


def not_the_file(kind: str, folder: Path, *, image: bool) -> Path:
    """Something named like the file an option wants (an image, or a text file), that is not one."""
    path = folder / ("floor.png" if image else "camera.json")
    if kind == "binary":
        if image:  # bytes that no decoder takes
            path.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)))
        else:  # an image given where text is wanted: fig0.png as the camera profile
            path = folder / "fig0.png"
            cv2.imwrite(str(path), (np.random.default_rng(0).random((60, 80)) * 255).astype(np.uint8))
    elif kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)  # nobody ever writes to it: a read would wait for ever
    else:
        path = path.with_name("missing-" + path.name)
    return path


FILE_KINDS = {
    "binary": ("not UTF-8 text", "not an image OpenCV can decode"),
    "folder": ("is a folder", "no images in this folder"),
    "fifo": ("is a named pipe",),
    "missing": ("no such",),
}
FILE_OPTIONS = {  # the command line, with BAD where the file goes; the options that want an image
    "camera floor --camera": "camera floor GOOD.png --camera BAD --board 9x6 --square 0.06 --out OUT.json",
    "camera floor --points": "camera floor GOOD.png --camera CAMERA.json --points BAD --out OUT.json",
    "plan --calibration": "plan --calibration BAD",
    "run --calibration": "run --calibration BAD --duration 2 --validation 0 --out OUT",
    "replay --retrack --calibration": "replay SESSION --retrack --calibration BAD",
    "camera calibrate": "camera calibrate BAD --board 9x6 --square 0.025 --out OUT.json",
    "camera floor (image)": "camera floor BAD --camera CAMERA.json --board 9x6 --square 0.06 --out OUT.json",
}
IMAGE_OPTIONS = ("camera calibrate", "camera floor (image)")


@pytest.mark.timeout(30)
@pytest.mark.parametrize("kind", FILE_KINDS)
@pytest.mark.parametrize("option", FILE_OPTIONS)
def test_a_file_option_given_something_else_says_so_in_one_sentence(tmp_path, capsys, session, option, kind):
    from labtool.vision.camera_model import CameraModel

    bad = not_the_file(kind, tmp_path, image=option in IMAGE_OPTIONS)
    cv2.imwrite(str(tmp_path / "GOOD.png"), np.full((48, 64), 128, np.uint8))
    K = [[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]]
    CameraModel(image_size=(64, 48), K=np.array(K), dist=np.zeros(5)).save(tmp_path / "CAMERA.json")
    words = {"BAD": str(bad), "SESSION": str(session)}
    args = [words.get(w, str(tmp_path / w) if w.isupper() or w[:3].isupper() else w)
            for w in FILE_OPTIONS[option].split()]
    rc, _, err = run(capsys, *args)
    line = one_line(err)
    assert rc == 2, line
    assert bad.name in line and any(said in line for said in FILE_KINDS[kind]), line


NUMBERS = [
    (["run", "--seed", "-1"], "the seed is a whole number from 0"),
    (["run", "--slip", "-1"], "--slip -1: give a number from 0 to 0.1"),
    (["run", "--slip", "nan"], "--slip nan: give a number"),
    (["run", "--fault-rate", "7"], "--fault-rate 7: give a number from 0 to 1"),
    (["run", "--baud", "12345"], "--baud 12345: the Khepera II runs at one of 9600"),
    (["run", "--horizon", "0"], "--horizon 0: give a number above 0"),
    (["run", "--marker-timeout", "inf"], "--marker-timeout inf"),
    (["run", "--image-size", "99999999x999999999"], "--image-size 99999999x999999999"),
    (["run", "--image-size", "big"], "is not WIDTHxHEIGHT"),
    (["run", "--duration", "nan"], "the duration must be at least 1 s"),
    (["run", "--speed", "x"], "invalid float value: 'x'"),
    (["simulate", "--out", "X", "--seed", "-3"], "the seed is a whole number from 0"),
    (["simulate", "--out", "X", "--slip", "nan"], "--slip nan"),
    (["simulate", "--out", "X", "--missing", "2"], "--missing 2"),
    (["simulate", "--out", "X", "--encoder-period", "0"], "--encoder-period 0"),
    (["simulate", "--out", "X", "--camera-period", "1e9"], "--camera-period 1e9"),
    (["mock-robot", "--seed", "-5"], "--seed -5: give a seed"),
    (["mock-robot", "--tcp", "99999"], "--tcp 99999"),
    (["mock-robot", "--latency", "nan"], "--latency nan"),
    (["mock-robot", "--baud", "9601"], "--baud 9601"),
    (["ports", "--check", "/dev/null", "--baud", "3"], "--baud 3"),
    (["plan", "--start", "1e400,0,0"], "--start '1e400,0,0' needs 3"),
    (["plan", "--noise", "x"], "--noise 'x' needs 2"),
    (["plan", "--noise", "0,1.5"], "the position noise must be above 0 (a camera without noise"),
    (["plan", "--noise", "0,1.5", "--reference", "positions"], "the position noise must be above 0"),
    (["plan", "--noise", "0.002,0"], "the heading noise must be above 0"),
    (["camera", "capture", "--camera", "sim", "--out", "X", "--count", "0"], "--count 0"),
    (["camera", "capture", "--camera", "sim", "--out", "X", "--interval", "-1"], "--interval -1"),
    (["camera", "capture", "--camera", "sim", "--out", "X", "--square", "nan"], "--square nan"),
    (["camera", "capture", "--camera", "sim", "--out", "X", "--board", "900x6"], "at most 100 inner corners"),
    (["camera", "floor", "a.png", "--camera", "c.json", "--board", "9x6", "--square", "0.06",
      "--marker-height", "nan", "--out", "o.json"], "--marker-height nan"),
    (["validate", "S", "--params", "7.95,8.03,54.2"], "a number without a unit is in metres"),
    (["simulate", "--out", "X", "--true", "7.95,8.03,54.2"], "for millimetres write the unit: 7.95mm"),
    (["run", "--true", "0.1,0.1,0.1"], "--true 0.1,0.1,0.1: r_right 0.1 m is more than 50% off"),
    (["mock-robot", "--true", "1,1,x"], "is not R_RIGHT,R_LEFT,WHEELBASE"),
]


@pytest.mark.timeout(30)
@pytest.mark.parametrize(("args", "said"), NUMBERS, ids=[" ".join(a) for a, _ in NUMBERS])
def test_a_number_out_of_range_or_not_a_number_is_one_sentence(tmp_path, capsys, session, args, said):
    args = [str(session) if a == "S" else str(tmp_path / a) if a in ("X",) else a for a in args]
    rc, _, err = run(capsys, *args)
    line = one_line(err)
    assert rc == 2 and said in line, line


def test_a_bad_choice_is_one_line_with_the_valid_choices(capsys):
    rc, out, err = run(capsys, "run", "--path", "figure9")
    line = one_line(err)
    assert rc == 2 and out == ""
    assert "invalid choice: 'figure9'" in line and "'figure8'" in line and "'spin-and-line'" in line
    assert "labtool run --help" in line
    rc, _, err = run(capsys, "camera", "floor")
    assert rc == 2 and "the following arguments are required: image, --camera, --out" in one_line(err)


def test_lengths_take_a_unit_and_give_what_metres_give(session, capsys):
    rc, metres, _ = run(capsys, "validate", str(session), "--params", "0.00795,0.00803,0.0542", "--json")
    assert rc == 0
    rc, millimetres, _ = run(capsys, "validate", str(session), "--params", "7.95mm,8.03mm,0.542cm", "--json")
    assert rc == 2  # 0.542 cm is a tenth of the wheelbase
    rc, millimetres, _ = run(capsys, "validate", str(session), "--params", "7.95mm,8.03mm,5.42cm", "--json")
    assert rc == 0
    assert json.loads(millimetres) == json.loads(metres)
    assert json.loads(metres)["params"] == {"r_right": 0.00795, "r_left": 0.00803, "wheelbase": 0.0542}


def test_simulate_takes_the_true_parameters_in_millimetres(tmp_path, capsys):
    rc, _, _ = run(capsys, "simulate", "--out", str(tmp_path / "s"), "--duration", "2", "--validation", "0",
                   "--true", "7.9mm,8.1mm,54mm")
    assert rc == 0
    manifest = json.loads((tmp_path / "s" / "session.json").read_text())
    assert manifest["simulation"]["true"] == {"r_right": 0.0079, "r_left": 0.0081, "wheelbase": 0.054}


@pytest.mark.timeout(30)
def test_a_real_robot_port_that_does_not_exist_is_blamed_before_the_camera(tmp_path, capsys):
    rc, _, err = run(capsys, "run", "--robot", str(tmp_path / "ttyNOPE"), "--out", str(tmp_path / "s"))
    line = one_line(err)
    assert rc == 3 and "ttyNOPE" in line and "port" in line and "camera" not in line
    assert not (tmp_path / "s").exists()


@pytest.mark.timeout(60)
def test_a_real_robot_with_the_simulated_camera_is_told_to_name_its_camera(tmp_path, capsys):
    """`mock-robot --pty` is a robot on a port, as a real one: its firmware takes C, the camera is missing."""
    import subprocess
    import sys

    server = subprocess.Popen(
        [sys.executable, "-m", "labtool", "mock-robot", "--pty"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        device = server.stdout.readline().strip()
        rc, _, err = run(capsys, "run", "--robot", device, "--out", str(tmp_path / "s"))
    finally:
        server.terminate()
        server.wait(timeout=10)
    line = one_line(err)
    assert rc == 2 and f"{device} answers (K-Team Khepera II" in line and "--camera" in line


@pytest.mark.timeout(60)
def test_the_cli_calibration_procedure_runs_on_the_simulated_camera(tmp_path, capsys):
    """capture -> calibrate -> capture the floor -> floor -> a run that tracks with that calibration."""
    views, floor, camera = tmp_path / "views", tmp_path / "floor", tmp_path / "camera.json"
    # Four views: the least `camera calibrate` takes is three; four put fx within 2 px of the truth.
    rc, out, _ = run(capsys, "camera", "capture", "--camera", "sim", "--out", str(views), "--count", "3")
    assert rc == 0 and len(out.split()) == 3 and len(list(views.glob("view-*.png"))) == 3
    rc, out, _ = run(capsys, "camera", "capture", "--camera", "sim", "--out", str(views), "--count", "1")
    assert out.split() == [str(views / "view-003.png")]  # never overwrites
    assert len(list(views.glob("view-*.png"))) == 4
    rc, out, _ = run(capsys, "camera", "calibrate", str(views), "--board", "9x6", "--square", "0.025",
                     "--out", str(camera), "--json")
    report = json.loads(out)
    assert rc == 0 and report["rms_px"] < 0.3 and abs(report["K"][0][0] - 1100.0) < 10  # sim_pinhole's f
    rc, out, _ = run(capsys, "camera", "capture", "--camera", "sim", "--floor", "--out", str(floor))
    assert rc == 0 and out.split() == [str(floor / "floor-000.png")]
    rc, out, _ = run(capsys, "camera", "floor", str(floor / "floor-000.png"), "--camera", str(camera),
                     "--board", "9x6", "--square", "0.06", "--marker-height", "0.035", "--out", str(camera),
                     "--json")
    assert rc == 0 and json.loads(out)["floor_error_m"] < 0.002
    rc, _, err = run(capsys, "run", "--calibration", str(camera), "--duration", "2", "--validation", "0",
                     "--out", str(tmp_path / "s"), "--json")
    assert rc in (0, 5), err  # 2 s may not identify everything; the run itself must go through
    manifest = json.loads((tmp_path / "s" / "session.json").read_text())
    assert manifest["status"] == "complete" and manifest["camera"]["calibration"] == str(camera)


def test_capture_from_an_image_folder_copies_its_frames(tmp_path, capsys):
    source = tmp_path / "source"
    source.mkdir()
    for k in range(3):
        cv2.imwrite(str(source / f"img{k}.png"), np.full((48, 64, 3), 40 * k, np.uint8))
    rc, out, err = run(capsys, "camera", "capture", "--camera", str(source), "--out", str(tmp_path / "o"),
                       "--count", "5")
    assert rc == 0 and len(out.split()) == 3 and "has no more frames" in err
    assert [int(cv2.imread(p)[0, 0, 0]) for p in out.split()] == [0, 40, 80]
