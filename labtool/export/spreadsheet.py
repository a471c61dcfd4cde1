"""CSV export for spreadsheets: the parameters, and each phase's trajectory beside every odometry.

The session's own CSV files are raw (counts, poses at their own times); a
spreadsheet user wants one table per question. `parameters.csv` has a row per
method; `trajectory.csv` has a row per camera pose, with the encoder counts
interpolated at that time and the pose each parameter set dead-reckons, from
the start pose the phase's first seconds of poses give, as the validation
starts it (`report.phase_trajectories`; a first pose alone would leave a
positions-only session, whose poses have no heading, without odometry).
"""

from __future__ import annotations

import csv
from pathlib import Path

from labtool.estimation import SessionResults
from labtool.export.report import parameter_sets, phase_trajectories
from labtool.kinematics.params import PARAM_NAMES
from labtool.session.data import SessionData


def write_csv_export(data: SessionData, results: SessionResults, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    obj = results.to_json()
    params_path = folder / "parameters.csv"
    with open(params_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(
            ["method"]
            + [f"{n}_m" for n in PARAM_NAMES]
            + [f"{n}_std_m" for n in PARAM_NAMES]
            + [f"{n}_ci95_{side}_m" for n in PARAM_NAMES for side in ("lo", "hi")]
            + ["validation_pos_rms_m", "validation_pos_max_m", "validation_heading_rms_rad"]
        )
        errors = obj.get("validation") or {}
        rows = {"nominal": {**obj["nominal"], "std": {}, "ci95": {}}}
        rows.update({k: v for k, v in obj["methods"].items() if "r_right" in v})
        for name, m in rows.items():
            e = errors.get(name) or {}
            std, ci = m.get("std") or {}, m.get("ci95") or {}
            w.writerow(
                [name]
                + [m[n] for n in PARAM_NAMES]
                + [std.get(n, "") for n in PARAM_NAMES]
                + [(ci.get(n) or ["", ""])[k] for n in PARAM_NAMES for k in (0, 1)]
                + [e.get("pos_rms", ""), e.get("pos_max", ""), e.get("heading_rms", "")]
            )
    sets = parameter_sets(results, obj, data.truth)
    traj_path = folder / "trajectory.csv"
    with open(traj_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        names = list(sets)
        w.writerow(
            ["phase", "t", "x_camera", "y_camera", "theta_camera"]
            + [f"{axis}_{name.split(' ')[0]}" for name in names for axis in ("x", "y", "theta")]
        )
        for phase in data.phases:
            tr = phase_trajectories(data, phase, sets)
            if tr is None:
                continue
            for i in range(tr.t.size):
                row = [phase.name, f"{tr.t[i]:.6f}", *(f"{v:.7f}" for v in tr.camera[i])]
                for name in names:
                    row.extend(f"{v:.7f}" for v in tr.odometry[name][i])
                w.writerow(row)
    return [params_path, traj_path]
