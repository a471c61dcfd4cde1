"""ROS parameter exports: what a user pastes into diff_drive_controller, ROS 1 and ROS 2.

The multipliers must give back the estimate when the controller applies them (read back with
the same reader `import rosbag --from-yaml` uses); the covariances must carry the slip that a
simulated robot with known slip really had.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from ruamel.yaml import YAML

from labtool.cli import main
from labtool.estimation import estimate_session
from labtool.export.formats import export
from labtool.export.odometry_noise import MODEL_SOURCE, UNKNOWN, WINDOW, OdometryNoise, odometry_noise
from labtool.importers.ros_controller import read_controller_yaml
from labtool.session.reader import load
from labtool.simulation.core import LabConfig
from labtool.simulation.segments import endpoint_session


@pytest.fixture(scope="module")
def slipping(tmp_path_factory):
    """Three sessions of a robot whose wheels slip 0.002 m/√m (k = 4e-6 m²/m), and one that does not."""
    from labtool.simulation.sessions import SimulationConfig, simulate_session

    root = tmp_path_factory.mktemp("slip")
    slips = [simulate_session(root / f"s{i}", SimulationConfig(slip=0.002, seed=i)) for i in range(3)]
    return slips, simulate_session(root / "clean", SimulationConfig(seed=7))


def _load_yaml(text: str, version_1_1: bool = False):
    # ROS 1 loads parameters with a YAML 1.1 reader: its floats need a point.
    return YAML(typ="safe", pure=True).load(("%YAML 1.1\n---\n" if version_1_1 else "") + text)


@pytest.mark.parametrize("fmt", ["ros-yaml", "ros1-yaml"])
def test_the_controller_reads_the_estimate_back(fmt, slipping, tmp_path):
    session = slipping[1]
    path = export(session, fmt, tmp_path / "params.yaml")
    results = estimate_session(load(session)).to_json()
    m = results["methods"][results["default"]]
    params, info = read_controller_yaml(path)
    assert np.allclose(params.as_array(), [m["r_right"], m["r_left"], m["wheelbase"]], rtol=2e-6, atol=0)
    doc = _load_yaml(path.read_text(encoding="utf-8"), version_1_1=fmt == "ros1-yaml")
    node = doc["diff_drive_controller"]
    params_node = node["ros__parameters"] if fmt == "ros-yaml" else node
    for key in ("pose_covariance_diagonal", "twist_covariance_diagonal"):
        values = params_node[key]
        assert len(values) == 6 and all(isinstance(v, float) and v > 0 for v in values)
        assert values[2] == values[3] == values[4] == UNKNOWN
    if fmt == "ros1-yaml":
        assert node["type"] == "diff_drive_controller/DiffDriveController"
        assert "wheel_radius_multiplier" not in node  # it would override the per-wheel ones
        assert "ros_controllers 0.14.0" in path.read_text(encoding="utf-8")
    else:
        assert info["controller"] == "diff_drive_controller"


def test_stdout_export_of_both_yaml_formats(slipping, capsys):
    session = slipping[1]
    assert main(["export", str(session), "--format", "ros1-yaml", "--out", "-"]) == 0
    out = capsys.readouterr().out
    assert out.count("diff_drive_controller") >= 2 and "ros__parameters" not in out
    assert main(["export", str(session), "--format", "mat", "--out", "-"]) == 2
    assert "ros-yaml, ros1-yaml" in capsys.readouterr().err


def test_the_covariances_carry_the_slip_the_robot_had(slipping):
    """ml's model with slip measures it over the whole identification (12 seeds: 0.80-1.05 of the
    truth, where the validation's heading walk gave 0.41-4.92); the validation's figure is kept
    beside it. Without slip the white model stays, and the validation gives its bound."""
    sessions, clean = slipping
    ratios, by_validation = [], []
    for folder in sessions:
        data = load(folder)
        results = estimate_session(data).to_json()
        noise = odometry_noise(results, data)
        assert isinstance(noise, OdometryNoise) and noise.measured
        assert noise.source == MODEL_SOURCE
        assert noise.slip == pytest.approx(results["noise"]["slip_m_per_sqrt_m"], rel=1e-12)
        ratios.append(noise.slip / 0.002)
        by_validation.append(math.sqrt(noise.k_validation) / 0.002)
    assert all(0.7 < r < 1.3 for r in ratios), ratios
    # One 60 s validation sees one random walk: right to a factor of a few.
    assert all(0.25 < r < 5 for r in by_validation), by_validation
    data = load(clean)
    noise = odometry_noise(estimate_session(data).to_json(), data)
    assert isinstance(noise, OdometryNoise) and noise.slip < 0.0005  # no slip: at most the camera's bound
    assert noise.source != MODEL_SOURCE


def test_a_model_with_slip_of_nonsense_is_no_measurement(slipping):
    """A hand-edited results.json's slip (negative, 1e300, a string) falls back to the validation."""
    data = load(slipping[0][0])
    results = estimate_session(data).to_json()
    for bad in (-1.0, 1e300, "0.002", float("nan")):
        results["noise"]["slip_m_per_sqrt_m"] = bad
        noise = odometry_noise(results, data)
        assert isinstance(noise, OdometryNoise) and noise.source != MODEL_SOURCE


def test_the_ros_form_of_the_slip_model():
    k, b, rate = 4e-6, 0.05, 0.2
    noise = OdometryNoise(k, True, "test", b, rate)
    pose = noise.pose_diagonal()
    assert pose[0] == pose[1] == pytest.approx(k / 2)  # path variance per metre driven (W = 2 m)
    assert pose[5] == pytest.approx(k / b)  # heading variance per radian turned on the spot (W = b)
    twist = noise.twist_diagonal()
    travel = rate * WINDOW
    assert twist[0] == pytest.approx(k * travel / 4 / WINDOW**2)
    assert twist[5] == pytest.approx(k * travel / b**2 / WINDOW**2)
    assert noise.twist_diagonal(2 * WINDOW)[0] == pytest.approx(twist[0] / 2)  # scales as 1/window


def test_no_covariance_without_anything_that_measures_it(tmp_path):
    folder = endpoint_session(tmp_path / "endpoints", LabConfig(seed=2), motions=8)
    text = export(folder, "ros1-yaml", tmp_path / "p.yaml").read_text(encoding="utf-8")
    comment = " ".join(line.strip(" #") for line in text.splitlines() if line.strip().startswith("#"))
    assert "not set: the session has no validation (or cross-validation)" in comment
    assert "not set" in text and "pose_covariance_diagonal:" not in text.replace("# pose_covariance", "")
    assert read_controller_yaml(tmp_path / "p.yaml")[0].is_physical()


def test_an_early_csv_import_s_wheels_per_side_still_names_the_effective_wheelbase(slipping, tmp_path):
    """CSV imports first wrote wheels_per_side as {left, right, combined}; the export reads both forms."""
    import json
    import shutil

    folder = shutil.copytree(slipping[1], tmp_path / "early")
    manifest = json.loads((folder / "session.json").read_text(encoding="utf-8"))
    manifest["source"] = {
        "kind": "csv",
        "wheels": {"wheels_per_side": {"left": 2, "right": 2, "combined": "mean"}},
    }
    (folder / "session.json").write_text(json.dumps(manifest), encoding="utf-8")
    (folder / "results.json").unlink(missing_ok=True)
    text = export(folder, "ros-yaml", tmp_path / "p.yaml").read_text(encoding="utf-8")
    assert "# 2 left and 2 right wheels averaged" in text and "effective wheelbase = " in text
