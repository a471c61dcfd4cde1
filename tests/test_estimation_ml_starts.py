"""ml's starts (paper, nominal, endpoints where they ran; the lowest cost kept) and the default's ties.

Issue 11: one Gauss-Newton start can end in a wrong minimum and nothing in one run shows it, so ml
compares several starts; and the default goes to the lowest held-out error, ties to ml.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from estimation_cases import TRUE, hold

from labtool.estimation import estimate_session
from labtool.estimation.methods import ml, paper
from labtool.estimation.methods.ml.starts import PROBE_WINDOWS, _probe_windows
from labtool.estimation.pipeline import SessionResults, _plan, choose_default
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.headings import guided_unwrap
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.estimation.result import Estimate
from labtool.estimation.tracks import windows, wrap_angle
from labtool.estimation.validation import ValidationResult
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.simulation.core import LabConfig, Segment, simulate_segments
from labtool.simulation.segments import arc
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def spoilt_start(tmp_path_factory: pytest.TempPathFactory):
    """A clean 100 s session, and its tracks with two flipped frames unwrapped onto the wrong branch (what
    the first track builder made of them): paper from there is 10 % off on the wheelbase."""
    folder = tmp_path_factory.mktemp("starts") / "s"
    data = load(simulate_session(folder, SimulationConfig(duration=100, validation=0, seed=0)))
    ts = prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )
    t = ts.tracks[0]
    raw = wrap_angle(t.theta)
    raw[[1000, 1001]] += math.pi
    spoilt = ts.subset([dataclasses.replace(t, theta=guided_unwrap(raw, t.phi_r, t.phi_l, data.nominal))])
    return data, ts, spoilt


def test_with_the_time_offset_fitted_the_other_starts_still_rescue_ml(spoilt_start) -> None:
    """`--time-offset on` skipped the other starts: from the spoilt paper, b came out 26 um off."""
    data, ts, spoilt = spoilt_start
    clean = ml.estimate(ts, paper.estimate(ts), ml.MLOptions(time_offset=True))
    start = paper.estimate(spoilt)
    assert abs(start.params.wheelbase / TRUE.wheelbase - 1) > 0.1
    both = ml.estimate(spoilt, start, ml.MLOptions(time_offset=True, starts=(("nominal", data.nominal),)))
    assert np.allclose(both.params.as_array(), clean.params.as_array(), rtol=2e-5)
    assert any("ends in another minimum" in w for w in both.diagnostics["warnings"])
    won = [s["start"] for s in both.diagnostics["starts"] if s["won"]]
    assert won == ["nominal"]
    costs = {s["start"]: s["cost"] for s in both.diagnostics["starts"]}
    assert costs["nominal"] < costs["paper"]


def test_the_pipeline_compares_paper_and_nominal_and_says_which_won(tmp_path: Path) -> None:
    folder = simulate_session(tmp_path / "s", SimulationConfig(duration=60, validation=0, seed=5))
    res = estimate_session(load(folder), ["ml"], validation=False)
    starts = res.to_json()["methods"]["ml"]["diagnostics"]["starts"]
    assert [s["start"] for s in starts] == ["paper", "nominal"]
    assert sum(s["won"] for s in starts) == 1 and all(s["cost"] > 0 for s in starts)
    # A clean session has one minimum: both starts reach it, and nothing is said about another one.
    assert not any("another minimum" in w for w in res.warnings)
    est = res.estimates["ml"]
    assert np.all(np.abs(est.params.as_array() - TRUE.as_array()) < 4 * est.std)


def test_endpoints_where_they_ran_are_one_of_mls_starts(tmp_path: Path) -> None:
    """Poses at rest between arcs (endpoints) and a driven phase with the camera on (ml) in one session."""
    segments = [Segment(None, 1.5)]
    for k, (base, turn) in enumerate([(9, 4), (10, -5), (8, 3), (11, -6), (10, 0), (9, 5)]):
        duration = 4.0 + k % 2
        segments += [Segment("trajectory", duration, arc(duration, base - turn, base + turn), poses=False)]
        segments += [Segment(None, 1.5)]
    knots = [(0, 8, 12), (8, 12, 8), (16, 6, 10), (24, 10, 6), (32, 12, 9), (40, 9, 12)]
    segments.append(Segment("identification", 48, hold("mix", knots, 48)))
    folder = simulate_segments(tmp_path / "mixed", segments, LabConfig(seed=3))
    res = estimate_session(load(folder), ["endpoints", "paper", "ml"], validation=False)
    assert res.ok and "endpoints" in res.estimates
    starts = res.estimates["ml"].diagnostics["starts"]
    assert [s["start"] for s in starts] == ["paper", "nominal", "endpoints"]


# --------------------------------------------------------------------------- the default's ties


def _held_out(rms: float, seed: int, seconds: float = 60.0, rate: float = 20.0) -> ValidationResult:
    """Position errors of a given RMS, serially correlated over a few seconds as an odometry's are."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / rate)
    walk = np.convolve(rng.normal(size=t.size + 40), np.ones(40) / 40, mode="valid")[: t.size]
    err = np.abs(walk) + 0.2 * np.abs(rng.normal(size=t.size))
    err *= rms / math.sqrt(np.mean(err**2))
    return ValidationResult(t, err, np.zeros_like(t), 1.0)


def _results(held_out: dict[str, ValidationResult]) -> SessionResults:
    nominal = Params(0.008, 0.008, 0.053)
    res = SessionResults("s", nominal)
    res.estimates = {m: Estimate(m, TRUE, np.eye(3) * 1e-12, {}) for m in held_out}
    res.validation = {"nominal": held_out[next(iter(held_out))], **held_out}
    res.held_out = dict(held_out)
    return res


def test_a_tie_within_the_noise_goes_to_ml_and_says_so() -> None:
    """paper 1 % lower than ml on one minute of errors that wander over seconds: not evidence."""
    ml_err, paper_err = _held_out(0.0100, seed=1), _held_out(0.0099, seed=2)
    res = _results({"ml": ml_err, "paper": paper_err})
    choose_default(res)
    assert res.default == "ml"
    assert "within the noise" in res.default_reason and "ties go to ml" in res.default_reason


def test_a_clearly_lower_held_out_error_wins_over_ml() -> None:
    ml_err = _held_out(0.0100, seed=1)
    res = _results({"ml": ml_err, "paper": dataclasses.replace(ml_err, pos_err=ml_err.pos_err * 0.6)})
    choose_default(res)
    assert res.default == "paper" and res.default_reason.startswith("paper: lowest validation error")


def test_a_long_clean_session_has_no_rival_minimum_to_report(tmp_path):
    """Ten minutes dead-reckoned from nominal values drift by radians: Gauss-Newton from there on the
    whole path shrank it to a sixth (1.3 mm radii), and the probe of every k-th sample bent paper's
    minimum off the truth, so a clean session warned of two minima. The probe's windows see neither."""
    data = load(simulate_session(tmp_path / "s", SimulationConfig(duration=600, validation=0, seed=3)))
    res = estimate_session(data, ["ml", "paper"], validation=False)
    assert not [w for w in res.warnings if "another minimum" in w]
    tried = {t["start"]: t for t in res.estimates["ml"].diagnostics["starts"]}
    truth = data.truth.as_array()
    for name in ("paper", "nominal"):
        assert np.all(np.abs(np.array(tried[name]["params"]) / truth - 1) < 0.01), (name, tried[name])
    windows = _probe_windows(prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    ).tracks)
    assert len(windows) == PROBE_WINDOWS
    assert all(len(w.enc_t) > 3 * len(w) / 2 for w in windows)  # the encoder grid kept whole


@pytest.fixture(scope="module")
def long_session(tmp_path_factory: pytest.TempPathFactory):
    """A 300 s session, which ml fits in its 120 s windows, and its tracks."""
    folder = tmp_path_factory.mktemp("long") / "s"
    data = load(simulate_session(folder, SimulationConfig(duration=300, seed=1)))
    ts = _plan(data).counts
    assert ts is not None and len(windows(ts.tracks, ml.ROUNDING_WINDOW)) > len(ts.tracks)
    return data, ts


@pytest.mark.parametrize("others", [(), ("nominal",)], ids=["one start", "and nominal"])
def test_a_long_session_fitted_in_windows_goes_on_from_the_probe_s_optimum_not_the_start(
    long_session, others: tuple[str, ...]
) -> None:
    """A 300 s session is fitted in its 120 s windows. From paper's wheelbase 30 % out, Gauss-Newton in
    the windows ended in another minimum (58.2 mm for 54.2, one start or two) once the fit on the
    whole tracks before them was gone; from the probe's optimum it reaches the truth."""
    data, ts = long_session
    good = paper.estimate(ts)
    wide = dataclasses.replace(good.params, wheelbase=good.params.wheelbase * 1.3)
    far = dataclasses.replace(good, params=wide)
    starts = tuple((name, data.nominal) for name in others)
    for offset in (None, True):
        est = ml.estimate(ts, far, ml.MLOptions(time_offset=offset, starts=starts))
        # (In the wrong minimum the residuals walk, and the model with slip widened the std to cover it.)
        assert est.diagnostics.get("model") == "white camera noise", offset
        std = np.sqrt(np.diag(est.cov))
        assert std[2] < 2e-5, (offset, std)
        z = (est.params.as_array() - TRUE.as_array()) / std
        assert np.all(np.abs(z) < 4.0), (offset, z)
