"""A camera whose timestamps lag the encoders: ml finds the offset and corrects it; none is not invented."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from estimation_cases import TRUE

from labtool.estimation import estimate_session
from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import make_path
from labtool.session.reader import load
from labtool.simulation.core import LabConfig, Segment, simulate_segments


def _session(tmp_path: Path, delay: float) -> Path:
    sched = make_path("generic", 60, load_profile("khepera2"), seed=4)
    cfg = LabConfig(seed=4, camera_delay=delay)
    return simulate_segments(tmp_path / f"d{delay}", [Segment("identification", sched.duration, sched)], cfg)


def test_a_40_ms_camera_lag_is_found_and_corrected(tmp_path: Path) -> None:
    res = estimate_session(load(_session(tmp_path, 0.040)), ["ml"])
    ml = res.estimates["ml"]
    assert ml.extra["time_offset_fitted"]
    assert ml.extra["time_offset"] == pytest.approx(0.040, abs=4 * ml.extra["time_offset_std"] + 0.002)
    assert np.all(np.abs(ml.params.as_array() - TRUE.as_array()) < 4 * ml.std)
    assert any("lag the encoders" in w for w in res.warnings)


def test_no_offset_is_fitted_when_there_is_none(tmp_path: Path) -> None:
    res = estimate_session(load(_session(tmp_path, 0.0)), ["ml"])
    ml = res.estimates["ml"]
    assert not ml.extra["time_offset_fitted"] and ml.extra["time_offset"] == 0.0
    assert abs(ml.extra["time_offset_probe"]) < 4 * ml.extra["time_offset_std"]
