"""`labtool plan [--path KIND] [--duration S] [--calibration FILE]`: compare paths before driving.

For each path: its duration, length and peak wheel speed, whether it returns
to its start, whether it stays in the camera's view (the arena of
--calibration, or of the simulated camera), and the Cramér-Rao bound and
condition of the identification it would give for an assumed camera noise --
the uncertainty to expect from the best estimator, and whether some
combination of the parameters would stay unidentified. The bound is that of
the model ml would fit: with the marker's pose on the robot where the path
identifies it (the `marker` column: fitted, or assumed as configured), and a
path whose identification is too short for the residuals to show wheel slip
(under identifiability.SLIP_VISIBLE s) is flagged with the reason. The path
options are `labtool run`'s (labtool/commands/path_options.py), so a path
planned here is the path `run` drives with the same options.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from labtool.commands.path_options import add_path_options, add_profile_option, path_plan_from, profile_from
from labtool.errors import BadInput, CheckFailed
from labtool.planning.arena import Arena
from labtool.planning.bound import DEFAULT_SIGMA_THETA, DEFAULT_SIGMA_XY, planned_bound
from labtool.planning.paths import PATH_KINDS, PathRejected, check_path
from labtool.simulation.references import PLAN_NOTES, REFERENCE_PERIODS, REFERENCES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="compare paths before driving: arena fit, closure, predicted CRLB and identifiability",
        description=__doc__.splitlines()[0].split(": ", 1)[1],
    )
    add_path_options(p, validation=False, every_kind=True)
    add_profile_option(p)
    p.add_argument("--calibration", type=Path, help="camera.json whose floor view is the arena")
    p.add_argument("--start", default="0,0,0", metavar="X,Y,THETA", help="start pose (m, m, rad)")
    p.add_argument(
        "--noise",
        default=f"{DEFAULT_SIGMA_XY},{math.degrees(DEFAULT_SIGMA_THETA):g}",
        metavar="XY,THETA_DEG",
        help="assumed camera noise (default 0.002 m, 1.5 deg)",
    )
    p.add_argument(
        "--slip",
        type=float,
        default=0.0,
        metavar="M_PER_SQRT_M",
        help="expected wheel slip, m per root metre rolled (default 0: the white-noise bound)",
    )
    p.add_argument(
        "--noise-from",
        type=Path,
        metavar="SESSION",
        help="take the camera noise and the slip from an estimated session of this robot (its results.json)",
    )
    p.add_argument(
        "--reference",
        choices=REFERENCES,
        default=None,
        help="what will report the robot's pose (camera, lidar: a scan matcher's drifting pose, positions: "
        "no heading): a sentence says what each path identifies with it",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _noise_from(folder: Path, heading: bool) -> tuple[float, float, float]:
    """(sigma_xy m, sigma_theta deg, slip m/sqrt(m)) that a session's estimate measured. A session of
    positions without a heading measured no heading noise: for a plan with positions too (`heading`
    false) none is needed, and the default stands in for the unused value."""
    from labtool.session.results import read_results

    results = read_results(folder)
    noise = dict((results or {}).get("noise") or {})
    if noise.get("sigma_theta") is None and isinstance(noise.get("sigma_xy"), int | float):
        if heading:
            raise BadInput(
                f"{folder}'s poses had no heading, so its estimate measured no heading noise: plan with "
                "--reference positions, or give the camera's noise with --noise instead of --noise-from."
            )
        noise["sigma_theta"] = DEFAULT_SIGMA_THETA
    values = [noise.get(k) for k in ("sigma_xy", "sigma_theta", "slip_m_per_sqrt_m")]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values):
        raise BadInput(
            f"{folder} has no single-session noise estimate in results.json: run 'labtool estimate {folder}' "
            "first (a pooled or failed estimate has none)."
        )
    return float(values[0]), math.degrees(float(values[1])), float(values[2])


def _arena(calibration: Path | None) -> tuple[Arena, str]:
    if calibration is not None:
        from labtool.vision.camera_model import CameraModel

        camera = CameraModel.load(calibration)
        height = camera.marker_height or 0.0
        return Arena.from_camera(camera, height), str(calibration)
    from labtool.capture.rig import camera_model_of, sim_pinhole

    return Arena.from_camera(camera_model_of(sim_pinhole(), 0.035), 0.035), "simulated camera"


def _floats(text: str, n: int, what: str) -> list[float]:
    from labtool.errors import BadInput

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise BadInput(f"{what} '{text}' needs {n} comma-separated numbers")
    return values


def _check_noise(sigma_xy: float, sigma_deg: float, heading: bool) -> None:
    """The bound divides by the noise: a zero (or negative) one is no camera, and its information is
    singular (a LinAlgError traceback before). Positions without a heading have no heading noise."""
    if not (sigma_xy > 0 and (sigma_deg > 0 or not heading)):
        what = "position" if not sigma_xy > 0 else "heading"
        raise BadInput(
            f"--noise {sigma_xy:g},{sigma_deg:g}: the {what} noise must be above 0 (a camera without noise "
            "is not a camera); give the camera's noise, e.g. --noise 0.002,1.5"
        )


def run(args: argparse.Namespace) -> int:
    profile = profile_from(args)
    arena, arena_source = _arena(args.calibration)
    x0, y0, th0 = _floats(args.start, 3, "--start")
    sigma_xy, sigma_deg = _floats(args.noise, 2, "--noise")
    slip = args.slip
    if not (math.isfinite(slip) and 0 <= slip < 0.1):
        raise BadInput(f"--slip {slip:g}: give metres per root metre rolled, e.g. 0.001.")
    heading = args.reference != "positions"  # positions only: the bound of the positions-only model
    if args.noise_from is not None:
        sigma_xy, sigma_deg, slip = _noise_from(args.noise_from, heading)
    _check_noise(sigma_xy, sigma_deg, heading)
    kinds = [args.path] if args.path else list(PATH_KINDS)
    chosen = replace(path_plan_from(args), validation=0.0)  # a number out of range: exit 2 at once
    rows: list[dict[str, Any]] = []
    for kind in kinds:
        try:
            (identification,) = replace(chosen, kind=kind).plans(profile)
        except BadInput as exc:  # e.g. --direction both, which only a square goes
            if args.path:
                raise
            rows.append({"path": kind, "duration": args.duration, "ok": False, "refused": str(exc)})
            continue
        schedule = identification.schedule
        row: dict[str, Any] = {"path": kind, "duration": schedule.duration, "peak_units": schedule.peak_units}
        try:
            prediction = check_path(schedule, profile, arena=arena, pose0=(x0, y0, th0))
        except PathRejected as exc:
            row.update(ok=False, refused=str(exc))
            rows.append(row)
            continue
        bound = planned_bound(
            [prediction],
            profile,
            sigma_xy=sigma_xy,
            sigma_theta=math.radians(sigma_deg),
            slip=slip,
            heading=heading,
            **({"camera_period": REFERENCE_PERIODS["positions"]} if not heading else {}),
        )
        warnings = [note for note in (bound.marker_note, bound.slip_note) if note]
        row.update(
            ok=bound.ok,
            refused=None,
            length=prediction.length,
            closure=prediction.closure,
            # A singular information has no bound: its pseudo-inverse's numbers mean nothing.
            crlb=bound.std if bound.ok else dict.fromkeys(bound.std),
            condition=bound.condition,
            message=bound.message,
            crlb_marker_known=bound.std_marker_known if bound.ok else dict.fromkeys(bound.std_marker_known),
            marker={
                "estimated": bound.marker,
                "crlb": {k: (v if math.isfinite(v) else None) for k, v in bound.marker_std.items()},
                "note": bound.marker_note,
            },
            seconds=bound.seconds,
            slip_visible=bound.slip_note is None,
            warnings=warnings,
        )
        rows.append(row)
    if args.json:
        obj = {
            "profile": profile.model,
            "arena": arena_source,
            "noise": [sigma_xy, sigma_deg],
            "slip_m_per_sqrt_m": slip,
            "paths": rows,
            **(
                {"reference": args.reference, "reference_note": PLAN_NOTES[args.reference]}
                if args.reference
                else {}
            ),
        }
        print(json.dumps(obj, indent=2))
    else:
        w, h = arena.size
        noise = (
            f"{sigma_xy * 1000:.3g} mm, {sigma_deg:.3g} deg"
            if heading
            else f"{sigma_xy * 1000:.3g} mm, positions only at {1 / REFERENCE_PERIODS['positions']:.3g} Hz"
        )
        print(
            f"arena: {arena_source}, {w:.2f} x {h:.2f} m; noise {noise}"
            f"{f', slip {slip * 1000:.3g} mm per root metre' if slip > 0 else ''}; robot: {profile.name}"
        )
        crlb_head = "CRLB r_right / r_left / b  um"
        print(f"{'path':<14} {'s':>6} {'m':>6} {'closes mm':>9}  {crlb_head:>30}  {'marker':<8} condition")
        for r in rows:
            if r.get("refused"):
                print(f"{r['path']:<14} {r['duration']:6.1f}  refused: {r['refused']}")
                continue
            c = r["crlb"]
            crlb = " / ".join(
                "—" if c[n] is None else f"{c[n] * 1e6:.{2 if n != 'wheelbase' else 1}f}"
                for n in ("r_right", "r_left", "wheelbase")
            )
            marker = "fitted" if r["marker"]["estimated"] else "assumed"
            print(
                f"{r['path']:<14} {r['duration']:6.1f} {r['length']:6.2f} {r['closure'] * 1000:9.1f}  "
                f"{crlb:>30}  {marker:<8} {r['condition']:.2g}{'' if r['ok'] else '  ' + r['message']}"
            )
        print(
            "CRLB of the model ml would fit: with the marker's pose on the robot where the path "
            "identifies it (marker fitted), else with the configured marker (assumed)"
            + ("; and the wheels' slip" if slip > 0 else "; no wheel slip assumed (--slip, --noise-from)")
        )
        if args.reference:
            print(f"reference {args.reference}: {PLAN_NOTES[args.reference]}")
        for r in rows:
            for warning in r.get("warnings") or []:
                print(f"warning: {r['path']}: {warning}")
    if args.path and not rows[0]["ok"]:
        raise CheckFailed(rows[0].get("refused") or rows[0].get("message") or "the path is not usable")
    return 0
