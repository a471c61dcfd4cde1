"""The onboard calibration (issue 23, docs/onboard.md): the robot's gyro and a tape-measured run.

Simulated sessions without a camera (`labtool simulate --reference imu`), whose truth and gyro
bias are known, and the example ROS 2 bag of tests/fixtures/onboard (written by its make_bag.py
with rosbags, not by labtool), imported and estimated.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from bag_cases import BASE_NS, LEFT, NS, RIGHT, BagWriter

from labtool.cli import main
from labtool.errors import SessionError
from labtool.estimation import estimate_session
from labtool.estimation.methods import gyro
from labtool.estimation.preparation.stages import estimation_phases
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.session.data import MAX_RATE
from labtool.session.reader import load
from labtool.simulation.core import MIN_TAPE_STD, LabConfig, Segment, simulate_segments
from labtool.simulation.segments import arc
from labtool.simulation.sessions import SimulationConfig, simulate_session

FIXTURE = Path(__file__).parent / "fixtures" / "onboard"
BIAS = math.radians(-0.4)


@pytest.fixture(scope="module")
def onboard(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("onboard") / "imu"
    config = SimulationConfig(reference="imu", duration=40.0, validation=0.0, seed=4, gyro_bias=BIAS)
    return simulate_session(out, config)


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def without_distances(folder: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "no-tape"
    shutil.copytree(folder, copy)
    manifest = json.loads((copy / "session.json").read_text())
    manifest.pop("distances")
    manifest["id"] = copy.name
    (copy / "session.json").write_text(json.dumps(manifest))
    return copy


def test_gyro_and_one_measured_run_recover_the_truth_and_the_bias(onboard: Path) -> None:
    assert not (onboard / "poses.csv").exists() and not (onboard / "camera.json").exists()
    data = load(onboard)
    assert data.imu is not None and len(data.imu) > 5000 and len(data.distances) == 1
    res = estimate_session(data)
    assert res.ok and list(res.estimates) == ["gyro"] and res.default == "gyro"
    est = res.estimates["gyro"]
    truth = data.truth
    assert truth is not None
    z = (est.params.as_array() - truth.as_array()) / est.std
    assert np.all(np.abs(z) < 3.5), z
    assert est.std[0] < 2e-5  # a tape of 1 mm over a metre: about 0.1 % of the radii
    bias_z = (est.diagnostics["gyro_bias"] - BIAS) / est.diagnostics["gyro_bias_std"]
    assert abs(bias_z) < 3.5 and est.diagnostics["gyro_bias_std"] < math.radians(0.03)
    assert 0.8 < est.diagnostics["gyro_sigma"] / math.radians(0.2) < 1.2
    # The reported bound is the fit's own covariance; the yardstick is the bound at the true noise.
    wheels = angles_from_counts(data.encoders, data.ticks_per_rev)
    spans = [(p.t0, p.t1) for p in estimation_phases(data)]
    rounding = est.diagnostics["rounding_share"]
    crlb = gyro.bound(wheels, data.imu, spans, data.distances, truth, math.radians(0.2), rounding)
    assert res.crlb is not None and np.allclose(res.crlb.std, np.sqrt(np.diag(crlb)), rtol=0.15)
    assert any("scale factor cannot be told from the wheelbase" in w for w in res.warnings)
    obj = res.to_json()
    assert obj["noise"]["model"].startswith("gyro") and obj["methods"]["gyro"]["gyro"]["bias"] < 0


@pytest.mark.parametrize("rate", ["1e300", "100", "10", "3"])
def test_one_wild_gyro_sample_is_dropped_counted_and_said(onboard: Path, tmp_path: Path, rate: str) -> None:
    """One glitch row in 18705 (review of issue 23): beyond MAX_RATE the reader drops it, below it the
    increment screen does; either way the estimate stays at the truth and the user is told."""
    folder = tmp_path / "glitch"
    shutil.copytree(onboard, folder)
    lines = (folder / "imu.csv").read_text().splitlines()
    t = lines[3000].split(",")[0]
    lines[3000] = f"{t},{rate}"
    (folder / "imu.csv").write_text("\n".join(lines) + "\n")
    data = load(folder)
    res = estimate_session(data)
    est = res.estimates["gyro"]
    assert data.truth is not None
    z = (est.params.as_array() - data.truth.as_array()) / est.std
    assert np.all(np.abs(z) < 3.5), z
    assert 0.8 < est.diagnostics["gyro_sigma"] / math.radians(0.2) < 1.2
    if float(rate) > MAX_RATE:
        assert len(data.imu or ()) == len(load(onboard).imu or ()) - 1
        assert any("1 of" in w and "faster than a robot turns" in w for w in data.warnings)
    else:
        assert 1 <= res.checks["gyro_wild_increments"] <= 2
        assert any("gyro increments were wild" in w for w in res.warnings)


def test_a_clean_session_loses_no_increment(onboard: Path) -> None:
    res = estimate_session(load(onboard))
    assert res.checks["gyro_wild_increments"] == 0


def test_without_a_distance_the_scale_is_named_and_estimate_exits_5(
    onboard: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = without_distances(onboard, tmp_path)
    rc, out, err = run(capsys, "estimate", str(folder), "--no-write")
    assert rc == 5 and not out
    line = err.strip().split("\n")[-1]
    assert "No tape-measured distance" in line and "neither radius nor the wheelbase" in line
    # The same run measured afterwards, given on the command line: identified, and recorded.
    run0 = load(onboard).distances[0]
    text = f"{run0.t0},{run0.t1},{run0.metres}"
    rc, out, _ = run(capsys, "estimate", str(folder), "--no-write", "--json", "--distance", text)
    used = json.loads(out)["methods"]["gyro"]["diagnostics"]["distances"]
    assert rc == 0 and used[0]["source"] == "option" and used[0]["metres"] == run0.metres


@pytest.mark.parametrize(
    ("distance", "words"),
    [
        ("5,16,1.0", "was moving at 5 s"),
        ("1.5,1.6,1.0", "rolled only"),
        ("1.5,16", "is not T0,T1,METRES"),
        ("1.5,16,-1", "positive number of metres"),
        ("1.5,999,1.0", "outside the encoder data"),
    ],
)
def test_bad_distances_are_one_sentence_and_exit_2(
    onboard: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], distance: str, words: str
) -> None:
    folder = without_distances(onboard, tmp_path)
    rc = main(["estimate", str(folder), "--no-write", "--distance", distance])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and err.count("\n") == 1, err


def test_the_bias_needs_varied_motion(tmp_path: Path) -> None:
    """Two arcs at one pair of wheel speeds, left and right, never resting: the bias is a mix of them."""
    segments = [Segment("identification", 12.0, arc(12.0, a, b)) for a, b in ((6, 10), (10, 6))]
    folder = simulate_segments(tmp_path / "arcs", segments, LabConfig(reference="imu", seed=2))
    res = estimate_session(load(folder))
    assert not res.ok
    assert "tell the gyro's bias from r_right/wheelbase" in res.message
    assert "no tape-measured distance" in res.message


def test_imu_and_distances_in_the_session_format(onboard: Path, tmp_path: Path) -> None:
    folder = tmp_path / "s"
    shutil.copytree(onboard, folder)
    manifest = json.loads((folder / "session.json").read_text())
    manifest["id"] = "s"
    for bad, words in [
        ({"t0": 3, "t1": 2, "metres": 1.0}, "must be before t1"),
        ({"t0": 1, "t1": 2, "metres": "1.0"}, "metres is '1.0'"),
        ({"t0": 1, "t1": 2, "metres": 1.0, "std": 0}, "std 0 must be a positive"),
        ({"t0": 1, "t1": 900, "metres": 1.0}, "lies outside the data"),
        ("1,2,1.0", "must be an object"),
    ]:
        (folder / "session.json").write_text(json.dumps({**manifest, "distances": [bad]}))
        with pytest.raises(SessionError, match=words):
            load(folder)
    (folder / "session.json").write_text(json.dumps(manifest))
    rows = (folder / "imu.csv").read_text().split("\n")
    rows[3] = rows[3].split(",")[0] + ",fast"
    (folder / "imu.csv").write_text("\n".join(rows))
    with pytest.raises(SessionError, match=r"imu\.csv: line 4"):
        load(folder)


def test_example_bag_imports_with_its_gyro_and_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expected = json.loads((FIXTURE / "expected.json").read_text())
    words = expected["command"].split()[1:]  # without "labtool"
    out = tmp_path / "imported"
    words[words.index("SESSION")] = str(out)
    words[words.index("turtlebot-imu")] = str(FIXTURE / "turtlebot-imu")
    assert main(words) == 0
    capsys.readouterr()
    data = load(out)
    assert data.imu is not None and data.imu.yaw is None and len(data.poses) == 0
    assert data.manifest["source"]["imu"]["yaw"].startswith("none")
    res = estimate_session(data)
    est = res.estimates["gyro"]
    truth = np.array([expected["truth"][k] for k in ("r_right", "r_left", "wheelbase")])
    assert np.all(np.abs(est.params.as_array() - truth) < 3.5 * est.std)
    assert abs(est.diagnostics["gyro_bias"] - expected["gyro_bias"]) < 4 * est.diagnostics["gyro_bias_std"]
    # The gyro's topic must be a sensor_msgs/Imu: one sentence, exit 2.
    words[words.index("/imu")] = "/joint_states"
    words[words.index(str(out))] = str(tmp_path / "other")
    assert main(words) == 2
    err = capsys.readouterr().err
    assert "which --imu does not take" in err and err.count("\n") == 1


def test_a_taped_run_given_twice_or_while_moving_is_refused_wherever_it_comes_in(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The same run twice would count its wheel data twice and narrow the interval by sqrt 2; one whose
    # ends are not at rest is not what a tape measured. import, estimate and add-distance refuse alike.
    expected = json.loads((FIXTURE / "expected.json").read_text())
    words = expected["command"].split()[1:]
    words[words.index("turtlebot-imu")] = str(FIXTURE / "turtlebot-imu")
    run = words[words.index("--distance") + 1]
    twice = [*words, "--distance", run]
    twice[twice.index("SESSION")] = str(tmp_path / "twice")
    assert main(twice) == 2
    err = capsys.readouterr().err
    assert "overlaps --distance" in err and err.count("\n") == 1, err
    assert not (tmp_path / "twice").exists()
    moving = [*words]
    moving[moving.index(run)] = "5,13.4651,0.6"
    moving[moving.index("SESSION")] = str(tmp_path / "moving")
    assert main(moving) == 2
    err = capsys.readouterr().err
    assert "the robot was moving at 5 s" in err and err.count("\n") == 1, err
    once = [*words]
    once[once.index("SESSION")] = str(tmp_path / "once")
    assert main(once) == 0
    capsys.readouterr()
    assert main(["estimate", str(tmp_path / "once"), "--distance", run, "--no-write"]) == 2
    err = capsys.readouterr().err
    assert "overlaps distances[0]" in err and err.count("\n") == 1, err


def test_a_gyro_that_misses_the_wheels_is_named_by_its_topic(tmp_path: Path, capsys) -> None:
    """A gyro-only bag whose IMU was stamped on another clock: the one line names the IMU's topic and
    span beside the wheels', as it names a pose topic's (issue: it read "the gyro (, 1000.0 s ...)")."""
    bag = tmp_path / "apart"
    with BagWriter(bag, "mcap") as w:
        for i in range(41):  # 2 s of both streams at 20 Hz, the gyro's 1000 s later
            ns = BASE_NS + i * NS // 20
            w.write("/joint_states", w.joint_state(ns, [LEFT, RIGHT], [0.1 * i, 0.1 * i]), ns)
            w.write("/imu", w.imu(ns + 1000 * NS, 0.0), ns + 1000 * NS)
    wheels = ("--joints", "/joint_states", "--left-joint", LEFT, "--right-joint", RIGHT)
    robot = ("--profile", "turtlebot3_burger", "--out", str(tmp_path / "s"))
    rc, out, err = run(capsys, "import", "rosbag", str(bag), *wheels, "--imu", "/imu", *robot)
    assert rc == 2 and out == "" and err.count("\n") == 1, err
    assert "the wheels (/joint_states, 0.0 s to 2.0 s) and the gyro (/imu, 1000.0 s to 1002.0 s)" in err
    assert "do not overlap in time" in err and not (tmp_path / "s").exists()


def test_a_distance_too_large_for_a_float_is_one_line_everywhere(
    onboard: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 1 followed by 400 zeros parses as an int whose isfinite overflows: the session format's one
    # number rule (session/format.py is_number) refuses it for info, estimate and sessions alike.
    folder = tmp_path / "huge"
    shutil.copytree(onboard, folder)
    manifest = json.loads((folder / "session.json").read_text())
    manifest["id"] = folder.name
    manifest["distances"][0]["t0"] = 10**400
    (folder / "session.json").write_text(json.dumps(manifest))
    for words in (["info", str(folder)], ["estimate", str(folder), "--no-write"]):
        rc, _, err = run(capsys, *words)
        assert rc == 2 and "distances[0].t0 is 1000" in err and "must be a number" in err
        assert err.count("\n") == 1, err
    rc, out, _ = run(capsys, "sessions", str(tmp_path))
    assert rc == 0 and "huge" in out and "unreadable" in out


def test_gyro_sessions_pool_by_their_information_and_a_mixed_pool_exits_5(
    onboard: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Two gyro sessions (review of issue 23: pooled, they printed an empty table with "ok": true).
    other = simulate_session(
        tmp_path / "imu2",
        SimulationConfig(reference="imu", duration=40.0, validation=0.0, seed=5, gyro_bias=BIAS),
    )
    alone = [estimate_session(load(f)).estimates["gyro"] for f in (onboard, other)]
    rc, out, _ = run(capsys, "estimate", str(onboard), str(other), "--json")
    obj = json.loads(out)
    assert rc == 0 and obj["ok"] and obj["default"] == "gyro"
    pooled = obj["methods"]["gyro"]
    truth = load(onboard).truth
    assert truth is not None
    std = np.sqrt(np.diag(np.array(pooled["cov"])))
    values = np.array([pooled[k] for k in ("r_right", "r_left", "wheelbase")])
    assert np.all(np.abs(values - truth.as_array()) / std < 3.5)
    assert np.all(std < np.minimum(alone[0].std, alone[1].std))  # two sessions know more than one
    assert obj["crlb"] is not None and set(obj["noise"]["gyro_sigma"]) == {"imu", "imu2"}
    positions = simulate_session(
        tmp_path / "pos", SimulationConfig(reference="positions", duration=40.0, validation=0.0, seed=5)
    )
    rc, out, err = run(capsys, "estimate", str(onboard), str(positions), "--json")
    assert rc == 5 and json.loads(out)["ok"] is False
    assert err.strip().splitlines()[-1].startswith("labtool: No method ran in every session"), err


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (["--tape-std", "0"], "--tape-std 0: give a number above 0"),
        (["--run-length", "0.05", "--tape-std", "0.1"], "shorter than 10 times --tape-std"),
    ],
)
def test_a_tape_std_of_zero_or_a_run_within_its_noise_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str], words: str
) -> None:
    out = tmp_path / "s"
    rc, _, err = run(capsys, "simulate", "--reference", "imu", "--duration", "5", "--out", str(out), *options)
    assert rc == 2 and words in err and err.count("\n") == 1 and not out.exists(), err


def test_a_noise_free_gyro_session_loads_and_gives_the_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # --noise-free wrote "std": 0.0, which the reader refuses: its tape now carries MIN_TAPE_STD.
    out = tmp_path / "nf"
    rc, _, _ = run(
        capsys, "simulate", "--reference", "imu", "--noise-free", "--duration", "40", "--out", str(out)
    )
    data = load(out)
    assert rc == 0 and data.distances[0].std == MIN_TAPE_STD and data.truth is not None
    est = estimate_session(data).estimates["gyro"]
    assert np.all(np.abs(est.params.as_array() / data.truth.as_array() - 1) < 2e-4)


def test_a_gyro_without_samples_is_named_and_a_tape_without_a_gyro_is_said(
    onboard: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "empty-gyro"
    shutil.copytree(onboard, folder)
    (folder / "imu.csv").write_text("t,yaw_rate\n")
    rc, _, err = run(capsys, "estimate", str(folder), "--no-write")
    assert rc == 5 and "The gyro (imu.csv) holds 0 sample(s)" in err.strip().splitlines()[-1], err
    # A camera session given a taped run: the run is for a gyro, and the estimate says it left it out.
    camera = simulate_session(tmp_path / "cam", SimulationConfig(duration=20.0, validation=0.0, seed=5))
    rc, out, err = run(capsys, "estimate", str(camera), "--no-write", "--json", "--distance", "5,6,0.5")
    assert rc == 0 and any("used only with a gyro (imu.csv)" in w for w in json.loads(out)["warnings"]), err
