"""One validation (issue 21): `estimate`'s validation block and `validate --params` agree for the same
parameters and marker pose, and each names the marker pose it used."""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
from pathlib import Path

import pytest

from labtool.cli import main
from labtool.estimation import estimate_sessions
from labtool.estimation.result import MarkerEstimate
from labtool.estimation.validation import ValidationMarker
from labtool.kinematics.marker import MarkerMount
from labtool.session.format import RESULTS
from labtool.session.reader import load

# The marker really 12 mm ahead of the axle, 8 mm right of it and turned 3 degrees; the tracker is told
# the profile's (centred), so every pose is off the axle by that much.
MARKER = (0.012, -0.008, math.radians(3.0))
SIMULATE = ("--marker", "0.04,0.012,-0.008,3", "--duration", "40", "--validation", "30")
KEYS = ("pos_rms", "pos_max", "pos_final", "heading_rms", "heading_max", "heading_final", "distance")


def cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(args))
    return rc, out.getvalue(), err.getvalue()


def simulated(out: Path, seed: int) -> Path:
    rc, _, err = cli("simulate", "--out", str(out), *SIMULATE, "--seed", str(seed))
    assert rc == 0, err
    return out


@pytest.fixture(scope="module")
def estimated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A session with the marker off the axle, estimated (results.json written): its folder and object."""
    folder = simulated(tmp_path_factory.mktemp("vm") / "offaxle", seed=5)
    rc, out, err = cli("estimate", str(folder), "--json")
    assert rc == 0, err
    return folder, json.loads(out)


@pytest.fixture
def copy(estimated, tmp_path: Path) -> Path:
    """The estimated session, copied: a test may edit or remove its results.json."""
    return Path(shutil.copytree(estimated[0], tmp_path / "copy"))


def validate(folder: Path, method: dict, *extra: str) -> dict:
    params = f"{method['r_right']!r},{method['r_left']!r},{method['wheelbase']!r}"
    rc, out, err = cli("validate", str(folder), "--params", params, "--json", *extra)
    assert rc == 0, err
    return json.loads(out)


def assert_same(a: dict, b: dict) -> None:
    for key in KEYS:
        assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12), key


def test_validate_agrees_with_the_estimate_on_its_fitted_marker_by_default(estimated) -> None:
    folder, est = estimated
    marker = est["validation_marker"]
    assert marker["source"] == "ml" and est["checks"]["validation_marker"] == "ml"
    # ml found the real mount, which the tracker was not told.
    assert marker["forward"] == pytest.approx(MARKER[0], abs=5e-4)
    assert marker["left"] == pytest.approx(MARKER[1], abs=5e-4)
    assert marker["yaw"] == pytest.approx(MARKER[2], abs=math.radians(0.3))
    for name in ("ml", "paper"):  # one marker pose for every method
        got = validate(folder, est["methods"][name])
        assert got["validation_marker"]["source"] == "results.json (ml)"
        assert all(got["validation_marker"][k] == marker[k] for k in ("forward", "left", "yaw"))
        assert_same(got["validation"]["given"], est["validation"][name])
        assert_same(got["validation"]["nominal"], est["validation"]["nominal"])
    rc, text, _ = cli("validate", str(folder), "--params", "7.95mm,8.03mm,54.2mm")
    assert rc == 0 and "validated with the marker pose forward 12.0 mm, left -7.9 mm" in text
    assert "(ml's fit in results.json)" in text
    rc, text, _ = cli("estimate", str(folder), "--no-write")
    assert rc == 0 and "validated with the marker pose forward 12.0 mm, left -7.9 mm" in text
    assert "(ml's fit)" in text


def test_the_configured_marker_validates_worse_and_says_so(estimated) -> None:
    """The same parameters with the poses as recorded: the 14 mm the marker sits off the axle is then
    counted as odometry error, and the output says which marker pose it used."""
    folder, est = estimated
    got = validate(folder, est["methods"]["ml"], "--marker-pose", "configured")
    marker = got["validation_marker"]
    assert marker["source"] == "configured" and marker["forward"] == marker["left"] == marker["yaw"] == 0.0
    assert got["validation"]["given"]["pos_rms"] > 3 * est["validation"]["ml"]["pos_rms"]
    params = ",".join(repr(est["methods"]["ml"][k]) for k in ("r_right", "r_left", "wheelbase"))
    rc, text, _ = cli("validate", str(folder), "--params", params, "--marker-pose", "configured")
    assert rc == 0 and "forward 0.0 mm, left 0.0 mm, yaw 0.00 deg (as the tracker was configured)" in text


def test_a_given_marker_pose_is_where_the_marker_sits(estimated) -> None:
    """--marker-pose F,L,YAW in metres and degrees: ml's fit typed in validates as the estimate did."""
    folder, est = estimated
    m = est["validation_marker"]
    pose = f"{m['forward']!r},{m['left']!r},{math.degrees(m['yaw'])!r}"
    got = validate(folder, est["methods"]["ml"], "--marker-pose", pose)
    assert got["validation_marker"]["source"] == "given"
    assert got["validation_marker"]["yaw"] == pytest.approx(m["yaw"], rel=1e-12)
    assert_same(got["validation"]["given"], est["validation"]["ml"])


def test_a_marker_pose_is_the_inverse_of_a_fits_mount_for_any_configured_marker() -> None:
    """`ValidationMarker.at` undoes `MarkerEstimate.mount` (the configured mount moved by the fit), also
    for a tracker told a marker off the axle and turned."""
    configured = MarkerMount(forward=-0.02, left=0.01, yaw=math.radians(-40.0))
    correction = (0.004, -0.011, math.radians(7.0))
    mount = MarkerEstimate(configured, correction).mount
    back = ValidationMarker.at(mount, configured)
    assert back.correction == pytest.approx(correction, abs=1e-15)
    assert back.mount.offsets == pytest.approx(mount.offsets, abs=1e-15)


@pytest.mark.parametrize(
    "value, said",
    [
        ("0.6,0,0", "within 0.5 m of the axle"),
        ("0.01,0,200", "within 180 degrees"),
        ("0.01", "is not FORWARD,LEFT[,YAW_DEG]"),
        ("0.01,0,1,2", "is not FORWARD,LEFT[,YAW_DEG]"),
        ("nan,0", "'nan,0': the marker's forward offset must be a finite number"),  # no "separation"
        ("0.01,inf,nan", "the marker's left offset and yaw must be finite numbers"),
        ("estimate", "give configured or estimated"),
    ],
)
def test_a_bad_marker_pose_is_one_line(estimated, value: str, said: str) -> None:
    params = ("--params", "0.008,0.008,0.053")
    rc, out, err = cli("validate", str(estimated[0]), *params, f"--marker-pose={value}")
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("labtool: --marker-pose") and said in err and "separation" not in err


def test_without_a_fit_of_this_session_the_configured_marker_is_used_and_said(copy: Path) -> None:
    """No results.json, or another session's: the default says why it is the configured marker, and
    `estimated` is a one-line error that says to estimate first."""
    results = json.loads((copy / RESULTS).read_text())
    for state in ("another session's", "missing"):
        if state == "missing":
            (copy / RESULTS).unlink()
        else:
            (copy / RESULTS).write_text(json.dumps({**results, "session": "20260101T000000Z-other"}))
        got = validate(copy, results["methods"]["ml"])
        marker = got["validation_marker"]
        assert marker["source"] == "configured" and marker["forward"] == 0.0
        said = "is session 20260101T000000Z-other's" if state != "missing" else "is missing"
        assert said in marker["note"]
        rc, _, err = cli("validate", str(copy), "--params", "0.008,0.008,0.053", "--marker-pose", "estimated")
        assert rc == 2 and err.count("\n") == 1 and "run `labtool estimate" in err


def test_an_older_results_json_gives_its_ml_marker_and_a_damaged_one_is_named(copy: Path, estimated) -> None:
    _, est = estimated
    older = {k: v for k, v in est.items() if k != "validation_marker"}  # before it was recorded
    (copy / RESULTS).write_text(json.dumps(older))
    got = validate(copy, est["methods"]["ml"])
    assert got["validation_marker"]["source"] == "results.json (ml)"
    assert_same(got["validation"]["given"], est["validation"]["ml"])
    damaged = {**est, "validation_marker": {**est["validation_marker"], "left": "7 mm"}}
    (copy / RESULTS).write_text(json.dumps(damaged))
    rc, _, err = cli("validate", str(copy), "--params", "0.008,0.008,0.053")
    assert rc == 2 and err.count("\n") == 1 and "results.json: validation_marker must hold" in err
    # The configured marker needs no results.json: a damaged one does not stand in its way.
    rc, _, err = cli("validate", str(copy), "--params", "0.008,0.008,0.053", "--marker-pose", "configured")
    assert rc == 0, err


def test_a_damaged_marker_source_is_said_to_be_damaged_not_unfitted(copy: Path, estimated) -> None:
    """The configured marker stands in for a results.json whose validation_marker.source is none that
    estimate writes; the note says the file is damaged, and keeps "no method could fit it" for the
    estimate that recorded the configured marker because no method fitted one."""
    _, est = estimated
    for source, said, unsaid in (
        ("mll", "is damaged: its validation_marker.source 'mll' is none of ml, paper, configured", "fit it"),
        (7, "validation_marker.source 7 is none of", "fit it"),
        ("configured", "has no fitted marker pose (no method could fit it)", "is damaged"),
    ):
        recorded = {**est, "validation_marker": {**est["validation_marker"], "source": source}}
        (copy / RESULTS).write_text(json.dumps(recorded))
        marker = validate(copy, est["methods"]["ml"])["validation_marker"]
        assert marker["source"] == "configured" and said in marker["note"] and unsaid not in marker["note"]
    rc, _, err = cli("validate", str(copy), "--params", "0.008,0.008,0.053", "--marker-pose", "estimated")
    assert rc == 2 and err.count("\n") == 1 and "no method could fit it" in err


def test_a_pooled_estimate_names_each_sessions_marker_and_validate_agrees(estimated, tmp_path) -> None:
    """Pooled, each session's validation phase is validated with that session's marker pose (the
    pooled ml's fit of it): `validation_marker` is keyed by session, and `validate` given that pose
    and the pooled parameters gives the pooled validation's numbers."""
    first = estimated[0]
    second = simulated(tmp_path / "second", seed=6)
    res = estimate_sessions([load(first), load(second)], ["ml", "paper"]).to_json()
    markers = res["validation_marker"]
    assert set(markers) == {first.name, second.name}
    for folder in (first, second):
        m = markers[folder.name]
        assert m["source"] == "ml" and m["forward"] == pytest.approx(MARKER[0], abs=5e-4)
        pose = f"{m['forward']!r},{m['left']!r},{math.degrees(m['yaw'])!r}"
        got = validate(folder, res["methods"]["ml"], "--marker-pose", pose)
        assert_same(got["validation"]["given"], res["validation"][folder.name]["ml"])
