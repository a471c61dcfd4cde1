"""The camera calibration's metric scale carried into the intervals (estimation/calibration_scale.py)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from labtool.cli import main
from labtool.estimation import estimate_session, estimate_sessions
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session
from labtool.vision.floor_scale import UNMEASURED_PRINT, floor_scale_std


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    root = tmp_path_factory.mktemp("scale")
    return [
        load(simulate_session(root / f"s{k}", SimulationConfig(duration=40, validation=0, seed=70 + k)))
        for k in range(2)
    ]


def test_the_scale_widens_every_estimate_and_the_bound_by_s2_p_pT(sessions):
    data = sessions[0]
    plain = estimate_session(data, ["ml", "paper"], validation=False)
    s = 0.002
    scaled = estimate_session(replace(data, camera={"scale_std": s}), ["ml", "paper"], validation=False)
    for name in ("ml", "paper"):
        p = plain.estimates[name].params.as_array()
        assert scaled.estimates[name].params.as_array() == pytest.approx(p)
        np.testing.assert_allclose(
            scaled.estimates[name].cov, plain.estimates[name].cov + s**2 * np.outer(p, p), rtol=1e-9
        )
    p = plain.estimates["ml"].params.as_array()
    np.testing.assert_allclose(scaled.crlb.cov, plain.crlb.cov + s**2 * np.outer(p, p), rtol=1e-9)
    # 0.2 % of an 8 mm radius is 16 um, far above a 40 s session's few um: named as dominating.
    assert scaled.noise["scale"] == {
        "relative_std": s, "source": "camera.json", "dominates": ["r_right", "r_left", "wheelbase"]
    }
    assert plain.noise["scale"] == {"relative_std": 0.0, "source": "none"}


def test_the_option_overrides_the_camera_file_and_zero_turns_it_off(sessions):
    data = replace(sessions[0], camera={"scale_std": 0.002})
    off = estimate_session(data, ["paper"], validation=False, scale_std=0.0)
    assert off.noise["scale"]["source"] == "--scale-std" and "dominates" not in off.noise["scale"]
    none = estimate_session(replace(data, camera=None), ["paper"], validation=False)
    np.testing.assert_allclose(off.estimates["paper"].cov, none.estimates["paper"].cov, rtol=1e-12)


def test_pooled_sessions_carry_one_common_scale_not_an_averaged_one(sessions):
    s = 0.002
    datas = [replace(d, camera={"scale_std": s}) for d in sessions]
    pooled = estimate_sessions(datas, ["ml", "paper"])
    plain = estimate_sessions(sessions, ["ml", "paper"])
    p = plain.estimates["paper"].params.as_array()
    np.testing.assert_allclose(
        pooled.estimates["paper"].cov, plain.estimates["paper"].cov + s**2 * np.outer(p, p), rtol=1e-9
    )
    # Two sessions halve the noise's variance, never the scale's: the pooled std stays above s p.
    assert np.all(pooled.estimates["ml"].std > s * p)


def test_the_table_says_when_the_scale_dominates_and_json_carries_it(sessions, capsys, tmp_path):
    folder = sessions[0].folder
    assert main(["estimate", str(folder), "--no-write", "--scale-std", "0.002"]) == 0
    out = capsys.readouterr().out
    assert "σ includes the calibration's metric scale, ± 0.2 % (from --scale-std): it is most of the" in out
    assert main(["estimate", str(folder), "--no-write", "--json", "--scale-std", "0"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["noise"]["scale"] == {"relative_std": 0.0, "source": "--scale-std"}


@pytest.mark.parametrize("value", ["0.5", "-0.001", "nan"])
def test_a_scale_std_that_is_not_a_fraction_is_one_sentence(sessions, capsys, value):
    assert main(["estimate", str(sessions[0].folder), "--no-write", f"--scale-std={value}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scale-std" in err[0] and "fraction" in err[0]


def test_a_camera_file_scale_std_that_is_not_a_fraction_is_refused(tmp_path, capsys):
    from labtool.vision.camera_model import CameraModel

    path = tmp_path / "camera.json"
    cam = CameraModel((640, 480), np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]]), np.zeros(5))
    d = cam.to_dict() | {"scale_std": 3}
    path.write_text(json.dumps(d))
    with pytest.raises(Exception, match="'scale_std' is a fraction"):
        CameraModel.load(path)


def test_the_floor_scale_adds_the_print_and_the_pose_fit():
    # A square measured to 0.01 % and a 1 mm height std on a camera 1.6 m above a 35 mm marker plane.
    s = floor_scale_std(1.6, 0.035, 0.001, square=0.06, square_std=0.000006)
    assert s == pytest.approx(np.hypot(1e-4 * 1.6, 0.001) / 1.565)
    assert floor_scale_std(1.6, 0.035, 0.0, square=0.06) == pytest.approx(UNMEASURED_PRINT * 1.6 / 1.565)
    assert floor_scale_std(1.6, 0.035, 0.001) == pytest.approx(0.001 / 1.565)  # surveyed points
