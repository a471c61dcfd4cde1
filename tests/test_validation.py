"""Validation: dead reckoning on data the estimate never saw, against the camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from estimation_cases import TRUE

from labtool.errors import SessionError
from labtool.estimation import estimate_session
from labtool.estimation.validation import validate
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory):
    # Truth 2 % off nominal, as the accuracy target states.
    true = Params(0.008 * 1.02, 0.008 * 0.98, 0.053 * 1.02)
    cfg = SimulationConfig(duration=60, validation=40, seed=12, true=true)
    return load(simulate_session(tmp_path_factory.mktemp("val") / "s", cfg)), true


def test_true_parameters_leave_only_camera_noise(session) -> None:
    data, true = session
    res = validate(data, {"true": true})
    s = res["true"].summary()
    assert s["pos_rms"] < 0.004  # 2 mm camera noise per axis: ~2.8 mm RMS norm
    assert s["heading_rms"] < 0.035  # 1.5 degree heading noise
    assert s["distance"] > 2.0
    assert res["nominal"].summary()["pos_max"] > 10 * s["pos_max"]


def test_a_c_matrix_validates_like_its_parameters(session) -> None:
    data, true = session
    res = validate(data, {"params": true, "c": true.c_matrix()})
    a, b = res["params"].summary(), res["c"].summary()
    assert a["pos_rms"] == pytest.approx(b["pos_rms"], rel=1e-9)


def test_calibrated_parameters_cut_the_validation_error_tenfold(session) -> None:
    data, _ = session
    res = estimate_session(data)
    nominal = res.validation["nominal"].summary()["pos_max"]
    assert res.validation["ml"].summary()["pos_max"] * 10 < nominal
    assert res.cross_validation is None  # there is a validation phase


def test_without_a_validation_phase_time_blocks_are_cross_validated(tmp_path: Path) -> None:
    data = load(simulate_session(tmp_path / "cv", SimulationConfig(duration=60, validation=0, seed=3)))
    res = estimate_session(data)
    assert res.validation is None
    cv = res.to_json()["cross_validation"]
    assert cv["kind"] == "time-blocked cross-validation" and cv["blocks"] == 4
    assert "no validation phase" in cv["note"]
    assert cv["ml"]["pos_rms"] < cv["nominal"]["pos_rms"]
    with pytest.raises(SessionError, match="no 'validation' phase"):
        validate(data, {"true": TRUE})


def test_errors_grow_from_the_aligned_start(session) -> None:
    data, true = session
    bad = Params(true.r_right * 1.01, true.r_left, true.wheelbase)
    r = validate(data, {"bad": bad})["bad"]
    early = r.pos_err[r.t < r.t[0] + 2.0].mean()
    assert early < 0.01 and r.pos_err.max() > 3 * early
    assert np.all(np.isfinite(r.heading_err))


def test_flips_and_wild_poses_in_the_validation_phase_are_counted_and_said(tmp_path: Path) -> None:
    """The validation phase is screened as the identification data are; what the screen repaired there
    is a camera fault the operator hears of, not silently dropped."""
    import shutil

    from labtool.simulation import spoil

    source, true = _spoilable(tmp_path)
    clean = estimate_session(load(source), ["paper", "ml"])
    folder = Path(shutil.copytree(source, tmp_path / "spoilt"))
    data = load(folder)
    val = data.phase("validation")
    ok = [i for i in spoil.ok_rows(folder) if val.t0 + 2.0 < data.poses.t[i] < val.t1 - 2.0]
    spoil.flip_headings(folder, ok[100:103])
    thrown = spoil.throw_poses(folder, ok[300:310:2], [0.3] * 5, np.random.default_rng(2))
    res = estimate_session(load(folder), ["paper", "ml"])
    assert res.ok
    assert clean.checks["validation_heading_flips_corrected"] == 0
    assert res.checks["validation_heading_flips_corrected"] == 3
    assert res.checks["validation_outlier_poses_dropped"] == len(thrown) == 5
    assert res.checks["heading_flips_corrected"] == 0 and res.checks["outlier_poses_dropped"] == 0
    assert any(w.startswith("in the validation phase, 3 camera heading(s)") for w in res.warnings)
    assert any(w.startswith("in the validation phase, 5 camera pose(s)") for w in res.warnings)
    # Repaired, the validation error is the clean session's, not a thrown pose's 0.3 m.
    for method in ("ml", "paper"):
        spoilt_max = res.validation[method].summary()["pos_max"]
        assert spoilt_max == pytest.approx(clean.validation[method].summary()["pos_max"], rel=0.05)
    est = res.estimates["ml"]
    assert np.all(np.abs(est.params.as_array() - true.as_array()) < 4 * est.std)


def _spoilable(tmp_path: Path) -> tuple[Path, Params]:
    true = Params(0.008 * 1.01, 0.008 * 0.99, 0.053 * 1.01)
    cfg = SimulationConfig(duration=40, validation=30, seed=4, true=true)
    return simulate_session(tmp_path / "s", cfg), true
