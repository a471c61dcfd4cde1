"""Pose sources other than a camera (issue 23): a scan matcher's drifting pose, positions only."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from labtool.cli import main
from labtool.errors import SessionError
from labtool.estimation import estimate_session
from labtool.export.tables import legend_lines
from labtool.importers.ros_streams import planar_poses
from labtool.session.pose_source import PoseSource, pose_source
from labtool.session.reader import load
from labtool.simulation.references import LIDAR_MOUNT
from labtool.simulation.sessions import SimulationConfig, simulate_session
from tests.bag_cases import LEFT, RIGHT, bag_path, session_to_bag


@pytest.fixture(scope="module")
def lidar(tmp_path_factory) -> Path:
    """60 s of a TurtleBot3's lidar odometry: 0.5 mm / 0.05 degrees of drift per scan at 10 Hz."""
    cfg = SimulationConfig(
        duration=60.0, validation=0, seed=4, profile="turtlebot3_burger", reference="lidar", camera_period=0.1
    )
    return simulate_session(tmp_path_factory.mktemp("lidar") / "s", cfg)


def test_manifest_names_the_source_and_old_sessions_are_a_camera() -> None:
    assert pose_source({}) == PoseSource("camera", heading=True)
    assert pose_source({"pose_source": {"kind": "positioning"}}).heading is False
    with pytest.raises(SessionError, match=r"pose_source\.heading must be true or false"):
        pose_source({"pose_source": {"kind": "camera", "heading": "yes"}})
    with pytest.raises(SessionError, match="pose_source must be an object"):
        pose_source({"pose_source": "lidar"})
    src = PoseSource("scan-matcher")
    said = "12 of 600 camera poses are far off; the camera lost the robot; check camera.json"
    assert (
        src.reword(said)
        == "12 of 600 scan matcher poses are far off; the scan matcher lost the robot; check camera.json"
    )
    assert PoseSource().reword(said) == said


def test_lidar_odometry_is_fitted_with_its_drift(lidar: Path) -> None:
    data = load(lidar)
    assert data.pose_source.odometry_like
    assert tuple(data.poses.x[:1]) == (0.0,)  # the first scan's frame
    res = estimate_session(data, ["ml"], validation=False)
    ml = res.estimates["ml"]
    d = ml.diagnostics
    assert d["model"] == "pose source drift and wheel slip"
    assert 0.35e-3 < d["drift_xy"] < 0.7e-3  # true 0.5 mm per scan
    assert math.radians(0.03) < d["drift_theta"] < math.radians(0.08)  # true 0.05 degrees
    z = (ml.params.as_array() - data.truth.as_array()) / ml.std
    assert np.all(np.abs(z) < 3.5), z
    mount = np.array(ml.marker.correction) - np.array(LIDAR_MOUNT.offsets)
    assert abs(mount[0]) < 1e-3 and abs(mount[1]) < 1e-3 and abs(mount[2]) < math.radians(0.3), mount
    assert res.checks["outlier_poses_dropped"] == 0
    assert not any("camera" in w for w in res.warnings), res.warnings


def test_the_table_names_the_pose_source_where_it_said_camera(lidar: Path, tmp_path: Path, capsys) -> None:
    """`estimate`'s legend says whose noise the bound is of, from what results.json records."""
    out = tmp_path / "results.json"
    assert main(["estimate", str(lidar), "--no-write", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    results = json.loads(out.read_text())  # what a fresh reader (the app, an export) has
    assert results["data"]["pose_source"] == {"kind": "scan-matcher", "heading": True}
    legend = next(line for line in text.splitlines() if line.startswith("± one standard deviation"))
    level = re.search(r"scan matcher noise \(([\d.]+) mm, ([\d.]+)°\)", legend)
    assert level is not None, legend
    assert float(level[1]) == pytest.approx(results["noise"]["sigma_xy"] * 1000, rel=0.05)
    assert "scan matcher: its stamps lag the encoders" in text
    assert "camera" not in text, text  # no line of the table speaks of a camera


def test_positions_only_session_round_trips_and_says_what_is_missing(tmp_path: Path) -> None:
    cfg = SimulationConfig(duration=20.0, validation=0, reference="positions", camera_period=0.2)
    folder = simulate_session(tmp_path / "p", cfg)
    rows = (folder / "poses.csv").read_text().splitlines()
    assert rows[1].split(",")[3] == "" and rows[1].endswith(",ok")
    data = load(folder)
    assert data.pose_source == PoseSource("positioning", heading=False)
    assert np.isnan(data.poses.theta).all() and np.isfinite(data.poses.x[data.poses.is_ok]).all()
    # ml fits them (tests/test_onboard_positions.py); what needs a heading says why it did not run.
    res = estimate_session(data, validation=False)
    assert list(res.estimates) == ["ml"] and "paper" in res.not_run
    assert any("positions only (no heading)" in w for w in res.warnings)
    # The bound is of the positioning system's noise: 2 mm simulated, no heading noise to show.
    legend = legend_lines(res.to_json())[1]
    level = re.search(r"positioning system noise \(([\d.]+) mm\)", legend)
    assert level is not None and 1.5 < float(level[1]) < 2.5, legend


def test_a_pose_topic_without_orientation_is_positions_only() -> None:
    t = np.arange(4, dtype=np.int64)
    values = np.column_stack([np.arange(4.0), np.ones(4), np.zeros(4), np.zeros((4, 4))])  # x y z, q = 0
    series, levelled = planar_poses(t, values, "/uwb/pose")
    assert list(series.status) == ["ok"] * 4 and np.isnan(series.theta).all()
    assert levelled is None and list(series.x) == [0.0, 1.0, 2.0, 3.0]


def test_import_rosbag_records_the_pose_source(lidar: Path, tmp_path: Path, capsys) -> None:
    bag = session_to_bag(lidar, bag_path(tmp_path, "mcap"), "mcap")
    common = ["import", "rosbag", str(bag), "--joints", "/joint_states", "--left-joint", LEFT]
    common += [
        "--right-joint",
        RIGHT,
        "--pose",
        "/mocap/pose",
        "--profile",
        "turtlebot3_burger",
    ]
    assert main([*common, "--out", str(tmp_path / "s"), "--pose-source", "scan-matcher"]) == 0
    manifest = json.loads((tmp_path / "s" / "session.json").read_text())
    assert manifest["pose_source"] == {"kind": "scan-matcher", "heading": True}
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "t"), "--pose-source", "sonar"]) == 2
    assert "invalid choice: 'sonar'" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()
