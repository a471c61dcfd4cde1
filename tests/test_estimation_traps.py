"""Each trap of docs/background/estimation.md as a regression test: detected and explained, not fitted."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from estimation_cases import (
    TRUE,
    edit_headings,
    hold,
    mark_missing,
    negate_counts,
    single_phase,
    swap_wheel_columns,
)

from labtool.estimation import estimate_session
from labtool.estimation.methods import paper
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.estimation.slip import MODEL as SLIP_MODEL
from labtool.estimation.stats import params_from_alphas
from labtool.estimation.tracks import Track
from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import make_path
from labtool.session.reader import load
from labtool.simulation.segments import spin, straight
from labtool.simulation.sessions import SimulationConfig, simulate_session


def _session(tmp_path: Path, name: str = "s", **config: object) -> Path:
    return simulate_session(
        tmp_path / name, SimulationConfig(**{"duration": 60, "validation": 0, "seed": 5, **config})
    )


def _tracks(folder: Path):
    data = load(folder)
    return prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )


# --------------------------------------------------------------------------- trap 1: summed |dp|


def test_summed_path_length_is_biased_and_the_projected_displacement_is_not(tmp_path: Path) -> None:
    """Summing |dp| of 2 mm noisy positions at 20 Hz inflates rL by tens of percent (notes: +40 %)."""
    ts = _tracks(_session(tmp_path, speed=0.06))
    est = paper.estimate(ts)
    # The naive step 2: summed |dp| per interval against the wheel regressor of the same interval.
    s1 = paper.step1(ts.tracks, ts.instrument_lag)
    rho = -s1.coef[0] / s1.coef[1]
    num = den = 0.0
    for t in ts.tracks:
        dp = np.hypot(np.diff(t.x), np.diff(t.y))
        u = 0.5 * (rho * np.diff(t.phi_r) + np.diff(t.phi_l))
        num += float(u @ dp)
        den += float(u @ u)
    naive_rl = num / den
    assert naive_rl / TRUE.r_left - 1 > 0.15
    assert abs(est.params.r_left / TRUE.r_left - 1) < 4 * est.std[1] / TRUE.r_left
    assert "projected" in est.diagnostics["path_length_measure"]


# --------------------------------------------------------------------------- trap 4: wrapped headings


def test_wrapped_headings_are_unwrapped_and_any_branch_gives_the_same_estimate(tmp_path: Path) -> None:
    folder = _session(tmp_path)
    base = estimate_session(load(folder), ["paper"])
    assert base.ok and base.checks["headings_unwrapped"] > 0  # the simulator's tracker wraps to (-pi, pi]
    rng = np.random.default_rng(3)
    edit_headings(folder, lambda th: th + 2 * math.pi * rng.integers(-3, 4, size=th.size))
    shuffled = estimate_session(load(folder), ["paper"])
    assert np.allclose(
        shuffled.estimates["paper"].params.as_array(), base.estimates["paper"].params.as_array()
    )
    # What a reader that does not unwrap would get: nonsense, not a small error.
    ts = _tracks(folder)
    raw = load(folder).poses
    naive_tracks = []
    for t in ts.tracks:
        keep = np.isin(raw.t, t.t)
        naive_tracks.append(
            Track(t.phase, t.enc_t, t.enc_r, t.enc_l, t.t, t.x, t.y, raw.theta[keep], t.phi_r, t.phi_l)
        )
    naive = paper.step1(naive_tracks, ts.instrument_lag).coef
    assert abs(naive[0] / TRUE.alpha_right - 1) > 0.5


def test_a_camera_gap_that_hides_a_turn_is_unwrapped_with_the_encoders(tmp_path: Path) -> None:
    # Arcs both ways, then a spin of about 5 rad while the camera has lost the marker, then more arcs.
    sched = hold(
        "mix", [(0, 8, 12), (8, 12, 8), (16, 6, 10), (24, -4, 4), (28, 10, 6), (36, 12, 9), (44, 9, 12)], 52
    )
    folder = single_phase(tmp_path / "gap", sched, seed=1)
    assert mark_missing(folder, 23.8, 28.2) > 50
    res = estimate_session(load(folder), ["paper", "ml"])
    assert res.ok
    assert res.checks["hidden_turns"] >= 1
    assert any("unwrapped with the encoders" in w for w in res.warnings)
    ml = res.estimates["ml"]
    assert np.all(np.abs(ml.params.as_array() - TRUE.as_array()) < 4 * ml.std)


def test_camera_gaps_cost_the_increment_methods_little(tmp_path: Path) -> None:
    """An increment across a gap spans many frames, and as the instrument of the rows `lag` away it
    weighed their noise that many times: four 1 s gaps in 100 s took paper's and rls's standard
    deviations from 0.11 % to 1 % (TrackSet.increment_tracks now cuts the tracks there)."""
    from labtool.simulation import spoil

    clean = _session(tmp_path, "clean", duration=100, seed=0)
    gaps = Path(shutil.copytree(clean, tmp_path / "gaps"))
    ok = spoil.ok_rows(gaps)
    spoil.blind_camera(gaps, [r for start in (300, 700, 1200, 1600) for r in ok[start : start + 20]])
    before = estimate_session(load(clean), ["paper", "rls", "ml"], validation=False)
    after = estimate_session(load(gaps), ["paper", "rls", "ml"], validation=False)
    for method in ("paper", "rls", "ml"):
        est = after.estimates[method]
        assert np.all(est.std < 1.6 * before.estimates[method].std), method
        assert np.all(np.abs(est.params.as_array() - TRUE.as_array()) < 4 * est.std), method


def test_a_camera_faster_than_20_hz_does_not_cost_the_increment_methods_precision(tmp_path: Path) -> None:
    """At 60 Hz every increment between successive frames carries a third of the motion and the same
    noise: paper's standard deviations were 4.6 times those at 20 Hz, rls's 5.7 times (the increments
    now span about 50 ms, every third frame)."""
    at20 = estimate_session(load(_session(tmp_path, "20hz", seed=4)), ["paper", "rls"], validation=False)
    at60 = _session(tmp_path, "60hz", seed=4, camera_period=1 / 60, encoder_period=0.02)
    fast = estimate_session(load(at60), ["paper", "rls"], validation=False)
    for method in ("paper", "rls"):
        est = fast.estimates[method]
        assert np.all(est.std < 1.3 * at20.estimates[method].std), method
        assert np.all(np.abs(est.params.as_array() - TRUE.as_array()) < 4 * est.std), method
    assert fast.estimates["paper"].diagnostics["instrument_lag"] == 3  # counted in 50 ms increments


def test_headings_in_degrees_are_reported_as_inconsistent(tmp_path: Path) -> None:
    folder = _session(tmp_path)
    edit_headings(folder, lambda th: np.degrees(th))
    res = estimate_session(load(folder))
    assert not res.ok
    assert "radians" in res.message


# --------------------------------------------------------------------------- trap 4: wiring


def test_swapped_wheel_columns_are_detected(tmp_path: Path) -> None:
    folder = _session(tmp_path)
    swap_wheel_columns(folder)
    res = estimate_session(load(folder))
    assert not res.ok and res.checks["wheels"] == "swapped_wheels"
    assert "swapped" in res.message and res.estimates == {}


def test_reversed_encoder_signs_are_detected(tmp_path: Path) -> None:
    folder = _session(tmp_path)
    negate_counts(folder, "left", "right")
    res = estimate_session(load(folder))
    assert not res.ok and res.checks["wheels"] == "reversed_encoders"
    assert "backwards" in res.message and "negate" in res.message


def test_one_reversed_encoder_is_named(tmp_path: Path) -> None:
    folder = _session(tmp_path)
    negate_counts(folder, "left")
    res = estimate_session(load(folder))
    assert not res.ok and res.checks["wheels"] == "reversed_left_encoder"
    assert "left encoder" in res.message


# --------------------------------------------------------------------------- trap 3: excitation


def test_straight_only_data_is_not_identifiable_and_says_to_turn(tmp_path: Path) -> None:
    folder = single_phase(tmp_path / "line", straight(20.0), seed=2)
    res = estimate_session(load(folder))
    assert not res.ok
    assert "only drove straight" in res.message and "turns in both directions" in res.message
    assert res.identifiability.condition > 75


def test_identical_arcs_are_not_identifiable(tmp_path: Path) -> None:
    circle = make_path("circle", 40, load_profile("khepera2"), radius=0.15)
    folder = single_phase(tmp_path / "circle", circle, seed=3)
    res = estimate_session(load(folder))
    assert not res.ok
    assert "single curvature" in res.message and "vary the curvature" in res.message


def test_a_single_spin_is_not_identifiable(tmp_path: Path) -> None:
    folder = single_phase(tmp_path / "spin", spin(20.0), seed=4)
    res = estimate_session(load(folder))
    assert not res.ok
    assert "turned on the spot" in res.message and "no radius" in res.message


def test_too_few_poses_are_not_identifiable(tmp_path: Path) -> None:
    folder = _session(tmp_path, duration=60)
    mark_missing(folder, 1.0, 59.0)
    res = estimate_session(load(folder))
    assert not res.ok
    assert "can be used" in res.message and "camera sees the marker" in res.message


def test_one_way_turning_draws_a_warning_but_is_identified(tmp_path: Path) -> None:
    sched = hold("left", [(0, 8, 12), (10, 10, 10), (20, 6, 12), (30, 9, 10)], 40)
    res = estimate_session(load(single_phase(tmp_path / "left", sched, seed=5)), ["paper"])
    assert res.ok
    assert any("almost only counter-clockwise" in w for w in res.warnings)


def test_step2_carries_step1_uncertainty(tmp_path: Path) -> None:
    """Trap 2: step 2 reuses step-1 estimates; ignoring their uncertainty makes the errors far too small."""
    ts = _tracks(_session(tmp_path))
    lag = ts.instrument_lag
    s1 = paper.step1(ts.tracks, lag)
    s2, grad = paper.step2(ts.tracks, s1, lag)
    est = paper.estimate(ts, marker=False)
    carried = float(s2.cov[0, 0]) + float(grad @ s1.cov @ grad)
    assert est.cov[1, 1] == pytest.approx(carried, rel=1e-9)
    # With the marker's pose in step 2, the same carrying, through the gradient of its rL.
    m = paper.step2_marker(ts.tracks, s1, lag, [paper.project(t, s1.coef) for t in ts.tracks])
    assert paper.estimate(ts).cov[1, 1] == pytest.approx(m.var + float(m.grad @ s1.cov @ m.grad), rel=1e-9)
    # The naive covariance: step 1 taken as exact.
    naive_cov3 = np.zeros((3, 3))
    naive_cov3[2, 2] = float(s2.cov[0, 0])
    _, naive = params_from_alphas(float(s1.coef[0]), float(s1.coef[1]), float(s2.coef[0]), naive_cov3)
    assert math.sqrt(est.cov[2, 2]) > 3 * math.sqrt(naive[2, 2])  # wheelbase


# --------------------------------------------------------------------------- trap 5: serial correlation


def test_wheel_slip_puts_slip_in_mls_likelihood_and_the_default_comes_from_held_out_data(
    tmp_path: Path,
) -> None:
    """Slip makes ml's residuals random walks: ml is refitted with the wheels' slip in its model, whose
    level it estimates, and its covariance (the bound of that model) holds the truth.

    The default is then whichever method predicts held-out data best (here the
    time-blocked cross-validation), never a switch on the autocorrelation alone.
    """
    res = estimate_session(load(_session(tmp_path, slip=0.002)), ["ml", "paper"])
    ml = res.estimates["ml"]
    assert ml.diagnostics["serially_correlated"] and ml.diagnostics["model"] == SLIP_MODEL
    assert ml.diagnostics["covariance"] == "inverse information of the model with slip"
    assert any("refitted with the wheels' slip in its model" in w for w in res.warnings)
    # The slip the simulator drew (0.002 m per root metre) is found to within a factor of 1.5 ...
    assert 0.0013 < ml.diagnostics["slip_m_per_sqrt_m"] < 0.003
    assert res.noise["model"] == SLIP_MODEL and res.noise["slip_m_per_sqrt_m"] > 0.001
    # ... and the bound is that of the model with slip: ml's own covariance, wider than white noise's.
    assert np.allclose(res.crlb.cov, ml.cov)
    white = ml.diagnostics["white_noise_std"]
    assert ml.std[2] > 2 * white["wheelbase"]
    for est in (ml, res.estimates["paper"]):
        assert np.all(np.abs(est.params.as_array() - TRUE.as_array()) < 4 * est.std)
    cv = res.cross_validation
    assert res.default in ("ml", "paper") and "cross-validation" in res.default_reason
    other = "paper" if res.default == "ml" else "ml"
    # The default's held-out error is the lowest, or ml's within the noise of the lowest.
    assert cv[res.default]["pos_rms"] <= cv[other]["pos_rms"] or res.default == "ml"


def test_a_camera_finer_than_an_encoder_tick_names_the_ticks_not_only_slip(tmp_path: Path) -> None:
    """The demo's rendered lab (0.06 mm poses, 0.08 mm ticks) said "wheel slip" on a robot that did not
    slip."""
    fine = _session(tmp_path, "fine", sigma_xy=3e-5, sigma_theta=math.radians(0.05))
    said = [w for w in estimate_session(load(fine), ["ml"], validation=False).warnings if "serially" in w]
    assert len(said) == 1 and "more likely the encoders' ticks" in said[0] and "0.08 mm" in said[0]
    slipping = estimate_session(load(_session(tmp_path, "slip", slip=0.002)), ["ml"], validation=False)
    said = [w for w in slipping.warnings if "serially" in w]
    assert len(said) == 1 and "wheel slip" in said[0] and "ticks" not in said[0]  # 2 mm poses: coarser


def test_a_session_too_short_to_show_slip_says_what_mls_interval_assumes(tmp_path: Path) -> None:
    """30 s with slip: the whole-track fit absorbed the walk, the residuals looked white, and ml was
    10-36 standard deviations off with nothing said (seeds 10, 13 of `labtool simulate --slip 0.002`)."""
    folder = _session(tmp_path, "short", duration=30, kind="figure8", seed=10, slip=0.002)
    short = estimate_session(load(folder))
    ml = short.estimates["ml"]
    assert not ml.diagnostics["serially_correlated"]  # nothing in the residuals shows the slip ...
    said = [w for w in short.warnings if w.startswith("ml's uncertainty assumes the wheels do not slip")]
    assert len(said) == 1 and "drive a minute or more" in said[0]  # ... so the operator is told
    # 60 s sessions, with slip or without, need no such words: slip shows in their residuals.
    for name, slip in (("clean", 0.0), ("slip", 0.002)):
        res = estimate_session(load(_session(tmp_path, name, slip=slip)), ["ml"], validation=False)
        assert not any("do not slip" in w for w in res.warnings), name
        assert res.estimates["ml"].diagnostics["serially_correlated"] == (slip > 0)


def test_white_noise_keeps_ml_the_default(tmp_path: Path) -> None:
    res = estimate_session(load(_session(tmp_path)), ["ml", "paper"])
    assert res.default == "ml" and not res.estimates["ml"].diagnostics["serially_correlated"]
