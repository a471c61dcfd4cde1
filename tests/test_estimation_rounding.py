"""The encoders' rounding in a trajectory fit (issue 20): what it does and what the interval must carry.

Every reading is the wheel angle rounded to a tick. Each reading's error turns the two arcs around
it, so the dead-reckoned positions after it all move: a random walk in the readings, which a
white-noise covariance of the camera poses does not see. On `labtool simulate --duration 3600
--seed 3` it put ml 6 of its standard deviations off (-0.0126 %, all three parameters by one
factor); with the same world read by encoders 100 times finer, 1.2.

The world here is read at 60 000 ticks a revolution, so that it can be rounded again to the
Khepera II's 600 with any phase: the same motion, the same camera, other rounding errors.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from labtool.estimation import pipeline
from labtool.estimation.methods import ml
from labtool.estimation.quantisation import encoder_covariance
from labtool.estimation.result import Estimate
from labtool.estimation.tracks import windows
from labtool.estimation.trajectory import TrajectoryModel, normal_equations
from labtool.kinematics.profiles import load_profile
from labtool.session.reader import load
from labtool.session.wheel_noise import NO_WALK, Sides, WheelNoise, summed_rounding
from labtool.simulation.sessions import SimulationConfig, simulate_session

PROFILE = Path(__file__).resolve().parents[1] / "labtool" / "kinematics" / "profiles" / "khepera2.toml"
FINE = 100  # the simulated encoders count FINE times per Khepera II tick
SIGMA = (0.002, math.radians(1.5))  # the weights of labtool simulate's camera noise


def _fine_profile(folder: Path) -> Path:
    """The Khepera II with encoders FINE times finer: the same wheels, speeds and accelerations."""
    text = PROFILE.read_text(encoding="utf-8")
    text = text.replace("ticks_per_rev = 600", f"ticks_per_rev = {600 * FINE}")
    text = text.replace("unit_pulses_per_s = 100.0", f"unit_pulses_per_s = {100.0 * FINE}")
    path = folder / "khepera2-fine.toml"
    path.write_text(text, encoding="utf-8")
    fine, coarse = load_profile(str(path)), load_profile("khepera2")
    assert fine.speed_unit == pytest.approx(coarse.speed_unit) and fine.max_accel == pytest.approx(
        coarse.max_accel
    )
    return path


@pytest.fixture(scope="module")
def fine_session(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("rounding")
    config = SimulationConfig(
        duration=300.0,
        validation=0.0,
        seed=3,
        sigma_xy=0.0,
        sigma_theta=0.0,
        profile=str(_fine_profile(folder)),
    )
    data = load(simulate_session(folder / "fine", config))
    return data, pipeline._plan(data).counts


def _rounded(tracks, tick: float, phase: tuple[float, float]):
    """The tracks as encoders of `tick` radians would read them, their counters at `phase` (of a tick)."""
    out = []
    for t in tracks:
        enc_r = (np.floor(t.enc_r / tick + phase[0]) - phase[0] + 0.5) * tick
        enc_l = (np.floor(t.enc_l / tick + phase[1]) - phase[1] + 0.5) * tick
        out.append(dataclasses.replace(t, enc_r=enc_r, enc_l=enc_l))
    return out


def _one_step(trackset, truth) -> np.ndarray:
    """ml's parameters one Gauss-Newton step from the truth on noise-free poses: its bias, to first order."""
    start = Estimate("truth", truth, np.eye(3), {"sigma_xy": SIGMA[0], "sigma_theta": SIGMA[1]})
    options = ml.MLOptions(robust=False, marker=False, time_offset=False, one_step=True)
    return ml.estimate(trackset, start, options).params.as_array()


def test_the_rounding_covariance_predicts_the_spread_of_fits_on_other_roundings(fine_session) -> None:
    data, ts = fine_session
    truth = data.truth
    tick = 2 * math.pi / 600
    rng = np.random.default_rng(20)
    errors = []
    for _ in range(10):
        tracks = _rounded(ts.tracks, tick, (float(rng.random()), float(rng.random())))
        rounded = dataclasses.replace(ts, tracks=tracks, cache={}, tick=tick)
        errors.append(_one_step(rounded, truth) / truth.as_array() - 1)
    spread = np.std(errors, axis=0, ddof=1)
    # The roundings scatter about the fit on the exact readings (which is off by the model's other
    # error, the arcs' constant turning between nodes: -0.0024 % here, the same for every rounding).
    exact = _one_step(ts, truth) / truth.as_array() - 1
    assert np.all(np.abs(np.mean(errors, axis=0) - exact) < 3 * spread / math.sqrt(len(errors)))
    # ml fits the 300 s in windows of about ROUNDING_WINDOW (three of 100 s), as the prediction must.
    model = TrajectoryModel(windows(ts.tracks, ml.ROUNDING_WINDOW), marker=False)
    z = model.pack(truth, model.initial_poses(truth))
    predicted = np.sqrt(np.diag(encoder_covariance(model, z, SIGMA, tick))) / truth.as_array()
    # 10 roundings give the spread to about +-25 %.
    assert np.all(predicted / spread > 0.6) and np.all(predicted / spread < 1.6), (predicted, spread)
    # On the whole track, 300 s already make the rounding a third of the white-noise std (2.6e-5
    # against 8.6e-5 relative): what the windows are for.
    whole = TrajectoryModel(ts.tracks, marker=False)
    zw = whole.pack(truth, whole.initial_poses(truth))
    rounding = np.sqrt(np.diag(encoder_covariance(whole, zw, SIGMA, tick))) / truth.as_array()
    white = np.sqrt(np.diag(np.linalg.inv(normal_equations(whole.blocks(zw, SIGMA)).S))) / truth.as_array()
    assert np.all(rounding > 0.2 * white) and np.all(predicted < 0.7 * rounding)


def test_the_rounding_grows_with_the_session_and_windows_stop_it(fine_session) -> None:
    """A random walk: twice the session, about sqrt(2) times the parameter error; each window with its
    own start pose (60 s) cuts the walk, for a few per cent of the white-noise precision."""
    data, ts = fine_session
    truth = data.truth
    tick = 2 * math.pi / 600
    out = {}
    for name, tracks in (
        ("half", [t.cut(t.t <= t.t[0] + 150.0) for t in ts.tracks]),
        ("whole", ts.tracks),
        ("windows", windows(ts.tracks, 60.0)),
    ):
        model = TrajectoryModel(tracks, marker=False)
        z = model.pack(truth, model.initial_poses(truth))
        rounding = np.sqrt(np.diag(encoder_covariance(model, z, SIGMA, tick)))
        white = np.sqrt(np.diag(np.linalg.inv(normal_equations(model.blocks(z, SIGMA)).S)))
        out[name] = (rounding, white)
    ratio = out["whole"][0] / out["half"][0]
    assert np.all(ratio > 1.1) and np.all(ratio < 2.5), ratio
    assert np.all(out["windows"][0] < 0.5 * out["whole"][0])
    assert np.all(out["windows"][1] < 1.15 * out["whole"][1])


def _spread(ts, truth, changed, draws: int = 20) -> np.ndarray:
    """The relative spread of ml's one step from the truth over `draws` readings `changed(tracks, rng)`."""
    rng = np.random.default_rng(21)
    errors = [
        _one_step(dataclasses.replace(ts, tracks=changed(ts.tracks, rng), cache={}), truth)
        for _ in range(draws)
    ]
    return np.std(np.array(errors) / truth.as_array() - 1, axis=0, ddof=1)


def _predicted(ts, truth, tick: float, noise: WheelNoise) -> np.ndarray:
    model = TrajectoryModel(windows(ts.tracks, ml.ROUNDING_WINDOW), marker=False)
    z = model.pack(truth, model.initial_poses(truth))
    return np.sqrt(np.diag(encoder_covariance(model, z, SIGMA, tick, noise=noise))) / truth.as_array()


def test_the_walk_of_integrated_speeds_predicts_the_spread_of_fits(fine_session) -> None:
    """Wheel angles integrated from speeds: each step's error stays in every later reading. The
    covariance with the import's walk per second predicts the spread of fits on 20 such walks,
    and it is not the rounding's: the same variance per reading, uncorrelated, is far smaller."""
    data, ts = fine_session
    truth = data.truth
    step = float(np.median(np.diff(ts.tracks[0].enc_t)))
    q = (2 * math.pi / 600) ** 2 / 12 / step  # a Khepera II tick's rounding a reading, accumulating

    def walked(tracks, rng):
        out = []
        for t in tracks:
            dt = np.diff(t.enc_t, prepend=t.enc_t[0])  # no step before the first reading
            steps = rng.normal(0.0, 1.0, (2, t.enc_t.size)) * np.sqrt(q * dt)
            walk_r, walk_l = np.cumsum(steps, axis=1)
            out.append(dataclasses.replace(t, enc_r=t.enc_r + walk_r, enc_l=t.enc_l + walk_l))
        return out

    spread = _spread(ts, truth, walked)
    predicted = _predicted(ts, truth, 0.0, WheelNoise(rounding=NO_WALK, walk_rate=Sides(q, q)))
    assert np.all(predicted / spread > 0.6) and np.all(predicted / spread < 1.6), (predicted, spread)
    as_rounding = _predicted(ts, truth, 2 * math.pi / 600, WheelNoise())
    assert np.all(predicted > 5 * as_rounding), (predicted, as_rounding)


def test_two_wheels_a_side_summed_carry_both_roundings(fine_session) -> None:
    """A skid-steer's side: two encoders of `tick`, off the side's angle by a chain's play in opposite
    directions, their counts summed at twice the resolution (an import's mean). Each sum carries two
    roundings, 2/12 of its counts², which the covariance says; one rounding of the finer count (1/12)
    would claim sqrt(2) too precise. 250 draws give the spread to about +-4.5 %: the band holds the
    summed model (measured 1.00-1.12; 400 draws 1.03-1.09) and not the one rounding (0.71-0.79)."""
    data, ts = fine_session
    truth = data.truth
    tick = 2 * math.pi / 600

    def summed(tracks, rng):
        out = []
        for t in tracks:
            play = 0.02 * np.sin(0.7 * t.enc_t + rng.uniform(0, 2 * math.pi))
            ahead = dataclasses.replace(t, enc_r=t.enc_r + play, enc_l=t.enc_l - play)
            behind = dataclasses.replace(t, enc_r=t.enc_r - play, enc_l=t.enc_l + play)
            a = _rounded([ahead], tick, (float(rng.random()), float(rng.random())))[0]
            b = _rounded([behind], tick, (float(rng.random()), float(rng.random())))[0]
            out.append(
                dataclasses.replace(t, enc_r=0.5 * (a.enc_r + b.enc_r), enc_l=0.5 * (a.enc_l + b.enc_l))
            )
        return out

    spread = _spread(ts, truth, summed, draws=250)
    predicted = _predicted(ts, truth, tick / 2, WheelNoise(rounding=summed_rounding(2, 2)))
    assert np.all(predicted / spread > 0.9) and np.all(predicted / spread < 1.25), (predicted, spread)
    once = _predicted(ts, truth, tick / 2, WheelNoise())
    assert np.all(once / spread < 0.85), (once, spread)
    assert np.allclose(predicted / once, math.sqrt(2))


@pytest.mark.parametrize(
    "wheels",
    [
        {"rounding_variance_counts2": {"left": 1e300, "right": 1.0}},
        {"rounding_variance_counts2": {"left": -1.0, "right": 1.0}},
        {"integration": {"step_angle_variance_rad2": {"left": 0.0, "right": 5.0}}},
        {"integration": {"walk_variance_rad2_per_s": {"left": 0.0, "right": 5.0}}},
    ],
)
def test_a_wheel_noise_no_import_writes_is_an_error_naming_its_key(wheels) -> None:
    # 1e300 counts² overflowed the covariances: a pooled estimate of two such sessions ended in a
    # LinAlgError traceback. Out of its range, the value is the manifest's error, found on reading.
    from labtool.errors import SessionError
    from labtool.session.wheel_noise import wheel_noise

    key = next(iter(wheels))
    with pytest.raises(SessionError, match=rf"source\.wheels\.{key}.* must be an object of two numbers from"):
        wheel_noise(
            {
                "source": {
                    "wheels": {**wheels, "integration": {"step_s": 0.05, **wheels.get("integration", {})}}
                }
            }
        )


def test_the_walk_per_step_of_older_imports_is_read_per_second_of_its_step() -> None:
    """Imports before `walk_variance_rad2_per_s` wrote `step_angle_variance_rad2`, which estimates
    applied per row of encoders.csv: it is read as that variance over the rows' step (`step_s`)."""
    from labtool.errors import SessionError
    from labtool.session.wheel_noise import wheel_noise

    old = {"step_s": 0.05, "step_angle_variance_rad2": {"left": 2.5e-9, "right": 1e-10}}
    rate = wheel_noise({"source": {"wheels": {"integration": old}}}).walk_rate
    assert rate.left == pytest.approx(5e-8, rel=1e-12) and rate.right == pytest.approx(2e-9, rel=1e-12)
    new = {**old, "walk_variance_rad2_per_s": {"left": 3e-8, "right": 4e-8}}
    assert wheel_noise({"source": {"wheels": {"integration": new}}}).walk_rate == Sides(3e-8, 4e-8)
    for step in (None, 0.0, "0.05", True):
        broken = (
            {**old, "step_s": step}
            if step is not None
            else {"step_angle_variance_rad2": old["step_angle_variance_rad2"]}
        )
        with pytest.raises(SessionError, match=r"source\.wheels\.integration\.step_s must be a positive"):
            wheel_noise({"source": {"wheels": {"integration": broken}}})


def test_the_walk_is_a_rate_the_same_on_readings_half_as_dense(fine_session) -> None:
    """The import's walk is per second (issue 21 review: a wheel published at 100 Hz resampled onto
    20 Hz rows adds five of its steps a row): the same rate on every other reading predicts the same
    covariance, where a variance per reading would halve it."""
    data, ts = fine_session
    truth = data.truth

    def sparse(t):
        keep = np.unique(np.r_[np.arange(0, t.enc_t.size, 2), t.enc_t.size - 1])
        return dataclasses.replace(t, enc_t=t.enc_t[keep], enc_r=t.enc_r[keep], enc_l=t.enc_l[keep])

    noise = WheelNoise(rounding=NO_WALK, walk_rate=Sides(1e-8, 2e-8))
    dense = _predicted(ts, truth, 0.0, noise)
    thinned = _predicted(
        dataclasses.replace(ts, tracks=[sparse(t) for t in ts.tracks], cache={}), truth, 0.0, noise
    )
    assert np.allclose(thinned / dense, 1.0, atol=0.005), thinned / dense  # 1.0002; per reading: 0.707
