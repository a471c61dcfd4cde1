"""A robot that does not behave as a differential drive -- it slides sideways -- is named before any
fit (`checks.lateral_motion`, issue 21), and no other check blames slip or the camera for it.

The sessions slide in the simulated world itself (`LabConfig.strafe`: bursts of 1-3 s either way),
so the same reader, screen and checks see them as they would a real recording.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from labtool.cli import main
from labtool.estimation import estimate_session
from labtool.estimation.checks import LATERAL_SHARE, lateral_motion
from labtool.estimation.preparation import estimation_phases, prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.kinematics.marker import MarkerMount
from labtool.session.reader import load
from labtool.simulation.core import LabConfig, Segment, simulate_segments
from labtool.simulation.segments import spin
from labtool.simulation.sessions import SimulationConfig, simulate_session
from labtool.simulation.skid import SkidConfig, simulate_skid_session


def _session(tmp_path: Path, name: str, **config: object) -> Path:
    return simulate_session(
        tmp_path / name, SimulationConfig(**{"duration": 60, "validation": 0, "seed": 1, **config})
    )


def _lateral(folder: Path):
    data = load(folder)
    wheels = angles_from_counts(data.encoders, data.ticks_per_rev)
    return lateral_motion(prepare_tracks(data, estimation_phases(data), wheels))


def _estimate(capsys: pytest.CaptureFixture[str], folder: Path) -> tuple[int, dict, str]:
    rc = main(["estimate", str(folder), "--json", "--no-write"])
    out, err = capsys.readouterr()
    return rc, json.loads(out), err


def test_a_robot_that_slides_a_tenth_of_the_time_is_refused_in_one_sentence(tmp_path: Path, capsys) -> None:
    folder = _session(tmp_path, "strafe", strafe=0.1, strafe_speed=0.03)
    bursts = load(folder).manifest["simulation"]["strafe"]["bursts"]
    assert 0.09 < sum(b - a for a, b, _ in bursts) / 60 < 0.11
    rc, obj, err = _estimate(capsys, folder)
    assert rc == 5 and obj["ok"] is False and obj["methods"] == {}
    found = obj["checks"]["lateral_motion"]
    assert found["verdict"] == "refused" and LATERAL_SHARE < found["share"] < 0.2
    assert 0.015 < found["speed"] < 0.035  # m/s, the bursts' 30 mm/s seen through 1 s windows
    message = obj["identifiability"]["message"]
    assert err.splitlines()[-1] == f"labtool: {message}"
    assert "moved sideways" in message and "no differential" in message
    assert not any(word in message for word in ("slip", "wild", "wiring", "calibration"))


def test_the_same_robot_without_sliding_passes(tmp_path: Path, capsys) -> None:
    rc, obj, _ = _estimate(capsys, _session(tmp_path, "clean"))
    assert rc == 0 and obj["checks"]["lateral_motion"]["verdict"] == "ok"
    assert obj["checks"]["lateral_motion"]["share"] == 0.0


def test_slipping_wheels_are_not_sliding(tmp_path: Path) -> None:
    """Slip (a random walk in the wheels' travel) and a skid-steer's turns under motion capture
    (1-8 % of the turning lost, the body skidding about a point 30 mm ahead) pass."""
    res = estimate_session(load(_session(tmp_path, "slip", slip=0.003)), ["paper"], validation=False)
    assert res.ok and res.checks["lateral_motion"]["verdict"] == "ok"
    skid = _lateral(simulate_skid_session(tmp_path / "skid", SkidConfig(seed=2)))
    assert skid.verdict == "ok" and skid.windows >= 35
    assert abs(skid.offset - 0.03) < 0.002  # the skid point is a centre of rotation off the axle


def test_a_marker_ahead_of_the_axle_turning_on_the_spot_is_not_sliding(tmp_path: Path) -> None:
    """Spinning, a marker 20 mm ahead of the axle circles: 20 mm/s sideways at 1 rad/s, which a check
    blind to the offset would call sliding. The fit takes it for the offset it is."""
    told = MarkerMount(0.04, 0.0, 0.0, 0.0)
    true = MarkerMount(0.04, 0.02, 0.005, math.radians(3))
    segments = [Segment("identification", 12.0, spin(12.0, 8.0)), Segment(None, 0.5)]
    segments += [Segment("identification", 12.0, spin(12.0, 8.0, -1.0))]
    config = LabConfig(seed=3, marker=true, extra_manifest={"camera": {"marker": told.record()}})
    found = _lateral(simulate_segments(tmp_path / "spin", segments, config))
    assert found.verdict == "ok" and found.windows >= 20
    assert abs(found.offset - 0.02) < 0.002
    # The same spins, the body sliding a sixth of the time besides: found all the same.
    config.strafe = 0.15
    slid = _lateral(simulate_segments(tmp_path / "both", segments, config))
    assert slid.verdict == "refused"


def test_a_little_sliding_is_named_and_blamed_instead_of_slip(tmp_path: Path) -> None:
    folder = _session(tmp_path, "little", strafe=0.015, strafe_speed=0.03, seed=4)
    res = estimate_session(load(folder), validation=False)
    assert res.checks["lateral_motion"]["verdict"] == "sideways", res.checks["lateral_motion"]
    assert res.ok and any(w.startswith("the robot moved sideways") for w in res.warnings)
    said = " ".join(res.warnings)
    assert "wheel slip or a camera calibration error" not in said and "do the wheels slip" not in said
