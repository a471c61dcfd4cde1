"""Sessions spoilt the way a real tracker and link spoil them (labtool.simulation.spoil): each finding of
issue 11 as a regression test. Monte Carlo figures are in bench/accuracy.py (--only spoilt)."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from estimation_cases import TRUE

from labtool.estimation import estimate_session
from labtool.estimation.methods import ml, paper
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.headings import guided_unwrap
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.estimation.tracks import wrap_angle
from labtool.session.reader import load
from labtool.simulation import spoil
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 100 s `labtool simulate` session with a 60 s validation phase (the issue's reproduction)."""
    return simulate_session(tmp_path_factory.mktemp("spoilt") / "clean", SimulationConfig(duration=100))


@pytest.fixture(scope="module")
def short(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulate_session(
        tmp_path_factory.mktemp("spoilt") / "short", SimulationConfig(duration=60, validation=0, seed=5)
    )


def _copy(folder: Path, tmp_path: Path, name: str = "s") -> Path:
    return Path(shutil.copytree(folder, tmp_path / name))


def _within(est, sigmas: float = 4.0) -> bool:
    return bool(np.all(np.abs(est.params.as_array() - TRUE.as_array()) < sigmas * est.std))


# --------------------------------------------------------------------------- heading flips


def test_two_flipped_rows_are_corrected_and_counted(clean: Path, tmp_path: Path) -> None:
    """pi added to poses.csv rows 500-501 gave paper b = 45.6 mm and heading_flips_dropped 0."""
    folder = _copy(clean, tmp_path)
    times = spoil.flip_headings(folder, [500, 501])
    res = estimate_session(load(folder))
    assert res.ok
    assert res.checks["heading_flips_corrected"] == 2 and res.checks["heading_flips_dropped"] == 0
    assert np.array_equal(np.sort(res.screened["flips_corrected"]), np.sort(times))
    assert _within(res.estimates["paper"]) and _within(res.estimates["ml"])
    assert any("180 degrees off" in w and "2 corrected" in w for w in res.warnings)
    checks = res.to_json()["checks"]
    for key in (
        "heading_flips_corrected",
        "heading_flips_dropped",
        "outlier_poses_dropped",
        "encoder_glitches",
        "headings_unwrapped",
    ):
        assert key in checks


@pytest.mark.parametrize("length", [1, 2, 5, 30])
def test_a_flip_run_of_any_length_at_any_position_is_found(short: Path, tmp_path: Path, length: int) -> None:
    """Before, runs of 1 frame were caught at 2 of 3 positions, of 2 at 1 of 3, of 5 at 0 of 3."""
    ok = spoil.ok_rows(short)
    for k, start in enumerate((150, 600, 1100)):
        folder = _copy(short, tmp_path, f"s{k}")
        times = spoil.flip_headings(folder, ok[start : start + length])
        res = estimate_session(load(folder), ["paper"], validation=False)
        found = np.sort(np.concatenate([res.screened["flips_corrected"], res.screened["flips_dropped"]]))
        assert np.array_equal(found, np.sort(times)), (length, start)
        assert _within(res.estimates["paper"])


def test_a_flipped_stretch_is_corrected_and_constant_toggling_is_refused(short: Path, tmp_path: Path) -> None:
    ok = spoil.ok_rows(short)
    folder = _copy(short, tmp_path, "stretch")
    spoil.flip_headings(folder, ok[100 : 100 + int(0.4 * len(ok))])  # 40 % of the session in one stretch
    res = estimate_session(load(folder), ["paper"], validation=False)
    assert res.ok and res.checks["heading_flips_corrected"] == int(0.4 * len(ok))
    assert _within(res.estimates["paper"])
    # Every other frame flipped: front and back are a coin toss, so nothing is fitted and the cause is named.
    folder = _copy(short, tmp_path, "toggle")
    spoil.flip_headings(folder, ok[::2])
    res = estimate_session(load(folder))
    assert not res.ok and "180 degrees off" in res.message and "LEDs" in res.message
    assert "wiring" not in res.message


def _glimpse(folder: Path, start: int, length: int, gap: int = 26) -> list[int]:
    """The camera blind for `gap` frames either side of ok frames [start, start + length): their rows."""
    ok = spoil.ok_rows(folder)
    spoil.blind_camera(folder, ok[start - gap : start] + ok[start + length : start + length + gap])
    return ok[start : start + length]


@pytest.mark.parametrize("length", [3, 8, 15])
@pytest.mark.parametrize("start", [150, 600, 1000])
def test_a_flipped_glimpse_between_camera_gaps_is_found(
    short: Path, tmp_path: Path, start: int, length: int
) -> None:
    """A few frames between two 1.3 s camera gaps, flipped whole: 0 flips counted, paper 9 sigma off.

    Too short for a position check, their majority was the flipped branch; the
    heading is carried over from the frames around, as the robot cannot have
    turned by pi/2 more than the encoders say while the camera was blind.
    """
    folder = _copy(short, tmp_path)
    times = spoil.flip_headings(folder, _glimpse(folder, start, length))
    res = estimate_session(load(folder), ["paper", "ml"], validation=False)
    assert res.ok and res.checks["undecided_headings_dropped"] == 0
    assert np.array_equal(np.sort(res.screened["flips_corrected"]), np.sort(times))
    assert res.checks["heading_flips_dropped"] == 0 and res.checks["heading_flip_runs"] == 1
    assert _within(res.estimates["paper"]) and _within(res.estimates["ml"])


@pytest.mark.parametrize("length", [3, 8, 15])
def test_an_unflipped_glimpse_between_camera_gaps_is_kept_and_not_flagged(
    short: Path, tmp_path: Path, length: int
) -> None:
    folder = _copy(short, tmp_path)
    rows = _glimpse(folder, 600, length)
    times = load(folder).poses.t[rows]
    res = estimate_session(load(folder), ["paper"], validation=False)
    assert res.ok and res.checks["heading_flips_corrected"] == res.checks["heading_flips_dropped"] == 0
    assert res.checks["undecided_headings_dropped"] == 0 and np.isin(times, res.screened["used"]).all()
    assert _within(res.estimates["paper"])


def test_a_glimpse_nothing_can_orient_is_dropped_and_said(short: Path, tmp_path: Path) -> None:
    """Camera gaps of 5 s, the robot driving on: its heading may have turned too far to carry over."""
    folder = _copy(short, tmp_path)
    rows = _glimpse(folder, 600, 8, gap=100)
    times = spoil.flip_headings(folder, rows)
    res = estimate_session(load(folder), ["paper", "ml"], validation=False)
    assert res.ok and res.checks["undecided_headings_dropped"] == 8
    assert res.checks["heading_flips_corrected"] == res.checks["heading_flips_dropped"] == 0
    assert not np.isin(times, res.screened["used"]).any()
    assert np.array_equal(np.sort(res.screened["undecided"]), np.sort(times))
    assert any("seen only briefly between camera gaps were dropped" in w for w in res.warnings)
    assert _within(res.estimates["paper"]) and _within(res.estimates["ml"])


@pytest.mark.parametrize("share", [0.46, 0.49])
def test_one_long_flipped_stretch_is_corrected_however_long(
    short: Path, tmp_path: Path, share: float
) -> None:
    """A stretch of 46 % of the frames, one flip that the positions confirm, was refused as a coin toss."""
    ok = spoil.ok_rows(short)
    folder = _copy(short, tmp_path)
    n = int(share * len(ok))
    times = spoil.flip_headings(folder, ok[100 : 100 + n])
    res = estimate_session(load(folder), ["paper", "ml"], validation=False)
    assert res.ok, res.message
    assert res.checks["heading_flips_corrected"] == n and res.checks["heading_flip_runs"] == 1
    assert np.array_equal(np.sort(res.screened["flips_corrected"]), np.sort(times))
    assert _within(res.estimates["paper"]) and _within(res.estimates["ml"])


def test_a_tracker_that_swaps_the_leds_every_few_frames_is_refused(short: Path, tmp_path: Path) -> None:
    """Every fourth frame flipped: a quarter of the headings, but a new flip run every four frames."""
    ok = spoil.ok_rows(short)
    folder = _copy(short, tmp_path)
    spoil.flip_headings(folder, ok[::4])
    res = estimate_session(load(folder))
    assert not res.ok and "180 degrees off, in" in res.message and "LEDs" in res.message
    assert "wiring" not in res.message


# --------------------------------------------------------------------------- ml's start


def test_ml_started_in_a_wrong_basin_is_rescued_by_its_other_starts(tmp_path: Path) -> None:
    """ml started from a paper spoilt by a mis-unwrapped flip ended far from the truth; nominal did not."""
    data = load(simulate_session(tmp_path / "s", SimulationConfig(duration=100, validation=0, seed=0)))
    ts = prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )
    clean_ml = ml.estimate(ts, paper.estimate(ts))
    # What the old track builder made of two flipped frames: unwrapped onto the wrong branch.
    t = ts.tracks[0]
    raw = wrap_angle(t.theta)
    raw[[1000, 1001]] += math.pi
    spoilt = ts.subset([dataclasses.replace(t, theta=guided_unwrap(raw, t.phi_r, t.phi_l, data.nominal))])
    start = paper.estimate(spoilt)
    assert abs(start.params.wheelbase / TRUE.wheelbase - 1) > 0.1
    alone = ml.estimate(spoilt, start)
    both = ml.estimate(spoilt, start, ml.MLOptions(starts=(("nominal", data.nominal),)))
    gap = np.abs(alone.params.as_array() - clean_ml.params.as_array()) / clean_ml.std
    assert gap.max() > 3  # from paper alone: somewhere else
    assert np.allclose(both.params.as_array(), clean_ml.params.as_array(), rtol=2e-5)
    assert any(
        "ends in another minimum" in w and "lowest cost was kept" in w for w in both.diagnostics["warnings"]
    )


def test_the_pipeline_starts_ml_from_nominal_too(short: Path) -> None:
    res = estimate_session(load(short), ["ml"], validation=False)
    assert res.ok and not any("another minimum" in w for w in res.warnings)  # clean: one minimum
    assert _within(res.estimates["ml"])


# --------------------------------------------------------------------------- the default


def test_two_bad_frames_do_not_switch_the_default_and_it_comes_from_validation(
    clean: Path, tmp_path: Path
) -> None:
    """Two bad frames pushed ml's lag-1 to 0.46 and switched the default to paper, blaming wheel slip."""
    folder = _copy(clean, tmp_path)
    ok = spoil.ok_rows(folder)
    spoil.throw_poses(folder, [ok[400], ok[1300]], [0.3, 0.25], np.random.default_rng(1))
    res = estimate_session(load(folder))
    assert res.ok and res.checks["outlier_poses_dropped"] == 2
    assert not res.estimates["ml"].diagnostics["serially_correlated"]
    assert not any("slip" in w for w in res.warnings)
    val = res.validation
    assert res.default == "ml" and val["ml"].summary()["pos_rms"] <= val["paper"].summary()["pos_rms"]
    assert res.default_reason.startswith("ml: lowest validation error")
    assert res.to_json()["default_reason"] == res.default_reason


def test_without_a_validation_phase_the_default_comes_from_cross_validation(short: Path) -> None:
    res = estimate_session(load(short), ["ml", "paper"])
    cv = res.cross_validation
    assert res.default == "ml" and "cross-validation" in res.default_reason
    assert cv["ml"]["pos_rms"] <= cv["paper"]["pos_rms"] * 1.05


def test_ml_refit_on_a_subset_is_the_one_step_fit_of_that_subset(short: Path) -> None:
    """Cross-validation refits ml from the fit's own Jacobian rows; a new one-step fit agrees."""
    data = load(short)
    ts = prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )
    est = ml.estimate(ts, paper.estimate(ts), ml.MLOptions(time_offset=False))
    everything = est.refit.on(np.concatenate([t.t for t in ts.tracks]))
    assert np.allclose(everything.as_array(), est.params.as_array(), atol=0.05 * est.std.min())
    t = ts.tracks[0]
    train = ts.subset([p for p in (t.between(t.t[0], 20.0), t.between(35.0, t.t[-1])) if p is not None])
    quick = est.refit.on(np.concatenate([p.t for p in train.tracks]))
    options = ml.MLOptions(time_offset=False, covariance=False, one_step=True)
    step = ml.estimate(train, est, options).params
    assert np.all(np.abs(quick.as_array() - step.as_array()) < 0.1 * est.std)
    assert np.any(np.abs(quick.as_array() - est.params.as_array()) > 0.1 * est.std)  # a real refit


# --------------------------------------------------------------------------- wild positions


def test_ten_wild_poses_are_dropped_and_named_as_wild_frames_not_wiring(clean: Path, tmp_path: Path) -> None:
    """Ten poses at x = 10 m ended in exit 5 with "signs that no wiring explains"."""
    folder = _copy(clean, tmp_path)
    ok = spoil.ok_rows(folder)
    wild = [ok[i] for i in range(100, 2000, 190)]
    spoil.place_poses(folder, wild, x=10.0)
    res = estimate_session(load(folder))
    assert res.ok and res.checks["wheels"] == "ok"
    assert res.checks["outlier_poses_dropped"] == len(wild) == 10
    sentence = next(w for w in res.warnings if "wild frames" in w)
    assert "not a wiring fault" in sentence
    assert not any("no wiring explains" in w for w in res.warnings)
    assert _within(res.estimates["ml"]) and _within(res.estimates["paper"])


def test_a_wild_first_or_last_pose_is_dropped_too(short: Path, tmp_path: Path) -> None:
    """The first pose of a session, thrown 0.42 m, was judged against a running median of itself repeated
    (the edges of the reference), kept, and took 4 % off every parameter of paper (8.6 sigma)."""
    folder = _copy(short, tmp_path)
    data = load(folder)
    # The first and last poses a track can hold: those within the encoder readings (none is extrapolated).
    t0, t1 = data.encoders.t[0], data.encoders.t[-1]
    inside = [i for i in spoil.ok_rows(folder) if t0 <= data.poses.t[i] <= t1]
    thrown = spoil.throw_poses(folder, [inside[0], inside[-1]], [0.42, 0.3], np.random.default_rng(4))
    res = estimate_session(load(folder), ["paper", "ml"], validation=False)
    assert res.ok and res.checks["outlier_poses_dropped"] == len(thrown) == 2
    assert np.array_equal(np.sort(res.screened["outliers"]), np.sort([t for t, _ in thrown]))
    assert _within(res.estimates["paper"]) and _within(res.estimates["ml"])


def test_a_wild_heading_on_the_first_or_last_pose_is_dropped_too(short: Path, tmp_path: Path) -> None:
    """40 degrees on the first and last headings went in unseen (the running median's edges repeated
    them) and took paper's wheelbase 14 sigma off."""
    folder = _copy(short, tmp_path)
    data = load(folder)
    t0, t1 = data.encoders.t[0], data.encoders.t[-1]
    inside = [i for i in spoil.ok_rows(folder) if t0 <= data.poses.t[i] <= t1]
    ends = (inside[0], inside[-1])

    def turn(h: list[str], rows: list[list[str]]) -> tuple[list[str], list[list[str]]]:
        for i in ends:
            rows[i][h.index("theta")] = f"{float(rows[i][h.index('theta')]) + math.radians(40):.7f}"
        return h, rows

    spoil.rewrite_csv(folder, "poses.csv", turn)
    res = estimate_session(load(folder), ["paper", "ml"], validation=False)
    assert res.ok and res.checks["outlier_poses_dropped"] == 2
    dropped = np.sort(np.concatenate([res.screened["outliers"], res.screened["flips_dropped"]]))
    assert np.allclose(dropped, np.sort(data.poses.t[list(ends)]))
    assert _within(res.estimates["paper"]) and _within(res.estimates["ml"])


def test_clean_sessions_lose_no_pose_to_the_screen(tmp_path: Path) -> None:
    """Judging the end frames against their neighbours must not make false drops: an extrapolated
    heading trend did, on the last frame of the identification phase of one clean session in twelve."""
    kinds = ("outlier_poses_dropped", "heading_flips_corrected", "heading_flips_dropped")
    for seed in range(12):
        cfg = SimulationConfig(duration=30, validation=15, seed=seed)
        checks = estimate_session(load(simulate_session(tmp_path / f"s{seed}", cfg)), ["paper"]).checks
        dropped = {k: checks[k] for k in kinds}
        assert not any(dropped.values()), (seed, dropped)


def test_too_many_wild_frames_are_refused_with_the_real_cause(short: Path, tmp_path: Path) -> None:
    folder = _copy(short, tmp_path)
    ok = spoil.ok_rows(folder)
    rng = np.random.default_rng(2)
    rows = sorted(rng.choice(len(ok), size=len(ok) // 4, replace=False))
    spoil.throw_poses(folder, [ok[i] for i in rows], rng.uniform(0.05, 0.5, len(rows)).tolist(), rng)
    res = estimate_session(load(folder))
    assert not res.ok
    assert "too many wild frames" in res.message and "wiring" not in res.message


# --------------------------------------------------------------------------- encoder glitches


def test_a_huge_count_is_named_an_encoder_glitch_not_a_camera_gap(clean: Path, tmp_path: Path) -> None:
    """A count of 9.2e18 was explained as the camera losing the robot while it turned 2.8e17 degrees."""
    folder = _copy(clean, tmp_path)
    t, wheel, _ = spoil.encoder_glitch(folder, 800, "left", value=spoil.HUGE_COUNT)
    res = estimate_session(load(folder))
    assert res.ok and res.checks["encoder_glitches"] == 1 and res.checks["hidden_turns"] == 0
    (glitch,) = res.screened["glitches"]
    assert glitch.t == pytest.approx(t) and glitch.kind == "spike" and glitch.wheel == wheel == "left"
    sentence = next(w for w in res.warnings if "encoder glitch" in w)
    assert "9.2e+18" in sentence and "not a camera gap" in sentence
    assert not any("camera lost the robot" in w for w in res.warnings)
    assert _within(res.estimates["ml"]) and _within(res.estimates["paper"])


def test_a_counter_that_jumps_for_good_cuts_the_encoder_stream(short: Path, tmp_path: Path) -> None:
    folder = _copy(short, tmp_path)
    spoil.encoder_glitch(folder, 400, "right", jump=-3000, persist=True)
    res = estimate_session(load(folder), ["paper", "ml"], validation=False)
    assert res.ok and [g.kind for g in res.screened["glitches"]] == ["step"]
    assert res.data["tracks"] == 2  # fitted as two stretches, never across the jump
    assert _within(res.estimates["paper"]) and _within(res.estimates["ml"])


def test_an_encoder_that_keeps_jumping_is_refused_as_an_encoder_fault(short: Path, tmp_path: Path) -> None:
    folder = _copy(short, tmp_path)
    for row in range(50, 950, 60):  # 15 in 1000 readings: more than 1 % of them
        spoil.encoder_glitch(folder, row, "left", jump=2000)
    res = estimate_session(load(folder))
    assert not res.ok and res.checks["encoder_glitches"] == 15
    assert "encoder or its link is faulty" in res.message and "camera" not in res.message


# --------------------------------------------------------------------------- the spoiler itself


def test_spoil_session_spoils_as_asked_and_says_what_it_did(short: Path, tmp_path: Path) -> None:
    folder = _copy(short, tmp_path)
    before = load(folder)
    report = spoil.spoil_session(folder, 7, glitch="value")
    after = load(folder)
    n_ok = int(before.poses.is_ok.sum())
    lengths = [len(run) for run in report.flip_runs]
    assert all(1 <= n <= 30 for n in lengths)
    assert sum(n for n, g in zip(lengths, report.after_gap, strict=True) if not g) == round(0.01 * n_ok)
    # Four camera gaps of 0.5-2 s, two of them cut by a glimpse of 3-15 frames; flip runs after some.
    assert len(report.gaps) == 4 and all(0.5 - 0.06 <= b - a <= 2.0 for a, b in report.gaps)
    blind = np.zeros(before.poses.t.size, dtype=bool)
    for a, b in report.gaps:
        blind |= (before.poses.t >= a) & (before.poses.t <= b)
    assert not after.poses.is_ok[blind].any() and after.poses.is_ok[~blind].all()
    assert np.all(np.isnan(after.poses.theta[blind]))
    ((a, b),) = report.glimpses
    glimpse = (before.poses.t >= a) & (before.poses.t <= b)
    assert 3 <= glimpse.sum() <= 15 and after.poses.is_ok[glimpse].all()
    first, last = np.flatnonzero(glimpse)[[0, -1]]
    assert blind[first - 1] and blind[last + 1]  # seen between two gaps
    ok_t = after.poses.t[after.poses.is_ok]
    for run, g in zip(report.flip_runs, report.after_gap, strict=True):
        i = int(np.searchsorted(ok_t, run[0]))
        # A run after a gap starts on the first frame the tracker saw again; the others touch no gap.
        assert (i > 0 and ok_t[i] - ok_t[i - 1] > 0.4) == g
    assert any(report.after_gap)
    turned = np.isin(after.poses.t, report.flipped_times)
    d = wrap_angle(after.poses.theta[turned] - before.poses.theta[turned])
    assert np.allclose(np.abs(d), math.pi, atol=1e-5)
    moved = np.hypot(after.poses.x - before.poses.x, after.poses.y - before.poses.y)
    thrown = np.isin(after.poses.t, report.thrown_times)
    assert len(report.thrown) == round(0.005 * n_ok)
    assert np.allclose(moved[thrown], [d for _, d in report.thrown], atol=1e-6)
    assert np.all((moved[thrown] >= 0.005 - 1e-6) & (moved[thrown] <= 0.5 + 1e-6))
    assert np.all(moved[~thrown & ~blind] == 0)
    ((t, wheel, kind),) = report.glitches
    row = int(np.flatnonzero(after.encoders.t == t)[0])
    assert kind == "value" and getattr(after.encoders, wheel)[row] == spoil.HUGE_COUNT
