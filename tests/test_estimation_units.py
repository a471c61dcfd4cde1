"""Sessions in the wrong units, as other tools write them: named before anything is fitted.

Headings in degrees, positions in millimetres or centimetres, a ticks_per_rev four times too
large or too small: each used to be fitted (exit 0, radii of 20 m, or a default chosen on
garbage) with at most a plausibility warning that could not say which unit. Each now ends
with exit 5 and one sentence naming the unit and the fix, and the scales are in `checks`.
Sessions in the right units, however spoilt, keep both scales near 1 and are estimated.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from labtool.estimation import estimate_session
from labtool.estimation.methods import rls
from labtool.estimation.result import Estimate
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile
from labtool.session.reader import load
from labtool.simulation.core import default_truth
from labtool.simulation.sessions import SimulationConfig, simulate_session
from labtool.simulation.spoil import rewrite_csv, spoil_session


def _session(tmp_path: Path, name: str = "s", **config: object) -> Path:
    cfg = {"duration": 40, "validation": 0, "seed": 3, **config}
    return simulate_session(tmp_path / name, SimulationConfig(**cfg))  # type: ignore[arg-type]


def _scale_columns(folder: Path, columns: tuple[str, ...], factor: float) -> None:
    def edit(h: list[str], rows: list[list[str]]) -> tuple[list[str], list[list[str]]]:
        ist = h.index("status")
        for r in rows:
            if r[ist] == "ok":
                for c in columns:
                    r[h.index(c)] = repr(float(r[h.index(c)]) * factor)
        return h, rows

    rewrite_csv(folder, "poses.csv", edit)


def _set_ticks(folder: Path, factor: float) -> None:
    path = folder / "session.json"
    m = json.loads(path.read_text())
    m["robot"]["ticks_per_rev"] *= factor
    path.write_text(json.dumps(m))


@pytest.mark.parametrize(
    ("columns", "factor", "check", "words"),
    [
        (("theta",), 180.0 / math.pi, "heading_scale", "theta looks like degrees"),
        (("theta",), 200.0 / math.pi, "heading_scale", "theta looks like gradians"),
        (("x", "y"), 1000.0, "position_scale", "x and y look like millimetres"),
        (("x", "y"), 100.0, "position_scale", "x and y look like centimetres"),
        (("x", "y"), 1 / 0.0254, "position_scale", "x and y look like inches"),
    ],
)
def test_poses_in_other_units_are_named_and_not_fitted(
    tmp_path: Path, columns: tuple[str, ...], factor: float, check: str, words: str
) -> None:
    folder = _session(tmp_path)
    _scale_columns(folder, columns, factor)
    res = estimate_session(load(folder))
    assert not res.ok and res.estimates == {}
    assert res.checks["units"] == check
    assert words in res.message and "then estimate again" in res.message
    scale = res.checks[check]
    assert scale == pytest.approx(factor, rel=0.1)  # the nominal values are a few percent off the truth


@pytest.mark.parametrize(("factor", "way"), [(4.0, "large"), (0.25, "small")])
def test_a_ticks_per_rev_off_by_a_factor_is_named(tmp_path: Path, factor: float, way: str) -> None:
    folder = _session(tmp_path)
    _set_ticks(folder, factor)
    res = estimate_session(load(folder))
    assert not res.ok and res.checks["units"] == "encoder_scale"
    assert re.search(rf"ticks_per_rev in session.json looks (3\.9|4\.0|4\.1)\d* times too {way}", res.message)
    assert res.checks["heading_scale"] == pytest.approx(factor, rel=0.1)
    assert res.checks["position_scale"] == pytest.approx(factor, rel=0.1)


def test_the_cli_says_it_in_one_line_with_exit_5(tmp_path: Path) -> None:
    folder = _session(tmp_path)
    _scale_columns(folder, ("x", "y"), 1000.0)
    before = sorted(p.name for p in folder.iterdir())
    out = subprocess.run(
        [sys.executable, "-m", "labtool", "estimate", str(folder), "--no-write"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 5, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("labtool: The positions in poses.csv move") and "divide them by 1000" in last
    assert "Traceback" not in out.stderr
    assert sorted(p.name for p in folder.iterdir()) == before


@pytest.mark.parametrize(
    "config",
    [
        {},
        {"slip": 0.002},
        {"missing": 0.3},
        {"sigma_xy": 0.02, "sigma_theta": 0.2},
        {"camera_delay": 0.05},
        {"kind": "square"},
        {"kind": "spin-and-line"},
        {"profile": "turtlebot3_burger"},
    ],
    ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()) or "clean",
)
def test_sessions_in_the_right_units_keep_both_scales_near_one(tmp_path: Path, config: dict) -> None:
    folder = _session(tmp_path, **config)
    res = estimate_session(load(folder))
    assert res.checks["units"] == "ok", res.message
    assert 0.85 < res.checks["heading_scale"] < 1.15
    assert 0.85 < res.checks["position_scale"] < 1.2  # chords lengthen a little under 2 cm of noise


def test_a_spoilt_tracker_does_not_move_the_scales(tmp_path: Path) -> None:
    folder = _session(tmp_path)
    spoil_session(folder, 7, glitch="step")
    res = estimate_session(load(folder))
    assert res.ok and res.checks["units"] == "ok"
    assert res.checks["heading_flips_corrected"] > 0 and res.checks["outlier_poses_dropped"] > 0
    assert 0.9 < res.checks["heading_scale"] < 1.1 and 0.9 < res.checks["position_scale"] < 1.1


def test_a_wiring_fault_is_named_as_wiring_not_as_a_unit(tmp_path: Path) -> None:
    folder = _session(tmp_path)

    def reverse_left(h: list[str], rows: list[list[str]]) -> tuple[list[str], list[list[str]]]:
        i = h.index("left")
        for r in rows:
            r[i] = str(-int(r[i]))
        return h, rows

    rewrite_csv(folder, "encoders.csv", reverse_left)
    res = estimate_session(load(folder))
    assert not res.ok and res.checks["wheels"] == "reversed_left_encoder"
    assert "units" not in res.checks


# --------------------------------------------------------------------------- found on the way


def test_a_simulated_profile_gets_that_robots_truth(tmp_path: Path) -> None:
    """SimulationConfig(profile=...) without `true` used to simulate a Khepera under the TurtleBot's
    nominal values: a robot four times too small for its encoders, which the unit check refuses."""
    cfg = SimulationConfig(profile="turtlebot3_burger", duration=20, validation=0)
    assert cfg.truth == default_truth(load_profile("turtlebot3_burger"))
    data = load(simulate_session(tmp_path / "tb", cfg))
    assert data.truth == cfg.truth
    khepera = default_truth(load_profile("khepera2"))
    assert SimulationConfig().truth == SimulationConfig(true=None).truth == khepera


def test_one_method_that_goes_non_physical_is_left_out_not_blamed_on_the_wiring(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = _session(tmp_path)
    real = rls.estimate

    def negative(trackset, options=None):  # as rls did on a 30 s figure-8 with slip
        out = real(trackset, options)
        p = out.estimate.params
        out.estimate = Estimate("rls", Params(-p.r_right, -p.r_left, -p.wheelbase), out.estimate.cov, {})
        return out

    monkeypatch.setattr(rls, "estimate", negative)
    res = estimate_session(load(folder))
    assert res.ok and "rls" not in res.estimates and res.rls is None
    assert {"ml", "paper"} <= set(res.estimates) and res.default == "ml"
    assert any("rls gives a non-physical result" in w and "left out" in w for w in res.warnings)
    assert "rls" not in res.to_json()["methods"]
    truth = load(folder).truth.as_array()
    ml = res.estimates["ml"]
    assert np.all(np.abs(ml.params.as_array() - truth) < 5 * ml.std)
