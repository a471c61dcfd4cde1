"""Replay (re-estimation, re-tracking through a new calibration) and the report / CSV exports."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from labtool.capture.rig import RigSpec, sim_pinhole
from labtool.capture.run import RunRequest
from labtool.capture.run import run_session as run_lab_session
from labtool.cli import main
from labtool.kinematics.profiles import load_profile
from labtool.planning.choice import phase_plans
from labtool.session.reader import load
from labtool.vision.camera_model import CameraModel

PROFILE = load_profile("khepera2")


@pytest.fixture(scope="module")
def run_session(tmp_path_factory) -> Path:
    """A real fast run (driver, tracker) with identification and validation, recorded with LED pixels."""
    folder = tmp_path_factory.mktemp("replay") / "run"
    plans = phase_plans(
        PROFILE,
        path="generic",
        duration=12.0,
        validation_path="figure8",
        validation=6.0,
        seed=4,
        shape={"radius": 0.07, "bound": 0.3},  # one 11 s figure of eight
    )
    request = RunRequest(
        plans=plans,
        profile=PROFILE,
        rig=RigSpec(seed=4, image_size=(640, 480)),
        component="test",
        out=folder,
    )
    outcome = run_lab_session(request)
    assert outcome.status == "complete", outcome.reason
    return folder


def _copy(src: Path, tmp_path: Path, name: str = "s") -> Path:
    dst = tmp_path / name
    shutil.copytree(src, dst)
    for derived in ("results.json", "report.html"):
        (dst / derived).unlink(missing_ok=True)
    return dst


def _json_out(capsys, *args: str) -> dict:
    assert main([*args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_replay_reestimates_and_leaves_the_session_as_it_was(run_session, tmp_path, capsys):
    folder = _copy(run_session, tmp_path)
    est = _json_out(capsys, "estimate", str(folder))  # the estimate of record: results.json
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert "results.json" in before
    rep = _json_out(capsys, "replay", str(folder))
    assert rep["replay"] == {"retracked": False}
    for k in ("r_right", "r_left", "wheelbase"):
        assert rep["methods"]["ml"][k] == pytest.approx(est["methods"]["ml"][k], rel=1e-12)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # results.json included


def test_retrack_with_the_same_calibration_reproduces_the_poses(run_session, tmp_path, capsys):
    folder = _copy(run_session, tmp_path)
    est = _json_out(capsys, "estimate", str(folder))
    rep = _json_out(capsys, "replay", str(folder), "--retrack")
    assert rep["replay"]["retracked"] and rep["replay"]["source"] == "pixels"
    assert rep["replay"]["poses_ok_after"] == rep["replay"]["poses_ok_before"]
    for k in ("r_right", "r_left", "wheelbase"):
        assert rep["methods"]["ml"][k] == pytest.approx(est["methods"]["ml"][k], rel=1e-5)


def test_retrack_through_a_new_calibration_moves_the_radii_by_its_scale(run_session, tmp_path, capsys):
    """A camera 1 % further away (focal length 1 % longer) sees every length 1 % shorter... and back."""
    folder = _copy(run_session, tmp_path)
    est = _json_out(capsys, "estimate", str(folder))
    camera = CameraModel.load(folder / "camera.json")
    d = camera.to_dict()
    centre = camera.camera_centre()
    # Raise the camera by 1 % of its height above the marker: the same pixels now map 1 % larger.
    height = camera.marker_height
    raised = centre + np.array([0.0, 0.0, 0.01 * (centre[2] - height)])
    d["t"] = (-(np.asarray(d["R"]) @ raised)).tolist()
    new = tmp_path / "new-camera.json"
    new.write_text(json.dumps(d))
    rep = _json_out(capsys, "replay", str(folder), "--retrack", "--calibration", str(new))
    ratio = rep["methods"]["ml"]["r_right"] / est["methods"]["ml"]["r_right"]
    assert ratio == pytest.approx(1.01, abs=0.002)
    assert rep["replay"]["calibration"] == str(new)


def test_retrack_from_the_stored_video(run_session, tmp_path, capsys):
    """Without pixel columns, the video (with frames.csv) is tracked again through the calibration.

    MJPG (lossy, but fast to write) is what a webcam recording usually is.
    """
    folder = _copy(run_session, tmp_path)
    data = load(folder)
    # Render the video the camera would have stored, at the recorded poses.
    from drivers.sim.camera import SimCamera

    cam = SimCamera(sim_pinhole((640, 480)), lambda t: (0.0, 0.0, 0.0), seed=1)
    t, x, y, theta = data.poses.ok()
    writer = cv2.VideoWriter(str(folder / "video.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 20, (640, 480))
    assert writer.isOpened()
    with open(folder / "frames.csv", "w") as fh:
        fh.write("frame,t\n")
        for i in range(t.size):
            writer.write(cam.render((float(x[i]), float(y[i]), float(theta[i]))))
            fh.write(f"{i},{t[i]:.6f}\n")
    writer.release()
    lines = (folder / "poses.csv").read_text().splitlines()
    (folder / "poses.csv").write_text("\n".join(",".join(line.split(",")[:5]) for line in lines) + "\n")
    rep = _json_out(capsys, "replay", str(folder), "--retrack")
    assert rep["replay"]["source"] == "video"
    assert rep["replay"]["poses_ok_after"] >= 0.98 * t.size
    est = _json_out(capsys, "estimate", str(_copy(run_session, tmp_path, "orig")))
    # The MJPG re-track's errors are smooth over the image (serially correlated), so ml is fitted in
    # windows with an honest uncertainty: the two must agree within it.
    for k in ("r_right", "r_left", "wheelbase"):
        again, first = rep["methods"]["ml"][k], est["methods"]["ml"][k]
        assert abs(again - first) <= 3 * rep["methods"]["ml"]["std"][k]
        assert again == pytest.approx(first, rel=5e-3)


def test_retrack_needs_pixels_or_video(foreign_session, tmp_path, capsys):
    folder = _copy(foreign_session, tmp_path)
    assert main(["replay", str(folder), "--retrack", "--calibration", str(folder / "none.json")]) == 2
    assert "none.json" in capsys.readouterr().err
    assert main(["replay", str(folder), "--retrack"]) == 2
    err = capsys.readouterr().err
    assert "camera.json" in err and err.count("\n") == 1


def test_report_is_a_self_contained_html_with_the_figures(run_session, tmp_path, capsys):
    folder = _copy(run_session, tmp_path)
    assert main(["export", str(folder), "--format", "report"]) == 0
    path = Path(capsys.readouterr().out.strip())
    assert path == folder / "report.html"
    html = path.read_text()
    assert html.count("data:image/png;base64,") == 3  # trajectory, convergence (Fig. 4), validation (Fig. 10)
    assert "Fig. 4" in html and "Fig. 10" in html
    assert "95 % interval" in html and "Cramér–Rao bound" in html
    assert "<script" not in html and "http" not in html.split("<body>")[1]  # nothing to fetch


def test_csv_export_tables_match_the_estimate(run_session, tmp_path, capsys):
    folder = _copy(run_session, tmp_path)
    est = _json_out(capsys, "estimate", str(folder))
    assert main(["export", str(folder), "--format", "csv", "--out", str(tmp_path / "xl")]) == 0
    with open(tmp_path / "xl" / "parameters.csv") as fh:
        rows = {r["method"]: r for r in csv.DictReader(fh)}
    assert float(rows["ml"]["r_right_m"]) == pytest.approx(est["methods"]["ml"]["r_right"], rel=1e-9)
    assert float(rows["nominal"]["wheelbase_m"]) == 0.053
    assert float(rows["ml"]["validation_pos_max_m"]) < float(rows["nominal"]["validation_pos_max_m"])
    with open(tmp_path / "xl" / "trajectory.csv") as fh:
        traj = list(csv.DictReader(fh))
    assert {r["phase"] for r in traj} == {"identification", "validation"}
    last = [r for r in traj if r["phase"] == "validation"][-1]
    err_ml = np.hypot(
        float(last["x_ml"]) - float(last["x_camera"]), float(last["y_ml"]) - float(last["y_camera"])
    )
    err_nom = np.hypot(
        float(last["x_nominal"]) - float(last["x_camera"]), float(last["y_nominal"]) - float(last["y_camera"])
    )
    assert err_ml < err_nom / 5
