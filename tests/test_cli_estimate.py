"""`labtool estimate`, `validate` and `export` as scripts use them (docs/cli.md)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from estimation_cases import swap_wheel_columns

from labtool.cli import main
from labtool.export.tables import (
    parameter_rows,
    render_text,
    text_table,
    title_line,
    validation_marker_lines,
    validation_rows,
)
from labtool.session.format import RESULTS
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session

PARAMS = ("r_right", "r_left", "wheelbase")


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "20261213T101500Z-generic"
    return simulate_session(out, SimulationConfig(duration=50, validation=30, seed=21))


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def test_estimate_json_follows_the_contract_and_is_results_json(folder: Path, capsys) -> None:
    rc, out, _ = run(capsys, "estimate", str(folder), "--json")
    assert rc == 0
    obj = json.loads(out)
    assert obj["session"] == folder.name and obj["ok"] is True and obj["default"] == "ml"
    assert obj["default_reason"].startswith("ml: ") and "validation error" in obj["default_reason"]
    for key in (
        "heading_flips_corrected",
        "heading_flips_dropped",
        "outlier_poses_dropped",
        "encoder_glitches",
    ):
        assert obj["checks"][key] == 0
    for name in ("ml", "paper", "rls"):
        m = obj["methods"][name]
        assert all(isinstance(m[k], float) for k in (*PARAMS, "alpha_right", "alpha_left"))
        cov = np.array(m["cov"])
        assert cov.shape == (3, 3) and np.allclose(cov, cov.T)
        assert np.allclose([m["std"][k] for k in PARAMS], np.sqrt(np.diag(cov)))
    four = obj["methods"]["four_param"]
    assert set(four) >= {"c11", "c12", "c21", "c22", "consistency"}
    assert set(obj["crlb"]) >= set(PARAMS)
    assert set(obj["identifiability"]) >= {"condition", "ok", "message"} and obj["identifiability"]["ok"]
    assert set(obj["validation"]) >= {"nominal", "ml", "paper"}
    assert set(obj["validation"]["ml"]) >= {"pos_rms", "pos_max", "heading_rms", "pos_final"}
    assert isinstance(obj["warnings"], list)
    assert json.loads((folder / RESULTS).read_text()) == obj
    truth = load(folder).truth.as_array()
    ml = np.array([obj["methods"]["ml"][k] for k in PARAMS])
    assert np.all(np.abs(ml / truth - 1) < 2e-3)


def test_estimate_method_restricts_methods_and_validation(folder: Path, capsys) -> None:
    rc, out, _ = run(capsys, "estimate", str(folder), "--method", "paper", "--json")
    obj = json.loads(out)
    assert rc == 0 and list(obj["methods"]) == ["paper"] and obj["default"] == "paper"
    assert set(obj["validation"]) == {"nominal", "paper"}


def test_estimate_table_is_short_and_readable(folder: Path, capsys) -> None:
    rc, out, err = run(capsys, "estimate", str(folder))
    assert rc == 0
    lines = out.splitlines()
    assert lines[1].split()[:4] == ["method", "r_right", "mm", "r_left"]
    assert any(line.startswith("nominal") for line in lines)
    assert any(line.startswith("ml ") and "±" in line for line in lines)
    assert any(line.startswith("CRLB") for line in lines)
    assert any(line.startswith("* the default, used for exports: ml: ") for line in lines)  # why ml
    assert "estimated in" in err


def test_estimate_and_replay_print_the_same_table_the_app_shows(folder: Path, capsys) -> None:
    """One formatter: the text of `estimate` and `replay` is render_text of the `estimate --json` object."""
    rc, estimated, _ = run(capsys, "estimate", str(folder))
    assert rc == 0
    rc, replayed, _ = run(capsys, "replay", str(folder))
    assert rc == 0 and replayed == estimated
    _, out, _ = run(capsys, "estimate", str(folder), "--json")
    obj = json.loads(out)
    assert estimated == render_text(obj, truth=load(folder).truth) + "\n"
    _, rows = parameter_rows(obj, truth=load(folder).truth)
    lines = estimated.splitlines()
    assert lines[0] == title_line(obj) and "identifiable" in lines[0]
    for cells in rows:  # every row of the app's table, in order, and its numbers
        line = next(line for line in lines if line.startswith(cells[0] + " "))
        assert all(cell in line for cell in cells)
    assert [line.split("  ")[0] for line in lines[2 : 2 + len(rows)]] == [r[0] for r in rows]
    assert any(line.startswith("true (sim)") for line in lines)  # a simulated session shows its truth


def test_unknown_or_impossible_method_is_bad_input(folder: Path, capsys) -> None:
    rc, _, err = run(capsys, "estimate", str(folder), "--method", "magic")
    assert rc == 2 and "unknown method 'magic'" in err
    rc, _, err = run(capsys, "estimate", str(folder), "--method", "umbmark")
    assert rc == 2 and "cannot run" in err and "square" in err


def test_unidentifiable_session_exits_5_with_the_sentence(tmp_path: Path, capsys) -> None:
    bad = simulate_session(tmp_path / "bad", SimulationConfig(duration=30, validation=0, seed=2))
    swap_wheel_columns(bad)
    rc, out, err = run(capsys, "estimate", str(bad), "--json")
    assert rc == 5
    obj = json.loads(out)
    assert obj["ok"] is False and obj["identifiability"]["ok"] is False
    assert "swapped" in obj["identifiability"]["message"]
    assert err.splitlines()[-1].startswith("labtool: ") and "swapped" in err
    rc, out, err = run(capsys, "estimate", str(bad))
    assert rc == 5 and out == "" and "swapped" in err


def test_foreign_session_is_estimated(foreign_session: Path, tmp_path: Path, capsys) -> None:
    copy = tmp_path / "foreign"
    shutil.copytree(foreign_session, copy)
    for p in [copy, *copy.iterdir()]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    rc, out, _ = run(capsys, "estimate", str(copy), "--json")
    assert rc == 0
    obj = json.loads(out)
    truth = load(copy).truth.as_array()
    ml = obj["methods"]["ml"]
    assert all(abs(ml[k] - t) < 4 * ml["std"][k] for k, t in zip(PARAMS, truth, strict=True))


def test_results_json_that_cannot_be_written_is_a_warning(tmp_path: Path, capsys) -> None:
    folder = simulate_session(tmp_path / "ro", SimulationConfig(duration=30, validation=0, seed=4))
    (folder / RESULTS).mkdir()  # something in the way of the atomic rename
    rc, out, err = run(capsys, "estimate", str(folder), "--json")
    assert rc == 0 and json.loads(out)["ok"]
    assert "results.json not written" in err


def test_validate_json_follows_the_contract(folder: Path, capsys) -> None:
    truth = load(folder).truth
    rc, out, _ = run(
        capsys,
        "validate",
        str(folder),
        "--params",
        f"{truth.r_right},{truth.r_left},{truth.wheelbase}",
        "--json",
    )
    assert rc == 0
    obj = json.loads(out)
    assert obj["session"] == folder.name and obj["phase"] == "validation"
    given, nominal = obj["validation"]["given"], obj["validation"]["nominal"]
    for v in (given, nominal):
        assert set(v) >= {"pos_rms", "pos_max", "heading_rms", "pos_final", "distance"}
    assert given["distance"] == nominal["distance"] > 1.0
    assert given["pos_max"] < nominal["pos_max"]
    params = f"{truth.r_right},{truth.r_left},{truth.wheelbase}"
    rc, text, _ = run(capsys, "validate", str(folder), "--params", params)
    shared = [*validation_marker_lines(obj), *text_table(*validation_rows(obj))]  # the shared lines
    assert rc == 0 and text.splitlines()[1:] == shared and len(shared) == 4


def test_validate_rejects_bad_params_and_missing_phase(folder: Path, capsys) -> None:
    rc, _, err = run(capsys, "validate", str(folder), "--params", "0.008,-1,0.05")
    assert rc == 2 and "R_RIGHT,R_LEFT,WHEELBASE" in err
    rc, _, err = run(capsys, "validate", str(folder), "--params", "0.008,0.008,0.053", "--phase", "nope")
    assert rc == 2 and "no 'nope' phase" in err


def test_export_ros_yaml_gives_the_multipliers_on_nominal(folder: Path, capsys) -> None:
    run(capsys, "estimate", str(folder), "--json")
    obj = json.loads((folder / RESULTS).read_text())
    rc, out, _ = run(capsys, "export", str(folder), "--format", "ros-yaml", "--out", "-")
    assert rc == 0
    from ruamel.yaml import YAML

    # The parameters block also carries the covariance lists (docs/ros.md): read it as YAML.
    values = YAML(typ="safe", pure=True).load(out)["diff_drive_controller"]["ros__parameters"]
    ml, nominal = obj["methods"]["ml"], obj["nominal"]
    assert values["wheel_separation"] == pytest.approx(nominal["wheelbase"])
    assert values["wheel_radius"] * values["left_wheel_radius_multiplier"] == pytest.approx(
        ml["r_left"], rel=1e-5
    )
    assert values["wheel_radius"] * values["right_wheel_radius_multiplier"] == pytest.approx(
        ml["r_right"], rel=1e-5
    )
    assert values["wheel_separation"] * values["wheel_separation_multiplier"] == pytest.approx(
        ml["wheelbase"], rel=1e-5
    )
    assert "diff_drive_controller:" in out and "ros__parameters:" in out


def test_export_mat_is_read_back_by_scipy(folder: Path, tmp_path: Path, capsys) -> None:
    from scipy.io import loadmat

    assert run(capsys, "estimate", str(folder), "--json")[0] == 0  # results.json, whichever test ran first
    out_path = tmp_path / "cal.mat"
    rc, out, _ = run(
        capsys, "export", str(folder), "--format", "mat", "--out", str(out_path), "--method", "paper"
    )
    assert rc == 0 and out.strip() == str(out_path)
    mat = loadmat(out_path, simplify_cells=True)
    obj = json.loads((folder / RESULTS).read_text())
    assert mat["method"] == "paper"
    assert mat["r_left"] == pytest.approx(obj["methods"]["paper"]["r_left"])
    assert np.allclose(mat["cov"], obj["methods"]["paper"]["cov"])
    assert mat["results"]["validation"]["nominal"]["pos_max"] == pytest.approx(
        obj["validation"]["nominal"]["pos_max"]
    )
