"""Robots and markers as they are built, from the command line: --profile on simulate, plan and run,
--marker on simulate (the true marker), run (the tracker's) and replay --retrack, and several
sessions of one robot pooled by `labtool estimate S1 S2 ...` (docs/cli.md)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from labtool.capture.rig import RigSpec
from labtool.capture.run import RunRequest, run_session
from labtool.cli import main
from labtool.estimation import estimate_session
from labtool.estimation.pooling import estimate_sessions
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.profiles import load_profile, profile_toml
from labtool.planning.choice import phase_plans
from labtool.session.format import RESULTS
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session


def _run(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


# --------------------------------------------------------------------------- the marker's pose


def test_simulate_marker_moves_the_true_marker_and_estimate_finds_it(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "offset"
    rc, _, _ = _run(
        capsys, "simulate", "--out", str(folder), "--duration", "80", "--validation", "20",
        "--marker", "0.04,0.008,-0.006,2.5", "--seed", "5",
    )  # fmt: skip
    assert rc == 0
    manifest = json.loads((folder / "session.json").read_text())
    assert manifest["simulation"]["marker"]["forward"] == 0.008
    assert manifest["camera"]["marker"]["forward"] == 0.0  # the tracker was told the profile's
    rc, out, _ = _run(capsys, "estimate", str(folder), "--json")
    assert rc == 0
    obj = json.loads(out)
    marker = obj["methods"]["ml"]["marker"]
    assert marker["estimated"] and obj["identifiability"]["marker"] is True
    assert marker["forward"] == pytest.approx(0.008, abs=3e-4)
    assert marker["left"] == pytest.approx(-0.006, abs=3e-4)
    assert marker["yaw"] == pytest.approx(math.radians(2.5), abs=math.radians(0.2))
    assert obj["methods"]["paper"]["marker"]["estimated"]  # paper's linear step 2 finds it too
    truth = load(folder).truth.as_array()
    ml = obj["methods"]["ml"]
    for i, name in enumerate(("r_right", "r_left", "wheelbase")):
        assert abs(ml[name] - truth[i]) < 4 * ml["std"][name]
    rc, out, _ = _run(capsys, "estimate", str(folder))
    assert "marker on the robot (ml): forward 8." in out


@pytest.fixture(scope="module")
def mismeasured(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fast run through the real tracker: the marker sits 8 mm ahead of the axle, turned 2 degrees,
    and the tracker was told it is centred. Identification only: the marker is estimated from it."""
    profile = load_profile("khepera2")
    folder = tmp_path_factory.mktemp("run") / "mismeasured"
    plans = phase_plans(profile, path="generic", duration=12.0, validation=0.0, seed=3, shape={"bound": 0.3})
    true = MarkerMount(0.04, 0.008, 0.0, math.radians(2.0))
    rig = RigSpec(seed=3, image_size=(640, 480), true_marker=true)
    outcome = run_session(RunRequest(plans=plans, profile=profile, rig=rig, component="test", out=folder))
    assert outcome.status == "complete", outcome.reason
    return folder


def test_run_records_the_marker_it_tracked_with_and_ml_finds_the_real_one(mismeasured: Path) -> None:
    data = load(mismeasured)
    recorded = data.manifest["camera"]["marker"]
    assert {"forward", "left", "yaw", "axle_offset", "heading_offset"} <= set(recorded)
    assert data.manifest["simulation"]["marker"]["forward"] == 0.008
    est = estimate_session(data).estimates["ml"]
    assert est.marker is not None and est.marker.estimated
    mount = est.marker.mount
    assert mount.forward == pytest.approx(0.008, abs=5e-4) and abs(mount.left) < 5e-4
    assert mount.yaw == pytest.approx(math.radians(2.0), abs=math.radians(0.3))


def test_replay_retrack_with_the_measured_marker_puts_the_poses_on_the_axle(
    mismeasured: Path, tmp_path: Path, capsys
) -> None:
    import shutil

    folder = tmp_path / "copy"
    shutil.copytree(mismeasured, folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    rc, out, err = _run(capsys, "replay", str(folder), "--retrack", "--marker", "0.04,0.008,0,2", "--json")
    assert rc == 0, err
    obj = json.loads(out)
    told = {"separation": 0.04, "forward": 0.008, "left": 0.0, "yaw": math.radians(2)}
    assert obj["replay"]["marker"] == told
    m = obj["methods"]["ml"]["marker"]
    # Told right, the tracker's poses are the axle's: nothing left to correct, the same mount reported.
    assert abs(m["correction"]["forward"]) < 5e-4 and abs(m["correction"]["yaw"]) < math.radians(0.3)
    assert m["configured"]["forward"] == 0.008 and m["forward"] == pytest.approx(0.008, abs=5e-4)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # replay writes nothing


# --------------------------------------------------------------------------- --profile


def test_simulate_and_plan_take_a_profile_and_the_manifest_records_its_ticks(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "tb3"
    args = ("--out", str(folder), "--profile", "turtlebot3_burger", "--duration", "40")
    rc, _, _ = _run(capsys, "simulate", *args)
    assert rc == 0
    robot = json.loads((folder / "session.json").read_text())["robot"]
    assert robot["model"] == "turtlebot3_burger" and robot["ticks_per_rev"] == 4096
    assert robot["nominal"] == {"r_right": 0.033, "r_left": 0.033, "wheelbase": 0.16}
    rc, out, _ = _run(capsys, "plan", "--profile", "epuck", "--path", "spin-and-line", "--json")
    assert rc == 0
    obj = json.loads(out)
    khepera = json.loads(_run(capsys, "plan", "--path", "spin-and-line", "--json")[1])
    assert obj["profile"] == "epuck" and khepera["profile"] == "khepera2"
    # The e-puck's wheels are 2.6 times the Khepera's: its predicted bound is another.
    bounds = (obj["paths"][0]["crlb"]["r_right"], khepera["paths"][0]["crlb"]["r_right"])
    assert bounds[0] != pytest.approx(bounds[1], rel=0.1)


def test_run_takes_a_users_profile_file(tmp_path: Path, capsys) -> None:
    """A Khepera with a finer encoder, from a user's TOML: driven, recorded with its ticks, estimated."""
    path = tmp_path / "fine.toml"
    fine = dataclasses.replace(load_profile("khepera2"), ticks_per_rev=1200, model="khepera2-fine")
    path.write_text(profile_toml(fine))
    folder = tmp_path / "fine"
    rc, out, err = _run(
        capsys, "run", "--fast", "--profile", str(path), "--duration", "10", "--validation", "0",
        "--image-size", "640x480", "--out", str(folder), "--json",
    )  # fmt: skip
    assert rc == 0, err
    data = load(folder)
    assert data.manifest["robot"]["model"] == "khepera2-fine" and data.ticks_per_rev == 1200
    ml = json.loads(out)["methods"]["ml"]
    assert ml["r_right"] == pytest.approx(data.truth.r_right, rel=3e-3)


def test_run_refuses_a_profile_without_a_driver(tmp_path: Path, capsys) -> None:
    cam = tmp_path / "camera.json"
    cam.write_text("{}")
    rc, _, err = _run(capsys, "run", "--robot", "/dev/null", "--camera", "0", "--profile", "epuck")
    assert rc == 2 and "no driver for the GCtronic e-puck" in err and "simulate" in err
    rc, _, err = _run(capsys, "run", "--profile", "turtlebot3_burger", "--fast")
    assert rc == 2 and "mock robot is a simulated Khepera II" in err


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("simulate", "--out", "{tmp}/x", "--marker", "0.04,x"), "is not SEP,FORWARD,LEFT"),
        (("simulate", "--out", "{tmp}/x", "--marker", "0.04,0.9,0"), "within 0.5 m of the axle"),
        (("run", "--marker", "4,0,0"), "LED separation 4 m"),
        (("run", "--marker", "0.04,0,0,200"), "within 180 degrees"),
        (("replay", "{tmp}", "--retrack", "--marker", "0.04"), "is not SEP,FORWARD,LEFT"),
        (("plan", "--profile", "nosuch"), "robot profile 'nosuch' not found"),
        (("simulate", "--out", "{tmp}/x", "--profile", "{tmp}/bad.toml"), "not valid TOML"),
        (("run", "--profile", "{tmp}"), "is a folder"),
        (("simulate", "--out", "{tmp}/x", "--profile", "{tmp}/short.toml"), "not a valid robot profile"),
    ],
)
def test_bad_marker_and_profile_values_get_one_sentence(tmp_path: Path, capsys, args, words) -> None:
    (tmp_path / "bad.toml").write_text("model = [unclosed\n")
    (tmp_path / "short.toml").write_text('model = "x"\nticks_per_rev = 100\n')
    rc, out, err = _run(capsys, *(a.format(tmp=tmp_path) for a in args))
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("labtool: ") and words in err, err
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------- several sessions, one robot


@pytest.fixture(scope="module")
def three(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three sessions of one robot: other seeds, another marker each, one without a validation phase."""
    root = tmp_path_factory.mktemp("pool")
    out = []
    for i in range(3):
        mount = MarkerMount(0.04, 0.004 * i, -0.003, math.radians(i))
        cfg = SimulationConfig(duration=60, validation=0 if i == 2 else 20, seed=30 + i, marker=mount)
        out.append(simulate_session(root / f"s{i}", cfg))
    return out


def test_the_pooled_estimate_is_the_sessions_together(three: list[Path]) -> None:
    datas = [load(f) for f in three]
    singles = [estimate_session(d).estimates["ml"] for d in datas]
    res = estimate_sessions(datas)
    assert res.ok and res.sessions == ["s0", "s1", "s2"]
    pooled = res.estimates["ml"]
    # To first order the joint fit is the inverse-covariance mean of the sessions' own fits...
    infos = [np.linalg.inv(e.cov) for e in singles]
    weighted = sum(i @ e.params.as_array() for i, e in zip(infos, singles, strict=True))
    mean = np.linalg.solve(sum(infos), weighted)
    assert np.all(np.abs(pooled.params.as_array() - mean) < 0.3 * pooled.std)
    # ... with the information of all three: the std shrinks as the summed information says.
    assert np.allclose(pooled.std, np.sqrt(np.diag(np.linalg.inv(sum(infos)))), rtol=0.1)
    assert np.all(pooled.std < np.min([e.std for e in singles], axis=0))
    truth = datas[0].truth.as_array()
    assert np.all(np.abs(pooled.params.as_array() - truth) < 4 * pooled.std)
    # Each session keeps its own marker.
    markers = res.to_json()["methods"]["ml"]["marker"]
    assert markers["s2"]["forward"] == pytest.approx(0.008, abs=3e-4)
    assert markers["s0"]["forward"] == pytest.approx(0.0, abs=3e-4)


def test_estimate_pools_sessions_writes_nothing_into_them_and_validates_each(
    three: list[Path], tmp_path: Path, capsys
) -> None:
    before = [{p.name: p.read_bytes() for p in f.iterdir()} for f in three]
    out_file = tmp_path / "pooled.json"
    rc, out, err = _run(capsys, "estimate", *map(str, three), "--json", "--out", str(out_file))
    assert rc == 0, err
    obj = json.loads(out)
    assert obj["sessions"] == ["s0", "s1", "s2"] and obj["session"] == "s0+s1+s2"
    assert json.loads(out_file.read_text()) == obj
    assert set(obj["validation"]) == {"s0", "s1"}  # s2 has no validation phase
    assert set(obj["validation"]["s0"]) >= {"nominal", "ml", "paper"}
    assert obj["validation"]["s1"]["ml"]["pos_rms"] < obj["validation"]["s1"]["nominal"]["pos_rms"] / 5
    assert obj["default"] == "ml" and set(obj["crlb"]) >= {"r_right", "r_left", "wheelbase"}
    assert [{p.name: p.read_bytes() for p in f.iterdir()} for f in three] == before
    assert not any((f / RESULTS).exists() for f in three)
    rc, out, _ = _run(capsys, "estimate", *map(str, three))
    assert rc == 0 and "ml (s0)" in out and "marker in session s1 (ml): forward " in out
    assert "the Cramér-Rao bound of these sessions' paths" in " ".join(out.split())


def test_sessions_of_different_robots_are_not_pooled(three: list[Path], tmp_path: Path, capsys) -> None:
    other = simulate_session(tmp_path / "tb3", SimulationConfig(duration=30, validation=0, profile="epuck"))
    rc, _, err = _run(capsys, "estimate", str(three[0]), str(other))
    assert rc == 2 and "different nominal parameters" in err and err.count("\n") == 1
