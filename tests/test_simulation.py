"""The one session simulator: whole sessions and segment sessions, read back by a fresh reader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from labtool.cli import main
from labtool.errors import BadInput
from labtool.estimation import estimate_session
from labtool.estimation.methods import paper
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import make_path
from labtool.session.data import SessionData
from labtool.session.reader import load
from labtool.simulation.core import LabConfig, Segment, simulate_segments
from labtool.simulation.segments import endpoint_session, straight
from labtool.simulation.sessions import SimulationConfig, simulate_session

PROFILE = load_profile("khepera2")
NEAR_ROLL_OVER = (2**31 - 400, 2**31 - 900)  # forward driving wraps both counters within seconds


def _commands_follow_the_schedules(folder: Path) -> None:
    """Every command the robot was sent is recorded, rounded as on the wire, and the run ends stopped."""
    data = load(folder)
    cmd = data.commands
    assert cmd is not None and len(cmd) >= len(data.encoders)
    assert np.all(np.diff(cmd.t) >= 0)
    assert (cmd.left[-1], cmd.right[-1]) == (0, 0) and cmd.t[-1] > data.encoders.t[-1]
    for phase in data.phases:
        inside = (cmd.t >= phase.t0 + 0.1) & (cmd.t < phase.t1 - 0.1)
        assert np.any(cmd.left[inside] != 0)  # the phase drove
    moving = (cmd.left != 0) | (cmd.right != 0)
    in_a_phase = np.zeros(len(cmd), dtype=bool)
    for phase in data.phases:
        in_a_phase |= (cmd.t >= phase.t0) & (cmd.t < phase.t1)
    assert not np.any(moving & ~in_a_phase)  # rests are at rest


def test_whole_and_segment_sessions_record_the_same_things(tmp_path: Path) -> None:
    whole = simulate_session(tmp_path / "whole", SimulationConfig(duration=20, validation=10, seed=2))
    ends = endpoint_session(tmp_path / "ends", LabConfig(seed=2), motions=3)
    for folder in (whole, ends):
        _commands_follow_the_schedules(folder)
    a, b = (load(f).manifest for f in (whole, ends))
    assert a["software"]["component"] == "simulate" and b["software"]["component"] == "simulation"
    assert set(a["simulation"]) == set(b["simulation"]) >= {"true", "seed", "noise", "pose0"}
    assert set(a["simulation"]["noise"]) == set(b["simulation"]["noise"])
    assert a["robot"] == b["robot"]


def test_counters_past_the_32_bit_roll_over_are_unwrapped_in_both(tmp_path: Path) -> None:
    """A robot whose counters were set near 2**31: the session's counts run on, the estimate is the same."""
    sched = make_path("generic", 40, PROFILE, seed=6)
    segs = [Segment("identification", sched.duration, sched)]
    base = simulate_segments(tmp_path / "zero", segs, LabConfig(seed=6))
    high = simulate_segments(tmp_path / "high", segs, LabConfig(seed=6, counts0=NEAR_ROLL_OVER))
    whole = simulate_session(
        tmp_path / "whole", SimulationConfig(duration=40, validation=0, seed=6, counts0=NEAR_ROLL_OVER)
    )
    z, h = load(base).encoders, load(high).encoders
    for data in (h, load(whole).encoders):
        for counts, start in ((data.left, NEAR_ROLL_OVER[0]), (data.right, NEAR_ROLL_OVER[1])):
            assert counts[0] - start < 1000 and counts.max() >= 2**31  # ran on past the roll-over
            assert np.abs(np.diff(counts)).max() < 1000  # no jump of 2**32
    assert np.array_equal(h.left - z.left, np.full(len(z), NEAR_ROLL_OVER[0]))
    estimates = []
    for folder in (base, high):
        data = load(folder)
        ts = prepare_tracks(data, [data.phase("identification")], angles_from_counts(data.encoders, 600))
        estimates.append(paper.estimate(ts).params.as_array())
    assert np.allclose(estimates[0], estimates[1], rtol=1e-9)


def test_a_lagging_camera_and_lost_frames_work_in_segment_sessions(tmp_path: Path) -> None:
    cfg = LabConfig(seed=3, camera_delay=0.03, missing=0.25)
    data = load(simulate_segments(tmp_path / "s", [Segment("identification", 10.0, straight(10.0))], cfg))
    status = np.array(data.poses.status)
    assert 0.15 < np.mean(status == "missing") < 0.35
    assert data.poses.t[0] == pytest.approx(0.025 + 0.03, abs=0.005)  # the first frame, stamped late


def test_estimates_from_the_simulator_still_meet_their_truth(tmp_path: Path) -> None:
    folder = simulate_session(tmp_path / "s", SimulationConfig(duration=60, validation=30, seed=9))
    res = estimate_session(load(folder))
    ml = res.estimates["ml"]
    truth = load(folder).truth.as_array()
    assert np.all(np.abs(ml.params.as_array() - truth) < 4 * ml.std)


def test_the_operator_path_and_a_bad_lab_are_refused(tmp_path: Path) -> None:
    with pytest.raises(BadInput, match="simulated session drives one of"):
        simulate_session(tmp_path / "op", SimulationConfig(kind="operator"))
    with pytest.raises(BadInput, match="jitter"):
        simulate_segments(tmp_path / "j", [Segment("x", 1.0, straight(1.0))], LabConfig(encoder_jitter=0.05))
    # `labtool simulate --encoder-period 0.01` (100 Hz) against the default ±8 ms: the option and its floor.
    with pytest.raises(BadInput, match=r"over 0.016 s \(--encoder-period\), not 0.01 s"):
        simulate_session(tmp_path / "e", SimulationConfig(encoder_period=0.01))
    with pytest.raises(BadInput, match="at least 1 s"):
        simulate_session(tmp_path / "d", SimulationConfig(duration=0.0))
    assert not any(tmp_path.iterdir())  # refused before any folder was made


def _simulated(tmp_path: Path, name: str, *options: str) -> SessionData:
    out = tmp_path / name
    assert main(["simulate", "--out", str(out), "--duration", "30", "--noise-free", *options]) == 0
    return load(out)


def test_simulate_honours_the_path_options(tmp_path: Path) -> None:
    """`labtool simulate --path circle --radius 0.2` drives the circle `run` would: 0.2 m, not the default.

    The plan uses the nominal parameters and the robot drives integer units, so the circle seen
    is the asked one only to within the calibration error (the premise of calibrating) and the
    rounding: at --speed 0.15 the wheels turn at 15-20 units, fine enough for a few per cent
    (at 0.08 m/s, 0.15 and 0.2 m round to the same 11/8 units: the robot's resolution).
    """
    seen = {}
    for radius in (0.2, 0.15):
        data = _simulated(
            tmp_path, f"r{radius}", "--path", "circle", "--radius", str(radius), "--speed", "0.15"
        )
        ident = data.phase("identification")
        assert (
            ident.path["kind"] == "circle" and ident.path["radius"] == radius and ident.path["speed"] == 0.15
        )
        # The commands are the planned schedule's, rounded to robot units as on the wire.
        planned = make_path("circle", 30, PROFILE, speed=0.15, radius=radius)
        cmd = data.select("identification").commands
        left, right = planned.at(1.0)
        assert (np.median(cmd.left), np.median(cmd.right)) == (round(left), round(right))
        # The camera sees the circle those integer commands drive with the true parameters.
        truth = data.truth
        w_r, w_l = round(right) * truth.r_right, round(left) * truth.r_left
        commanded = 0.5 * truth.wheelbase * (w_r + w_l) / abs(w_r - w_l)
        _, x, y, _ = data.select("identification").poses.ok()
        seen[radius] = float(np.median(np.hypot(x - x.mean(), y - y.mean())))
        assert seen[radius] == pytest.approx(commanded, rel=0.03)
        assert seen[radius] == pytest.approx(radius, rel=0.12)
    assert seen[0.2] > 1.1 * seen[0.15]  # two different circles, the larger where asked
    data = _simulated(
        tmp_path,
        "cw",
        "--path",
        "square",
        "--side",
        "0.3",
        "--direction",
        "cw",
        "--validation-path",
        "circle",
    )
    ident, val = data.phases
    assert ident.path == {**ident.path, "kind": "square", "side": 0.3, "direction": "cw"}
    assert val.path["kind"] == "circle"
    theta = np.unwrap(data.select("identification").poses.ok()[3])
    assert theta[-1] - theta[0] < -1.5 * math.pi  # clockwise, all the way round
