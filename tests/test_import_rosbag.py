"""`labtool import rosbag`: bags that rosbags' own writers made from simulated sessions of known truth.

The estimate from an imported bag must equal the estimate from the session the bag was made
from (to 1e-6 relative), in ROS 1 and in both ROS 2 storages; every option is checked against
what the bag holds, and every bad input ends in one line on stderr and exit 2. The example bag of
tests/fixtures/ros runs through the commands docs/ros.md shows for it.
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from bag_cases import (
    BASE_NS,
    FOUR,
    LEFT,
    MOTORS,
    NS,
    RIGHT,
    STORAGES,
    BagWriter,
    axis_angle,
    bag_path,
    real_world_bag,
    session_to_bag,
    speed_stamps,
    two_rate_bag,
    yaw_quaternion,
)
from ruamel.yaml import YAML

from labtool.cli import main
from labtool.errors import BadInput
from labtool.estimation import estimate_session
from labtool.export.formats import _session_robot, ros_yaml_text
from labtool.export.tables import render_text
from labtool.importers.floor_frame import level
from labtool.importers.ros_controller import read_controller_yaml
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.simulation.core import LabConfig
from labtool.simulation.segments import endpoint_session
from labtool.simulation.sessions import SimulationConfig, simulate_session

JOINTS = ["--joints", "/joint_states", "--left-joint", LEFT, "--right-joint", RIGHT]
POSE = ["--pose", "/mocap/pose"]
PHYSICAL = ("ml", "paper", "rls")


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> Path:
    """A simulated session: 100 s identification, 60 s validation, 600 ticks/rev (Khepera II)."""
    return simulate_session(tmp_path_factory.mktemp("orig") / "sim", SimulationConfig(seed=3))


@pytest.fixture(scope="module")
def bags(original: Path, tmp_path_factory) -> dict[str, Path]:
    """The session as JointState + PoseStamped in each storage."""
    folder = tmp_path_factory.mktemp("bags")
    return {s: session_to_bag(original, bag_path(folder, s, f"run-{s}"), s) for s in STORAGES}


def _first_stamp(data) -> float:
    return float(min(data.encoders.t[0], data.poses.t[data.poses.is_ok][0]))


def _split_args(original: Path) -> list[str]:
    """--split at the original's validation start, in the import's seconds (t = 0 at the first message)."""
    data = load(original)
    return ["--split", f"{data.phase('validation').t0 - _first_stamp(data):.6f}"]


def _import(bag: Path, out: Path, *extra: str) -> int:
    return main(["import", "rosbag", str(bag), "--out", str(out), *extra])


def _params(results: dict, method: str) -> np.ndarray:
    m = results["methods"][method]
    return np.array([m["r_right"], m["r_left"], m["wheelbase"]])


def _one_line_error(capsys, code: int, *words: str) -> str:
    """The CLI ended with exit 2 and one line on stderr, without a traceback."""
    assert code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("labtool: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# --------------------------------------------------------------------------- the estimate survives the trip


@pytest.mark.parametrize("storage", STORAGES)
def test_estimate_from_bag_equals_estimate_from_session(storage, original, bags, tmp_path):
    out = tmp_path / "imported"
    assert _import(bags[storage], out, *JOINTS, *POSE, "--profile", "khepera2", *_split_args(original)) == 0
    data, source = load(out), load(original)
    assert data.status == "complete" and data.phase_names == ("identification", "validation")
    # The JointState angles are whole steps of the profile's 600-count encoder: its counts come back.
    assert data.ticks_per_rev == 600
    assert np.array_equal(data.encoders.left, source.encoders.left)
    assert np.array_equal(data.encoders.right, source.encoders.right)
    assert np.allclose(data.encoders.t, source.encoders.t - _first_stamp(source), atol=1e-9)
    mine, theirs = estimate_session(data).to_json(), estimate_session(source).to_json()
    assert mine["default"] == theirs["default"]
    for method in PHYSICAL:
        rel = np.abs(_params(mine, method) / _params(theirs, method) - 1.0)
        assert rel.max() < 1e-6, (method, rel)
    truth = source.truth.as_array()
    assert np.all(np.abs(_params(mine, mine["default"]) / truth - 1) < 0.01)
    src = data.manifest["source"]
    assert src["kind"] == "rosbag" and src["stamps"] == "header"
    assert src["format"] == {"ros1": "ros1", "sqlite3": "ros2-sqlite3", "mcap": "ros2-mcap"}[storage]
    assert "600-count encoder" in src["wheels"]["counts"]


def test_every_other_command_reads_the_import(original, bags, tmp_path, capsys):
    out = tmp_path / "imported"
    assert _import(bags["mcap"], out, *JOINTS, *POSE, "--profile", "khepera2", "--validation-last", "60") == 0
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [p["name"] for p in info["phases"]] == ["identification", "validation"]
    assert main(["estimate", str(out), "--json"]) == 0
    est = json.loads(capsys.readouterr().out)
    assert est["ok"] and set(est["validation"]) >= {"nominal", est["default"]}
    assert main(["export", str(out), "--format", "ros-yaml", "--out", "-"]) == 0
    assert "wheel_separation_multiplier" in capsys.readouterr().out


# --------------------------------------------------------------------------- the example bag

EXAMPLE = Path(__file__).parent / "fixtures" / "ros"
KEYS = ("r_right", "r_left", "wheelbase")


def test_the_example_bag_gives_the_truth_and_the_controller_file(tmp_path, monkeypatch, capsys):
    """docs/ros.md's "Try it on the example": its four commands, typed in tests/fixtures/ros."""
    expected = json.loads((EXAMPLE / "expected.json").read_text())
    session, exported = tmp_path / "calib", tmp_path / "calib.yaml"
    monkeypatch.chdir(EXAMPLE)  # the commands name the bag and the controller file from there

    def run(command: list[str], *extra: str) -> str:
        scratch = {"SESSION": str(session), "calib.yaml": str(exported)}
        words = [scratch.get(w, w) for w in command]
        assert words[0] == "labtool" and main([*words[1:], *extra]) == 0
        return capsys.readouterr().out

    list_command, import_command, estimate_command, export_command = expected["commands"]
    # --list, as typed: the two topics, their types, counts and the options that take them.
    assert run(list_command).splitlines() == expected["list"]
    listed = json.loads(run(list_command, "--json"))
    assert listed["format"] == "ros2-mcap" and [
        (t["topic"], t["msgtype"], t["count"], t["option"]) for t in listed["topics"]
    ] == [
        ("/joint_states", "sensor_msgs/msg/JointState", expected["import"]["encoder_rows"], "--joints"),
        ("/mocap/pose", "geometry_msgs/msg/PoseStamped", expected["import"]["poses_ok"], "--pose"),
    ]
    assert listed["topics"][0]["detail"] == "joints: left_wheel_joint, right_wheel_joint"
    summary = json.loads(run(import_command, "--json"))
    assert {k: summary[k] for k in expected["import"]} == expected["import"]
    assert [p["name"] for p in summary["phases"]] == ["identification", "validation"]
    data = load(session)
    assert data.manifest["pose_source"]["kind"] == "motion-capture"
    assert data.nominal == Params(0.033, 0.033, 0.160)  # my_robot_controllers.yaml's geometry

    results = json.loads(run(estimate_command, "--json"))
    assert results["ok"] and results["default"] == expected["estimate"]["method"]
    est = results["methods"][results["default"]]
    got = np.array([est[k] for k in KEYS])
    std = np.array([est["std"][k] for k in KEYS])
    truth = np.array([expected["truth"][k] for k in KEYS])
    assert np.all(np.abs(got - truth) < 3.5 * std), (got - truth) / std
    recorded = np.array([expected["estimate"][k] for k in KEYS])  # what docs/ros.md prints
    assert np.all(np.abs(got - recorded) < expected["estimate"]["tolerance_std"] * std)
    validation = results["validation"]
    assert validation[results["default"]]["pos_rms"] < validation["nominal"]["pos_rms"] / 10

    run(export_command)
    text = exported.read_text()
    assert "the motion capture's noise" in text and "camera" not in text  # the session's pose source
    node = YAML(typ="safe").load(text)["diff_drive_controller"]["ros__parameters"]
    assert (node["wheel_separation"], node["wheel_radius"]) == (0.16, 0.033)  # the controller file's own
    for key, value in expected["export"].items():
        assert node[key] == pytest.approx(value, abs=2e-6), key
    # The file is one the importer reads back: the next session's nominal is this calibration.
    assert np.allclose(read_controller_yaml(exported)[0].as_array(), got, rtol=1e-6)


# --------------------------------------------------------------------------- wheels


def test_joint_state_with_other_joints_and_another_order(original, tmp_path):
    bag = session_to_bag(original, tmp_path / "arm", "mcap", extra_joints=True)
    out = tmp_path / "imported"
    assert _import(bag, out, *JOINTS, *POSE, "--profile", "khepera2") == 0
    data, source = load(out), load(original)
    assert np.array_equal(data.encoders.left, source.encoders.left)
    assert np.array_equal(data.encoders.right, source.encoders.right)


def test_joint_angles_of_an_unknown_encoder_are_rounded_finely(original, bags, tmp_path):
    """With --nominal no encoder resolution is known: 2^20 counts per revolution, said in the manifest."""
    out = tmp_path / "imported"
    nominal = "0.008,0.008,0.053"
    assert _import(bags["sqlite3"], out, *JOINTS, *POSE, "--nominal", nominal, *_split_args(original)) == 0
    data, source = load(out), load(original)
    assert data.ticks_per_rev == 2**20
    assert data.manifest["robot"]["nominal"] == Params.parse(nominal).as_dict()
    angle = data.encoders.left * (2 * math.pi / data.ticks_per_rev)
    assert np.abs(angle - source.encoders.left * (2 * math.pi / 600)).max() <= math.pi / 2**20 + 1e-12
    mine, theirs = estimate_session(data).to_json(), estimate_session(source).to_json()
    for method in PHYSICAL:  # the rounding is far below the 600-count encoder's step: no visible change
        assert np.abs(_params(mine, method) / _params(theirs, method) - 1.0).max() < 1e-6


def test_ticks_from_a_custom_message(original, tmp_path):
    bag = session_to_bag(original, tmp_path / "ticks.bag", "ros1", wheels="ticks")
    out = tmp_path / "imported"
    ticks = ["--ticks", "/wheel_ticks", "--left-field", "left_ticks", "--right-field", "right_ticks"]
    assert _import(bag, out, *ticks, "--ticks-per-rev", "600", *POSE, "--nominal", "0.008,0.008,0.053") == 0
    data, source = load(out), load(original)
    assert data.ticks_per_rev == 600
    assert np.array_equal(data.encoders.right, source.encoders.right)
    assert data.manifest["source"]["wheels"]["left_field"] == "left_ticks"


def test_int32_multiarray_has_no_header_so_receive_times_are_asked_for(original, tmp_path, capsys):
    bag = session_to_bag(original, tmp_path / "int32", "sqlite3", wheels="int32")
    ticks = ["--ticks", "/wheel_ticks", "--left-field", "data[0]", "--right-field", "data[1]"]
    code = _import(bag, tmp_path / "a", *ticks, *POSE, "--profile", "khepera2")
    _one_line_error(capsys, code, "/wheel_ticks", "has no header stamp", "--stamps receive")
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b"
    assert _import(bag, out, *ticks, *POSE, "--profile", "khepera2", "--stamps", "receive") == 0
    data, source = load(out), load(original)
    assert data.ticks_per_rev == 600  # from the profile
    assert np.array_equal(data.encoders.left, source.encoders.left)
    # Receive times are the stamps plus the recorder's 3 ms for every stream: the same session, shifted.
    assert np.allclose(data.encoders.t, source.encoders.t - _first_stamp(source), atol=1e-9)


def test_header_stamps_by_default_receive_times_on_request(original, tmp_path):
    bag = session_to_bag(original, tmp_path / "jitter", "mcap", receive_jitter_ns=8_000_000, seed=1)
    header, receive = tmp_path / "h", tmp_path / "r"
    assert _import(bag, header, *JOINTS, *POSE, "--profile", "khepera2") == 0
    assert _import(bag, receive, *JOINTS, *POSE, "--profile", "khepera2", "--stamps", "receive") == 0
    source = load(original)
    by_header, by_receive = load(header), load(receive)
    assert np.allclose(by_header.encoders.t, source.encoders.t - _first_stamp(source), atol=1e-9)
    shift = by_receive.encoders.t - by_header.encoders.t
    assert 0.001 < np.ptp(shift) <= 0.008  # the recorder's jitter, which header stamps do not have
    assert by_receive.manifest["source"]["stamps"] == "receive"


# --------------------------------------------------------------------------- ground truth


@pytest.mark.parametrize(
    ("storage", "truth"),
    [("ros1", "pose_cov"), ("sqlite3", "transform"), ("mcap", "odometry"), ("ros1", "tf"), ("mcap", "tf")],
)
def test_every_pose_type_and_tf_gives_the_same_poses(storage, truth, original, tmp_path):
    bag = session_to_bag(original, bag_path(tmp_path, storage), storage, truth=truth)
    out = tmp_path / "imported"
    where = ["--tf", "world", "base_link"] if truth == "tf" else POSE
    assert _import(bag, out, *JOINTS, *where, "--profile", "khepera2") == 0
    data, source = load(out), load(original)
    ok = source.poses.is_ok
    assert np.allclose(data.poses.x, source.poses.x[ok], atol=1e-9)
    assert np.allclose(data.poses.y, source.poses.y[ok], atol=1e-9)
    d = np.angle(np.exp(1j * (data.poses.theta - source.poses.theta[ok])))
    assert np.abs(d).max() < 1e-6
    assert np.allclose(data.poses.t, source.poses.t[ok] - _first_stamp(source), atol=1e-9)


def test_a_few_tilted_samples_are_rejected_not_the_stream(original, tmp_path):
    """One sample in 200 with a 20-degree roll (a glitch of the tracker): rejected; the rest imported."""
    bag = tmp_path / "glitch"
    source = load(original)
    k = 2 * math.pi / 600
    with BagWriter(bag, "mcap") as w:
        for i, t in enumerate(source.encoders.t):
            ns = BASE_NS + round(float(t) * NS)
            w.write(
                "/joint_states",
                w.joint_state(ns, [LEFT, RIGHT], [source.encoders.left[i] * k, source.encoders.right[i] * k]),
                ns,
            )
        for i in np.flatnonzero(source.poses.is_ok):
            ns = BASE_NS + round(float(source.poses.t[i]) * NS)
            tilt = math.radians(20) if i % 200 == 0 else 0.0
            q = yaw_quaternion(float(source.poses.theta[i]), tilt)
            w.write(
                "/mocap/pose", w.pose("pose", ns, float(source.poses.x[i]), float(source.poses.y[i]), q), ns
            )
    out = tmp_path / "imported"
    assert _import(bag, out, *JOINTS, *POSE, "--profile", "khepera2") == 0
    data = load(out)
    rejected = int(np.count_nonzero(data.poses.status == "rejected"))
    assert rejected == len(range(0, int(source.poses.is_ok.sum()), 200)) and rejected > 5
    assert data.manifest["source"]["poses"]["poses_tilted_rejected"] == rejected


def test_a_body_defined_on_its_side_gives_the_same_poses(original, tmp_path):
    """A rigid body rolled 90 degrees on the robot (its y axis up): the floor frame finds it."""
    bag = session_to_bag(original, tmp_path / "side", "mcap", tilt=math.radians(90))
    out = tmp_path / "imported"
    assert _import(bag, out, *JOINTS, *POSE, "--profile", "khepera2") == 0
    data, source = load(out), load(original)
    ok = source.poses.is_ok
    assert np.allclose(data.poses.x, source.poses.x[ok], atol=1e-9)
    assert np.abs(np.angle(np.exp(1j * (data.poses.theta - source.poses.theta[ok])))).max() < 1e-6
    frame = data.manifest["source"]["floor_frame"]
    assert (frame["up"], frame["body_up_axis"], frame["forward_axis"]) == ("z", "+y", "+x")
    assert frame["frame_tilt_deg"] == 0.0 and frame["body_tilt_deg"] == pytest.approx(0.0, abs=1e-6)


# --------------------------------------------------------------------------- a real-world-like recording


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:
    """A 60 s identification and 30 s validation: the session behind the real-world-like bags."""
    return simulate_session(
        tmp_path_factory.mktemp("short") / "sim", SimulationConfig(seed=3, duration=60, validation=30)
    )


def _z(mine: dict, theirs: dict, method: str) -> np.ndarray:
    """The difference of two estimates in standard deviations of the level import's."""
    a, b = mine["methods"][method], theirs["methods"][method]
    return np.array([(a[k] - b[k]) / b["std"][k] for k in ("r_right", "r_left", "wheelbase")])


def test_a_real_world_recording_imports_to_the_level_estimate(short, tmp_path):
    """Tilted y-up frame, body 9 degrees off, four wheels (or motor speeds only) against level, two, counts.

    Targets of issue 21: within 0.3 std with four wheels' angles, 0.5 std with speeds only.
    """
    phases = ["--profile", "khepera2", "--validation-last", "30"]
    level_bag = session_to_bag(short, tmp_path / "level", "mcap")
    assert _import(level_bag, tmp_path / "level-s", *JOINTS, *POSE, *phases) == 0
    theirs = estimate_session(load(tmp_path / "level-s")).to_json()

    four = real_world_bag(short, tmp_path / "four.bag", "ros1")
    sides = ["--left-joint", f"{FOUR[0]},{FOUR[1]}", "--right-joint", f"{FOUR[2]},{FOUR[3]}"]
    assert _import(four, tmp_path / "four-s", "--joints", "/wheel_states", *sides, *POSE, *phases) == 0
    data = load(tmp_path / "four-s")
    mine = estimate_session(data).to_json()
    assert mine["default"] == theirs["default"]
    for method in ("ml", "paper"):
        assert np.abs(_z(mine, theirs, method)).max() < 0.3, (method, _z(mine, theirs, method))
    src = data.manifest["source"]
    frame = src["floor_frame"]
    assert frame["up"] == "y" and not frame["up_given"] and frame["plane_from"] == "positions"
    assert frame["frame_tilt_deg"] == pytest.approx(3.0, abs=0.05)
    # The body: 7 degrees about x, then -6 about y: its z axis is this far from the robot's up.
    tilt = math.degrees(math.acos(math.cos(math.radians(7)) * math.cos(math.radians(6))))
    assert frame["body_tilt_deg"] == pytest.approx(tilt, abs=0.1)
    assert src["wheels"]["wheels_per_side"] == [2, 2] and "effective" in src["wheels"]["averaged"]
    # The results name the wheelbase as what it is: JSON, the table, the ROS export's comments.
    assert mine["data"]["wheels_per_side"] == [2, 2] and mine["data"]["wheelbase"] == "effective"
    assert "wheelbase" not in theirs["data"]
    table = render_text(mine)
    assert "eff. wheelbase mm" in table and "mean of its wheels (2 left, 2 right)" in table
    assert "eff. wheelbase" not in render_text(theirs)
    yaml_text = ros_yaml_text(mine, robot=_session_robot(tmp_path / "four-s"))
    assert "effective wheelbase = " in yaml_text and "2 left and 2 right wheels averaged" in yaml_text
    configured = mine["nominal"]["wheelbase"]
    assert f"over the configured {configured:.6g} m" in yaml_text
    ratio = mine["methods"][mine["default"]]["wheelbase"] / configured
    assert f"wheel_separation_multiplier: {ratio:.6f}" in yaml_text
    resent = src["poses"]["poses_duplicate_stamps"]
    assert (
        resent == src["poses"]["poses_repeated"] > 0 and src["poses"]["poses_duplicate_stamps_differing"] == 0
    )
    assert len(data.poses) == int(load(short).poses.is_ok.sum()) + resent  # kept as recorded

    speeds = real_world_bag(short, tmp_path / "speeds", "mcap", wheels="speeds")
    motors = [
        f"--left-field=-{MOTORS[0]}:rpm,-{MOTORS[1]}:rpm",
        "--right-field",
        f"{MOTORS[2]}:rpm,{MOTORS[3]}:rpm",
    ]
    rpm = ["--speeds", *motors, "--speed-unit", "rpm", "--gear-ratio", "30", "--speed-mean-before"]
    assert _import(speeds, tmp_path / "speeds-s", *rpm, *POSE, *phases) == 0
    data = load(tmp_path / "speeds-s")
    mine = estimate_session(data).to_json()
    assert mine["default"] == theirs["default"] == "ml"
    assert np.abs(_z(mine, theirs, "ml")).max() < 0.5, _z(mine, theirs, "ml")
    integration = data.manifest["source"]["wheels"]["integration"]
    assert integration["rule"].startswith("rectangle") and integration["step_s"] == pytest.approx(
        0.06, rel=0.1
    )
    # One rpm of the motor, 1/30 of it at the wheel: the resolution, and its variance per step.
    assert integration["speed_resolution_rad_s"][f"{MOTORS[2]}:rpm"] == pytest.approx(2 * math.pi / 60 / 30)
    # Exactly: each motor's steps (q dt)² / 12 summed over its span, a second's worth; a side, the
    # sum of its two motors' over 2².
    q = 2 * math.pi / 60 / 30
    for side, motors in (("left", MOTORS[:2]), ("right", MOTORS[2:])):
        rates = []
        for j, motor in enumerate(MOTORS):
            if motor in motors:
                stamps = np.array(
                    [BASE_NS + round((float(t) + 0.001 * j) * NS) for t in load(short).encoders.t]
                )
                dt = np.diff(stamps - stamps[0]) / NS
                rates.append(q**2 * np.sum(dt**2) / 12 / np.sum(dt))
        expected = sum(rates) / 4
        assert integration["walk_variance_rad2_per_s"][side] == pytest.approx(expected, rel=1e-6)
        assert getattr(data.wheel_noise.walk_rate, side) == pytest.approx(expected, rel=1e-6)


def test_wheel_speeds_at_different_rates_walk_the_same_per_second(short, tmp_path):
    """A left motor at 20 Hz and a right one at 100 Hz, resampled onto the left's stamps (the rows of
    encoders.csv): each row holds five of the right's steps, and the walk the manifest gives the
    right side adds their five variances a row (a variance per step of its own topic, as imports
    wrote before, said one: five times too small)."""
    bag = two_rate_bag(short, tmp_path / "rates")
    fields = ["--left-field", "/motor/left:rpm", "--right-field", "/motor/right:rpm"]
    speeds = ["--speeds", *fields, "--speed-unit", "rpm", "--gear-ratio", "30", "--speed-mean-before"]
    assert _import(bag, tmp_path / "rates-s", *speeds, *POSE, "--profile", "khepera2") == 0
    data = load(tmp_path / "rates-s")
    q = 2 * math.pi / 60 / 30  # one motor rpm at the wheel: each step uncertain by (q dt)² / 12
    walk = data.wheel_noise.walk_rate
    for side, hz in (("left", 20.0), ("right", 100.0)):
        dt = np.diff(speed_stamps(short, hz)) / NS
        assert getattr(walk, side) == pytest.approx(q**2 * np.sum(dt**2) / 12 / np.sum(dt), rel=1e-6)
    row = float(np.median(np.diff(data.encoders.t)))
    assert row == pytest.approx(0.05, rel=1e-6)
    assert walk.right * row == pytest.approx(5 * (q * 0.01) ** 2 / 12, rel=1e-5)
    assert walk.left * row == pytest.approx((q * 0.05) ** 2 / 12, rel=1e-5)


def test_joint_state_velocities_are_integrated_on_their_stamps(short, tmp_path):
    """A driver that publishes only velocities (rad/s): the trapezoid on the stamps gives the angles."""
    source = load(short)
    k = 2 * math.pi / 600
    t, left, right = source.encoders.t, source.encoders.left * k, source.encoders.right * k
    bag = tmp_path / "velocities"
    with BagWriter(bag, "sqlite3") as w:
        for i in range(1, t.size):
            ns = BASE_NS + round(float(t[i]) * NS)
            speeds = [(a[i] - a[i - 1]) / (t[i] - t[i - 1]) for a in (left, right)]
            msg = w.joint_state(ns, [LEFT, RIGHT], [])
            msg.velocity = np.array(speeds)
            w.write("/joint_states", msg, ns)
        for i in np.flatnonzero(source.poses.is_ok):
            ns = BASE_NS + round(float(source.poses.t[i]) * NS)
            q = yaw_quaternion(float(source.poses.theta[i]))
            w.write(
                "/mocap/pose", w.pose("pose", ns, float(source.poses.x[i]), float(source.poses.y[i]), q), ns
            )
    out = tmp_path / "imported"
    assert _import(bag, out, *JOINTS, *POSE, "--profile", "khepera2") == 0
    data = load(out)
    wheels = data.manifest["source"]["wheels"]
    assert wheels["quantity"] == "velocity" and wheels["integration"]["rule"].startswith("trapezoid")
    angle = data.encoders.left * (2 * math.pi / data.ticks_per_rev)
    true = left[1:] - left[1]
    # Speeds that are means over the step before: the trapezoid is off by half a step's travel at most.
    assert np.abs(angle - true).max() <= 0.5 * np.abs(np.diff(left)).max() + 1e-5
    assert np.abs(angle - true).max() > 0  # and it is not the counts themselves


def _floor_case(n: int = 3000) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A robot on a 3-degree floor seen by a y-up frame: t, positions, quaternions, true heading."""
    t = np.arange(n) * 0.01
    theta = np.cumsum(0.8 * np.sin(0.4 * t)) * 0.01
    x, y = np.cumsum(0.2 * np.cos(theta)) * 0.01, np.cumsum(0.2 * np.sin(theta)) * 0.01
    from bag_cases import quat_mul, quat_rotate

    frame = quat_mul(axis_angle((1.0, 0, 0), -0.5 * math.pi), axis_angle((0, 1.0, 0), math.radians(3)))
    p = quat_rotate(frame, np.column_stack([x, y, np.full(n, 0.1)]))
    q = quat_mul(frame, axis_angle((0, 0, 1.0), theta))
    return t, p, q, theta


def test_floor_frame_refuses_only_what_cannot_be_a_floor():
    t, p, q, theta = _floor_case()
    levelled = level(t, p, q)
    assert levelled.up == "y" and levelled.frame_tilt_deg == pytest.approx(3.0, abs=1e-6)
    offset = np.angle(np.exp(1j * (levelled.theta - theta)))
    assert np.ptp(offset) < 1e-9  # the heading, up to the frame's constant rotation in the plane
    with pytest.raises(BadInput, match="off the best plane"):  # a body that flies
        level(t, p + np.column_stack([np.zeros_like(t), 0.3 * np.sin(t), np.zeros_like(t)]), q)
    with pytest.raises(BadInput, match="--up x: the floor fitted"):
        level(t, p, q, "x")
    wild = p.copy()
    wild[::500, 1] += 0.4  # a reflection now and then: rejected, not a refusal
    assert level(t, wild, q).off_plane_rejected == 6
    line = np.column_stack([t * 0.1, np.full_like(t, 0.1), 0.002 * np.sin(t)])  # y up: z is the side
    straight = level(t, line, np.tile(axis_angle((1.0, 0, 0), -0.5 * math.pi), (t.size, 1)))
    assert (
        straight.plane_from == "body" and straight.body_tilt_deg is None and "too little" in straight.notes[0]
    )
    assert straight.up == "y" and np.allclose(straight.theta, straight.theta[0])


# --------------------------------------------------------------------------- phases


def test_validation_last_and_no_phase_option(original, bags, tmp_path, capsys):
    out = tmp_path / "last"
    assert _import(bags["mcap"], out, *JOINTS, *POSE, "--profile", "khepera2", "--validation-last", "45",
                   "--json") == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert summary["session"] == str(out) and summary["ticks_per_rev"] == 600
    assert [p["name"] for p in summary["phases"]] == ["identification", "validation"]
    ident, val = load(out).phases
    assert (ident.name, val.name) == ("identification", "validation")
    assert val.t1 - val.t0 == pytest.approx(45.0, abs=1e-6) and ident.t1 == val.t0
    one = tmp_path / "one"
    assert _import(bags["mcap"], one, *JOINTS, *POSE, "--profile", "khepera2") == 0
    assert load(one).phase_names == ("identification",)
    results = estimate_session(load(one)).to_json()  # cross-validation stands in for a validation phase
    assert results["ok"] and results["cross_validation"]["kind"] == "time-blocked cross-validation"


def test_trajectory_at_rest_makes_the_endpoint_session_back(tmp_path):
    config = LabConfig(seed=5)
    source_folder = endpoint_session(tmp_path / "endpoints", config, motions=8)
    source = load(source_folder)
    bag = session_to_bag(source_folder, tmp_path / "rest", "sqlite3")
    out = tmp_path / "imported"
    assert _import(bag, out, *JOINTS, *POSE, "--profile", "khepera2", "--trajectory-at-rest") == 0
    data = load(out)
    origin = _first_stamp(source)
    theirs = [p for p in source.phases if p.is_trajectory]
    mine = list(data.phases)
    assert [p.name for p in mine] == ["trajectory"] * len(theirs) == ["trajectory"] * 8
    # Each phase holds a whole motion: every change of the counts lies inside a phase, and each
    # phase starts at a reading at rest; each holds one of the original's motions.
    enc = data.encoders
    moves = np.flatnonzero(np.diff(enc.left) | np.diff(enc.right))
    for i in moves:
        assert any(p.t0 <= enc.t[i] and enc.t[i + 1] <= p.t1 for p in mine), enc.t[i]
    for p, q in zip(mine, theirs, strict=True):
        k = int(np.searchsorted(enc.t, p.t0))
        assert enc.t[k] == pytest.approx(p.t0) and enc.left[k] == enc.left[k - 1]
        assert q.t0 <= p.t1 + origin and p.t0 + origin <= q.t1
    mine_est = estimate_session(data).to_json()["methods"]["endpoints"]
    theirs_est = estimate_session(source).to_json()["methods"]["endpoints"]
    a = np.array([mine_est[k] for k in ("r_right", "r_left", "wheelbase")])
    b = np.array([theirs_est[k] for k in ("r_right", "r_left", "wheelbase")])
    assert np.abs(a / b - 1).max() < 1e-3
    assert np.abs(a / config.true.as_array() - 1).max() < 0.01


# --------------------------------------------------------------------------- the robot


def test_nominal_from_a_ros2_and_a_ros1_controller_file(bags, tmp_path, capsys):
    ros2 = tmp_path / "ros2.yaml"
    ros2.write_text(
        "controller_manager:\n  ros__parameters:\n    update_rate: 50\n"
        "diff_drive_controller:\n  ros__parameters:\n    left_wheel_names: [left_wheel_joint]\n"
        "    wheel_separation: 0.16\n    wheel_radius: 0.033\n    wheel_separation_multiplier: 1.01\n"
        "    left_wheel_radius_multiplier: 0.99\n",
        encoding="utf-8",
    )
    ros1 = tmp_path / "ros1.yaml"
    ros1.write_text(
        "mobile_base_controller:\n  type: diff_drive_controller/DiffDriveController\n"
        "  wheel_separation: 0.5\n  wheel_radius: 0.1\n  wheel_radius_multiplier: 1.02\n"
        "  left_wheel_radius_multiplier: 0.5\n",  # overridden by wheel_radius_multiplier, as in ROS 1
        encoding="utf-8",
    )
    assert read_controller_yaml(ros2)[0] == Params(0.033, 0.033 * 0.99, 0.16 * 1.01)
    assert read_controller_yaml(ros1)[0] == Params(0.1 * 1.02, 0.1 * 1.02, 0.5)
    out = tmp_path / "imported"
    assert _import(bags["mcap"], out, *JOINTS, *POSE, "--from-yaml", str(ros2)) == 0
    robot = load(out).manifest["robot"]
    assert robot["nominal"] == Params(0.033, 0.033 * 0.99, 0.16 * 1.01).as_dict()
    assert robot["diff_drive_controller"]["controller"] == "diff_drive_controller"
    assert robot["ticks_per_rev"] == 2**20  # no encoder resolution in the controller file
    # The export's multipliers are on the file's own wheel_separation and wheel_radius: they replace its.
    ros2.write_text(
        "diff_drive_controller:\n  ros__parameters:\n    wheel_separation: 0.05\n    wheel_radius: 0.008\n"
        "    wheel_separation_multiplier: 1.06\n",
        encoding="utf-8",
    )
    out = tmp_path / "khepera"
    assert _import(bags["mcap"], out, *JOINTS, *POSE, "--from-yaml", str(ros2)) == 0
    capsys.readouterr()
    assert main(["estimate", str(out), "--json"]) == 0
    est = json.loads(capsys.readouterr().out)
    assert main(["export", str(out), "--format", "ros-yaml", "--out", "-"]) == 0
    text = capsys.readouterr().out
    node = YAML(typ="safe").load(text)["diff_drive_controller"]["ros__parameters"]
    assert (node["wheel_separation"], node["wheel_radius"]) == (0.05, 0.008)
    wheelbase = est["methods"][est["default"]]["wheelbase"]
    assert node["wheel_separation_multiplier"] == pytest.approx(wheelbase / 0.05, abs=1e-6)
    assert 1.0 < node["wheel_separation_multiplier"] < 1.1  # the file's 1.06, refined


def test_profile_from_a_file(bags, tmp_path):
    profile = tmp_path / "robot.toml"
    shipped = (Path(__file__).resolve().parents[1] / "labtool/kinematics/profiles/khepera2.toml").read_text()
    profile.write_text(shipped.replace('model = "khepera2"', 'model = "my-robot"'), encoding="utf-8")
    out = tmp_path / "imported"
    assert _import(bags["ros1"], out, *JOINTS, *POSE, "--profile", str(profile)) == 0
    assert load(out).manifest["robot"]["model"] == "my-robot"


# --------------------------------------------------------------------------- --list


def test_list_names_each_topic_with_the_option_that_takes_it(original, tmp_path, capsys):
    bag = session_to_bag(original, tmp_path / "all.bag", "ros1", truth="tf")
    assert main(["import", "rosbag", str(bag), "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{bag} (ros1): 170.") and "2023-11-14T22:13:20Z" in lines[0]
    source = load(original)
    joint = next(line for line in lines if line.startswith("/joint_states"))
    assert "sensor_msgs/msg/JointState" in joint and f" {len(source.encoders)} " in joint
    assert "--joints" in joint and "left_wheel_joint, right_wheel_joint" in joint
    tf = next(line for line in lines if line.startswith("/tf"))
    assert "--tf PARENT CHILD" in tf and "world -> base_link" in tf and "map -> odom" in tf
    ticks = session_to_bag(original, tmp_path / "ticks", "mcap", wheels="int32")
    assert main(["import", "rosbag", str(ticks), "--list", "--json"]) == 0
    topics = {t["topic"]: t for t in json.loads(capsys.readouterr().out)["topics"]}
    assert topics["/wheel_ticks"]["option"] == "--ticks" and "data[i]" in topics["/wheel_ticks"]["detail"]
    assert topics["/mocap/pose"]["option"] == "--pose"
    assert topics["/mocap/pose"]["count"] == int(source.poses.is_ok.sum())


# --------------------------------------------------------------------------- bad input: one sentence, exit 2


def _bad_bag(tmp_path: Path, kind: str, bags: dict[str, Path]) -> Path:
    if kind == "garbage.bag":
        path = tmp_path / "garbage.bag"
        path.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 40)
    elif kind == "truncated.mcap":
        path = tmp_path / "cut.mcap"
        data = next(bags["mcap"].glob("*.mcap")).read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "not-a-db.db3":
        path = tmp_path / "x.db3"
        path.write_bytes(b"this is not sqlite" * 100)
    else:  # a ROS 1 bag cut in the middle of a chunk
        path = tmp_path / "cut.bag"
        data = bags["ros1"].read_bytes()
        path.write_bytes(data[: len(data) * 2 // 3])
    return path


@pytest.mark.parametrize("kind", ["garbage.bag", "truncated.mcap", "not-a-db.db3", "truncated.bag"])
def test_a_corrupt_bag(kind, bags, tmp_path, capsys):
    bag = _bad_bag(tmp_path, kind, bags)
    out = tmp_path / "out"
    code = _import(bag, out, *JOINTS, *POSE, "--profile", "khepera2")
    _one_line_error(capsys, code, str(bag))
    assert not out.exists()
    if kind in ("garbage.bag", "not-a-db.db3"):
        _one_line_error(capsys, main(["import", "rosbag", str(bag), "--list"]), "not a readable ROS bag")


CASES = {
    "missing topic": (["--joints", "/odom_wheels", "--left-joint", LEFT, "--right-joint", RIGHT, *POSE],
                      ["no topic /odom_wheels", "/joint_states", "--list"]),
    "wrong joint": (["--joints", "/joint_states", "--left-joint", "wheel_l", "--right-joint", RIGHT, *POSE],
                    ["no joint 'wheel_l'", "left_wheel_joint, right_wheel_joint"]),
    "same joint twice": (["--joints", "/joint_states", "--left-joint", LEFT, "--right-joint", LEFT, *POSE],
                         ["same joint"]),
    "wrong type for --joints": (["--joints", "/mocap/pose", "--left-joint", LEFT, "--right-joint", RIGHT,
                                 *POSE], ["carries geometry_msgs/msg/PoseStamped", "--joints does not take"]),
    "wrong type for --pose": ([*JOINTS, "--pose", "/joint_states"], ["--pose does not take"]),
    "no tf": ([*JOINTS, "--tf", "world", "base_link"], ["no /tf topic"]),
    "tick field not in the type": (["--ticks", "/joint_states", "--left-field", "left_ticks", "--right-field",
                                    "position[1]", "--ticks-per-rev", "600", *POSE],
                                   ["no field left_ticks"]),
    "ticks are not integers": (["--ticks", "/joint_states", "--left-field", "position[0]", "--right-field",
                                "position[1]", "--ticks-per-rev", "600", *POSE],
                               ["not an integer count", "--joints"]),
    "tick index out of range": (["--ticks", "/joint_states", "--left-field", "position[5]", "--right-field",
                                 "position[1]", "--ticks-per-rev", "600", *POSE],
                                ["no field position[5]"]),
    "bad field path": (["--ticks", "/joint_states", "--left-field", "a..b", "--right-field", "position[1]",
                        "--ticks-per-rev", "600", *POSE], ["not a field path"]),
    "split outside": ([*JOINTS, *POSE, "--split", "500"], ["--split 500 lies outside the data"]),
    "validation too long": ([*JOINTS, *POSE, "--validation-last", "900"], ["--validation-last 900"]),
    "no wheels": ([*POSE], ["--joints TOPIC, --ticks TOPIC or --speeds"]),
    "no truth": ([*JOINTS], ["--pose TOPIC or --tf PARENT CHILD"]),
}  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_bad_options(case, bags, tmp_path, capsys):
    args, words = CASES[case]
    out = tmp_path / "out"
    code = _import(bags["mcap"], out, *args, "--profile", "khepera2")
    _one_line_error(capsys, code, *words)
    assert not out.exists()


def test_bad_robot_and_folder(bags, tmp_path, capsys):
    _one_line_error(capsys, _import(bags["mcap"], tmp_path / "a", *JOINTS, *POSE), "give the robot")
    code = _import(bags["mcap"], tmp_path / "b", *JOINTS, *POSE, "--profile", "no-such-robot")
    _one_line_error(capsys, code, "no-such-robot")
    yaml = tmp_path / "c.yaml"
    yaml.write_text("my_controller:\n  ros__parameters:\n    wheel_radius: 0.05\n", encoding="utf-8")
    code = _import(bags["mcap"], tmp_path / "c", *JOINTS, *POSE, "--from-yaml", str(yaml))
    _one_line_error(capsys, code, "no wheel_separation", "--nominal")
    yaml.write_text("a: [unclosed\n", encoding="utf-8")
    _one_line_error(
        capsys, _import(bags["mcap"], tmp_path / "c", *JOINTS, *POSE, "--from-yaml", str(yaml)), "YAML"
    )
    ticks = ["--ticks", "/joint_states", "--left-field", "position[0]", "--right-field", "position[1]"]
    code = _import(bags["mcap"], tmp_path / "d", *ticks, *POSE, "--nominal", "0.01,0.01,0.05")
    _one_line_error(capsys, code, "--ticks-per-rev")
    (tmp_path / "exists").mkdir()
    code = _import(bags["mcap"], tmp_path / "exists", *JOINTS, *POSE, "--profile", "khepera2")
    _one_line_error(capsys, code, "already exists")
    _one_line_error(capsys, _import(tmp_path / "nope.bag", tmp_path / "e", *JOINTS, *POSE, "--profile",
                                    "khepera2"), "no such bag")  # fmt: skip
    _one_line_error(capsys, main(["import", "rosbag", str(bags["mcap"])]), "--out DIR")


def bags_drifting_tilt(original: Path, tmp_path: Path) -> Path:
    """The poses of a body whose roll drifts by 15 degrees over the session: not fixed to a robot."""
    source = load(original)
    bag = tmp_path / "drift"
    ok = np.flatnonzero(source.poses.is_ok)
    with BagWriter(bag, "mcap") as w:
        for i, t in enumerate(source.encoders.t):
            ns = BASE_NS + round(float(t) * NS)
            angles = [
                source.encoders.left[i] * 2 * math.pi / 600,
                source.encoders.right[i] * 2 * math.pi / 600,
            ]
            w.write("/joint_states", w.joint_state(ns, [LEFT, RIGHT], angles), ns)
        for j, i in enumerate(ok):
            ns = BASE_NS + round(float(source.poses.t[i]) * NS)
            q = yaw_quaternion(float(source.poses.theta[i]), math.radians(15.0) * j / ok.size)
            w.write(
                "/mocap/pose", w.pose("pose", ns, float(source.poses.x[i]), float(source.poses.y[i]), q), ns
            )
    return bag


def test_bags_whose_data_cannot_make_a_session(original, tmp_path, capsys):
    late = session_to_bag(original, tmp_path / "late", "mcap", pose_offset_ns=1000 * NS)
    code = _import(late, tmp_path / "a", *JOINTS, *POSE, "--profile", "khepera2")
    line = _one_line_error(
        capsys, code, "do not overlap in time", "/joint_states", "/mocap/pose", "--stamps receive"
    )
    assert "--pose-offset" not in line  # that is import csv's
    code = _import(
        bags_drifting_tilt(original, tmp_path), tmp_path / "b", *JOINTS, *POSE, "--profile", "khepera2"
    )
    _one_line_error(capsys, code, "/mocap/pose", "tilt against the floor changes with time")
    zero = session_to_bag(original, tmp_path / "zero", "mcap", zero_stamps=True)
    code = _import(zero, tmp_path / "c", *JOINTS, *POSE, "--profile", "khepera2")
    _one_line_error(capsys, code, "header stamps", "all zero", "--stamps receive")
    assert _import(zero, tmp_path / "d", *JOINTS, *POSE, "--profile", "khepera2", "--stamps", "receive") == 0
    capsys.readouterr()
    tf = session_to_bag(original, tmp_path / "tf", "mcap", truth="tf")
    code = _import(tf, tmp_path / "e", *JOINTS, "--tf", "world", "robot", "--profile", "khepera2")
    _one_line_error(capsys, code, "no transform from 'world' to 'robot'", "world -> base_link")
    for folder in "abce":
        assert not (tmp_path / folder).exists()


def test_a_type_the_bag_does_not_define(original, tmp_path, capsys):
    """A ROS 2 bag without the definition of its custom type (older ROS 2 releases store none)."""
    bag = session_to_bag(original, tmp_path / "custom", "sqlite3", wheels="ticks")
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as con:
        con.execute("DELETE FROM message_definitions WHERE topic_type LIKE 'labtool_test/%'")
    ticks = ["--ticks", "/wheel_ticks", "--left-field", "left_ticks", "--right-field", "right_ticks"]
    code = _import(bag, tmp_path / "out", *ticks, *POSE, "--profile", "khepera2")
    _one_line_error(capsys, code, "labtool_test/msg/WheelTicks", "cannot be read")
    assert main(["import", "rosbag", str(bag), "--list"]) == 0
    assert "cannot be read" in capsys.readouterr().out
