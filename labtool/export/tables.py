"""The results tables, as rows of text from the `labtool estimate --json` object (docs/cli.md).

The one formatter of the estimates: `labtool estimate`, `replay` and `run`
print `render_text`, the app's Results screen fills its tables with
`parameter_rows` and `validation_rows` and its lines with `title_line` and
`note_lines`, so every front end shows the same numbers the same way.
Plain functions of the JSON, so a results.json written last year reads the
same: lengths in millimetres at the edge (SI inside), a method the session
could not run shown as '-', never as a made-up zero, and a Cramér-Rao bound
that does not exist (data that cannot identify a parameter: its information
is singular, the bound infinite) shown as '—', never as the 0.0 a
pseudo-inverse gives. `legend_lines` says under the table what '*', '±' and
σ/CRLB mean, and why the default method is the default.
"""

from __future__ import annotations

import math
from typing import Any

from labtool.kinematics.params import PARAM_NAMES, Params
from labtool.session.pose_source import PoseSource

DIGITS = {"r_right": 4, "r_left": 4, "wheelbase": 3}
METHOD_ORDER = ("paper", "four_param", "ml")
VALIDATION_ORDER = ("nominal", "paper", "four_param", "ml")

Table = tuple[list[str], list[list[str]]]  # header, rows


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def modelled_slip(noise: dict[str, Any]) -> float | None:
    """The wheels' slip (m per root metre rolled) that ml's model with slip estimated, from results.json
    `noise`; None where that model was not fitted (the white model's 0 is no estimate) or the number is
    none (a hand-edited file). A pooled estimate's per-session slips are not one number: None too."""
    slip = _number(noise.get("slip_m_per_sqrt_m"))
    return slip if slip is not None and slip > 0 and "slip" in str(noise.get("model")) else None


def mm(value: Any, digits: int = 3) -> str:
    v = _number(value)
    return "-" if v is None else _fixed(v * 1000, digits)


def _fixed(v: float, digits: int) -> str:
    """v with `digits` decimals, never '-0.00' (a marker offset of -0.001 mm is no offset)."""
    return f"{round(v, digits) + 0.0:.{digits}f}"


STD_FIGURES = 2  # a ± is printed with at least this many significant digits, whatever its size
MAX_DECIMALS = 12


def decimals_for(std: float | None, digits: int) -> int:
    """Decimals that show `std` (already in display units) with STD_FIGURES significant digits, and
    never fewer than `digits`: a bound of 0.00013 mm printed to 4 decimals would read '± 0.0001', one
    of 0.00003 mm '± 0.0000'."""
    if std is None or not math.isfinite(std) or std <= 0:
        return digits
    return min(MAX_DECIMALS, max(digits, STD_FIGURES - 1 - math.floor(math.log10(std))))


def plus_minus(value: float | None, std: float | None, digits: int) -> str:
    """'value ± std' (display units), both to the decimals the std needs (`decimals_for`); the value
    alone with `digits` decimals when there is no std, '± std' alone when there is no value."""
    d = decimals_for(std, digits)
    text = "" if value is None else _fixed(value, d)
    if std is None:
        return text
    return f"{text} ± {std:.{d}f}" if text else f"± {std:.{d}f}"


def with_std(value: Any, std: Any, digits: int) -> str:
    v, s = _number(value), _number(std)
    if v is None:
        return "-"
    return plus_minus(v * 1000, None if s is None else s * 1000, digits)


def four_param_params(method: dict[str, Any]) -> dict[str, float | None]:
    """The 4-parameter model read as physical parameters through its first row (radii and wheelbase)."""
    row1 = (method.get("implied") or {}).get("row1")
    if isinstance(row1, dict):
        return {n: _number(row1.get(n)) for n in PARAM_NAMES}
    c = [_number(method.get(k)) for k in ("c11", "c12", "c21", "c22")]
    if any(v is None for v in c) or not c[2] or not c[3]:
        return dict.fromkeys(PARAM_NAMES)
    implied, _ = Params.from_c_rows([[c[0], c[1]], [c[2], c[3]]])
    return implied.as_dict()


def default_method(results: dict[str, Any]) -> str | None:
    methods = results.get("methods") or {}
    name = results.get("default")
    if name in methods:
        return str(name)
    for candidate in ("ml", "paper"):
        if candidate in methods:
            return candidate
    return None


def _nominal(results: dict[str, Any], fallback: Params | None) -> dict[str, Any] | None:
    nominal = results.get("nominal")
    if isinstance(nominal, dict):
        return nominal
    return fallback.as_dict() if fallback is not None else None


PARAMETER_HEADER = ["method", "r_right mm", "r_left mm", "wheelbase mm", "σ/CRLB"]


def _data_blocks(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The results' `data`, and each session's under it where the estimate is pooled."""
    data = results.get("data") or {}
    return [data, *(v for v in data.values() if isinstance(v, dict))]


def averaged_sides(results: dict[str, Any]) -> tuple[int, int] | None:
    """The wheels per side (left, right) of a session whose sides are the means of several wheels
    (results `data.wheelbase` "effective"; of any session, pooled), else None."""
    for d in _data_blocks(results):
        sides = d.get("wheels_per_side")
        if d.get("wheelbase") == "effective" and isinstance(sides, list) and len(sides) == 2:
            return int(sides[0]), int(sides[1])
    return None


def wheelbase_label(results: dict[str, Any]) -> str:
    """"effective wheelbase" where the sides are averaged wheels (a skid-steer: what its turning
    shows, not the distance between its wheels), else "wheelbase"."""
    return "effective wheelbase" if averaged_sides(results) else "wheelbase"


def parameter_header(results: dict[str, Any]) -> list[str]:
    """PARAMETER_HEADER with the wheelbase named as `wheelbase_label` names it."""
    effective = averaged_sides(results) is not None
    return [c.replace("wheelbase", "eff. wheelbase") if effective else c for c in PARAMETER_HEADER]


def parameter_rows(
    results: dict[str, Any], *, truth: Params | None = None, nominal: Params | None = None
) -> Table:
    """One row per method (as in the paper's Table 1): values ± std in mm and std / CRLB.

    Rows: nominal (the results' own, else `nominal`), paper, four_param, ml,
    then any other method the session supported, the Cramér-Rao bound, and
    the simulator's truth when known; the default method is marked with '*'.
    """
    methods = results.get("methods") or {}
    best = default_method(results)
    names = [m for m in METHOD_ORDER if m in methods]
    names += [m for m in methods if m not in names]
    rows = []
    nominal_values = _nominal(results, nominal)
    if nominal_values is not None:
        rows.append(["nominal", *(mm(nominal_values.get(n), DIGITS[n]) for n in PARAM_NAMES), ""])
    for m in names:
        data = methods[m] or {}
        label = f"{m} *" if m == best else m
        if m == "four_param":
            implied = four_param_params(data)
            rows.append([label, *(mm(implied[n], DIGITS[n]) for n in PARAM_NAMES), ""])
            continue
        std = data.get("std") or {}
        values = [with_std(data.get(n), std.get(n), DIGITS[n]) for n in PARAM_NAMES]
        rows.append([label, *values, _crlb_ratios(results, m)])
    crlb = results.get("crlb") or {}
    if crlb:
        bounds = [_bound(results, n) for n in PARAM_NAMES]
        cells = [
            NO_BOUND if b is None else plus_minus(None, b * 1000, DIGITS[n])
            for b, n in zip(bounds, PARAM_NAMES, strict=True)
        ]
        rows.append(["CRLB", *cells, ""])
    if truth is not None:
        rows.append(["true (sim)", *(mm(getattr(truth, n), DIGITS[n]) for n in PARAM_NAMES), ""])
    return parameter_header(results), rows


NO_BOUND = "—"  # the bound does not exist: the data cannot identify the parameter


def bound_exists(results: dict[str, Any]) -> bool:
    """Whether the session's data identify the parameters, so that a Cramér-Rao bound exists at all."""
    return bool((results.get("identifiability") or {}).get("ok", True))


def _bound(results: dict[str, Any], name: str) -> float | None:
    """The CRLB of one parameter (m), or None where there is none (singular information: infinite)."""
    bound = _number((results.get("crlb") or {}).get(name))
    if bound is None or bound <= 0 or not bound_exists(results):
        return None
    return bound


def _no_bound(results: dict[str, Any], name: str) -> bool:
    """Whether the bound of `name` is known not to exist (rather than simply not computed)."""
    return not bound_exists(results) or (bool(results.get("crlb")) and _bound(results, name) is None)


def _crlb_ratios(results: dict[str, Any], method: str) -> str:
    data = (results.get("methods") or {}).get(method) or {}
    ratios = []
    for name in PARAM_NAMES:
        if _no_bound(results, name):
            ratios.append(NO_BOUND)
            continue
        ratio = _number((data.get("crlb_ratio") or {}).get(name))
        if ratio is None:
            std, bound = _number((data.get("std") or {}).get(name)), _bound(results, name)
            ratio = std / bound if std is not None and bound is not None else None
        ratios.append("-" if ratio is None else f"{ratio:.1f}")
    return " ".join(ratios) if any(r != "-" for r in ratios) else "-"


VALIDATION_HEADER = ["method", "RMS mm", "max", "end", "θ RMS °"]


def _errors(results: dict[str, Any]) -> dict[str, Any]:
    """The validation phase's errors per method, or (without one) the cross-validation's.

    A pooled estimate's are per session (validation keyed by session id, then method): labelled
    'method (session)'.
    """
    errors = results.get("validation")
    if isinstance(errors, dict) and errors and results.get("sessions"):
        return {
            f"{name} ({sid})": v
            for sid, per in errors.items()
            if isinstance(per, dict)
            for name, v in _ordered(per).items()
            if isinstance(v, dict) or v is None
        }
    if not isinstance(errors, dict) or not errors:
        errors = results.get("cross_validation") or {}
    return {name: v for name, v in errors.items() if isinstance(v, dict) or v is None}


def _ordered(errors: dict[str, Any]) -> dict[str, Any]:
    names = [m for m in VALIDATION_ORDER if m in errors]
    return {m: errors[m] for m in names + [m for m in errors if m not in names]}


def validation_rows(results: dict[str, Any]) -> Table:
    """Header and one row per method of the validation errors (mm, degrees); empty without validation.

    Without a validation phase the rows are the time-blocked cross-validation's
    (`validation_caption` says which).
    """
    errors = _errors(results)
    names = list(errors) if results.get("sessions") else list(_ordered(errors))
    rows = []
    for m in names:
        v = errors[m] or {}
        heading = _number(v.get("heading_rms"))
        rows.append(
            [
                m,
                mm(v.get("pos_rms"), 1),
                mm(v.get("pos_max"), 1),
                mm(v.get("pos_final"), 1),
                "-" if heading is None else f"{math.degrees(heading):.2f}",
            ]
        )
    return list(VALIDATION_HEADER), rows


def validation_caption(results: dict[str, Any]) -> str | None:
    """What the validation rows were measured on, or None when there are none."""
    if not _errors(results):
        return None
    if isinstance(results.get("validation"), dict) and results["validation"]:
        if results.get("sessions"):
            return "validation error on each session's validation phase, with the pooled estimate"
        return "validation error on the validation phase (never used for the fit)"
    cv = results.get("cross_validation") or {}
    kind = cv.get("kind", "cross-validation")
    return f"no validation phase: errors from {kind} over {cv.get('blocks')} blocks (optimistic)"


_MARKER_SOURCES = {
    "ml": "ml's fit",
    "paper": "paper's fit",
    "configured": "as the tracker was configured",
    "given": "given with --marker-pose",
}


def validation_marker_lines(results: dict[str, Any]) -> list[str]:
    """The marker pose the validation moved the camera poses to the axle by, and whose it is: one line
    (a pooled estimate: one a session), none for results written before it was recorded. The same
    parameters validate differently with another marker pose, so the text says which."""
    recorded = results.get("validation_marker")
    if not isinstance(recorded, dict):
        return []
    if "source" in recorded:
        return [f"validated with the marker pose {_validation_marker_text(recorded)}"]
    return [
        f"session {sid} validated with the marker pose {_validation_marker_text(m)}"
        for sid, m in recorded.items()
        if isinstance(m, dict)
    ]


def _validation_marker_text(marker: dict[str, Any]) -> str:
    source = str(marker.get("source"))
    if source.startswith("results.json (") and source.endswith(")"):
        whose = f"{_MARKER_SOURCES.get(source[14:-1], source[14:-1])} in results.json"
    else:
        whose = _MARKER_SOURCES.get(source, source)
    yaw = _number(marker.get("yaw"))
    text = f"forward {mm(marker.get('forward'), 1)} mm, left {mm(marker.get('left'), 1)} mm, " + (
        "a point: no yaw" if yaw is None else f"yaw {_fixed(math.degrees(yaw), 2)} deg"
    ) + f" ({whose}"
    note = marker.get("note")
    return text + (f": {note})" if isinstance(note, str) and note else ")")


def identifiability_line(results: dict[str, Any]) -> str:
    ident = results.get("identifiability") or {}
    cond = _number(ident.get("condition"))
    limit = _number(ident.get("limit"))
    text = "identifiable" if ident.get("ok", True) else "NOT identifiable"
    if cond is not None:
        text += f" (condition {cond:.1f}" + (f", limit {limit:.0f})" if limit is not None else ")")
    if ident.get("message"):
        text += f": {ident['message']}"
    return text


def title_line(results: dict[str, Any]) -> str:
    """One line (it fits 80 columns): the session and whether its data identify the parameters.

    The default method is the row marked '*'.
    """
    return f"session {results.get('session', '?')}: {identifiability_line(results)}"


def legend_lines(results: dict[str, Any]) -> list[str]:
    """What the parameter table's marks mean, said under it: '*' and why, '±', σ/CRLB, '—'."""
    lines = []
    best = default_method(results)
    if best is not None:
        reason = str(results.get("default_reason") or "").strip()
        if reason and not reason.startswith(f"{best}:"):
            reason = f"{best}: {reason}"
        lines.append(f"* the default, used for exports: {reason or best}")
    if results.get("methods"):
        paths = "these sessions' paths" if results.get("sessions") else "this session's path"
        text = (
            f"± one standard deviation σ; σ/CRLB: σ over the Cramér-Rao bound of {paths} "
            f"and {noise_words(results)} (1.0: the method uses all the information in the data)"
        )
        if any(_no_bound(results, n) for n in PARAM_NAMES):
            text += f"; {NO_BOUND}: no bound, the data cannot identify that parameter"
        lines.append(text)
    scale = scale_line(results)
    if scale:
        lines.append(scale)
    sides = averaged_sides(results)
    if sides:
        lines.append(
            f"eff. wheelbase: each side is the mean of its wheels ({sides[0]} left, {sides[1]} right), so "
            "the wheelbase is the effective one, what the robot's turning shows (wider than the track, "
            "the wheels slide sideways in a turn): the value odometry and diff_drive_controller need"
        )
    return lines


def scale_line(results: dict[str, Any]) -> str:
    """What of σ (and of the bound) is the camera calibration's metric scale, when it is in them
    (`noise.scale`, labtool/estimation/calibration_scale.py); said loudly where it dominates."""
    scale = (results.get("noise") or {}).get("scale") or {}
    std = _number(scale.get("relative_std"))
    if std is None or std <= 0:
        return ""
    text = f"σ includes the calibration's metric scale, ± {std * 100:.2g} % (from {scale.get('source')})"
    dominated = [str(n) for n in scale.get("dominates") or []]
    if dominated:
        text += (
            f": it is most of the interval of {', '.join(dominated)}; more driving will not shrink it, "
            "a better-measured board will"
        )
    return text


def pose_source_noun(results: dict[str, Any]) -> str:
    """What recorded the poses, as sentences name it ("camera", "scan matcher", ...): the results'
    `data.pose_source` (a pooled estimate's, each session's), the camera where it is not recorded
    (results written before it was, of sessions that all had a camera or motion capture)."""
    recorded = [d.get("pose_source") for d in _data_blocks(results)]
    kinds = [r.get("kind") for r in recorded if isinstance(r, dict)]
    nouns = dict.fromkeys(PoseSource(k).noun for k in kinds if isinstance(k, str) and k)
    return " and ".join(nouns) if nouns else PoseSource().noun


def noise_words(results: dict[str, Any]) -> str:
    """The noise the bound is of, with its levels: the pose source's (`pose_source_noun`: a scan
    matcher's noise is not a camera's), and the wheels' slip where ml's residuals showed it and ml
    fitted it (`noise` in results.json); a gyro's where the gyro is the reference."""
    noise = results.get("noise") or {}
    gyro = noise.get("gyro_sigma")
    each = gyro.values() if isinstance(gyro, dict) else [gyro]  # pooled: each session's gyro its own
    levels = [v for v in (_number(x) for x in each) if v is not None]
    if levels:  # no poses: the gyro's samples and the taped runs are the data
        deg = "-".join(dict.fromkeys(f"{math.degrees(v):.2g}" for v in (min(levels), max(levels))))
        return f"the gyro's noise ({deg}°/s a sample), encoder rounding and the taped runs"
    sxy, sth = _number(noise.get("sigma_xy")), _number(noise.get("sigma_theta"))
    poses = f"{pose_source_noun(results)} noise"
    if sxy is not None and sth is not None:
        poses += f" ({sxy * 1000:.2g} mm, {math.degrees(sth):.2g}°)"
    elif sxy is not None:  # positions only: no heading, no heading noise
        poses += f" ({sxy * 1000:.2g} mm)"
    slip = noise.get("slip_m_per_sqrt_m")
    if isinstance(slip, dict):  # pooled: each session its own
        values = [v for v in (_number(x) for x in slip.values()) if v is not None]
        slip = max(values) if values else None
        return f"{poses} and wheel slip (up to {slip * 1000:.2g} mm per root metre rolled, estimated)"
    slip = modelled_slip(noise)
    if slip is not None:
        return f"{poses} and wheel slip ({slip * 1000:.2g} mm per root metre rolled, estimated)"
    return poses


def note_lines(results: dict[str, Any]) -> list[str]:
    """What the tables need said beside them: the 4-parameter consistency, then each warning (once).

    A warning that repeats the default's reason, or a second one about serially correlated
    residuals (ml's own and the default's choice both say it), is not said again.
    """
    lines = []
    four = (results.get("methods") or {}).get("four_param") or {}
    consistency = _number(four.get("consistency"))
    if consistency is not None:
        text = f"4-parameter consistency c11 c22 + c12 c21 = {consistency:.3g}"
        relative, z = _number(four.get("consistency_relative")), _number(four.get("consistency_z"))
        if relative is not None:
            text += f" ({relative * 100:+.2f} %" + (f", {abs(z):.1f} sigma)" if z is not None else ")")
        lines.append(text + "; four_param shows its row 1")
    lines.extend(marker_lines(results))
    lines.extend(camera_lines(results))
    lines.extend(umbmark_lines(results))
    said = [str(results.get("default_reason") or "")]
    for warning in dict.fromkeys(str(w) for w in results.get("warnings") or []):
        if warning in said or (SERIAL in warning and any(SERIAL in s for s in said)):
            continue
        said.append(warning)
        lines.append(f"warning: {warning}")
    return lines


SERIAL = "serially correlated"


def marker_lines(results: dict[str, Any]) -> list[str]:
    """The marker's pose on the robot as the default method (else ml, else paper) estimated it; one
    line per session for a pooled estimate (each session's marker is its own)."""
    methods = results.get("methods") or {}
    for name in (results.get("default"), "ml", "paper"):
        marker = (methods.get(name) or {}).get("marker") if name else None
        if not isinstance(marker, dict):
            continue
        if "forward" in marker:
            estimated = bool(marker.get("estimated"))
            return [f"marker on the robot ({name}): {_marker_text(marker)}"] if estimated else []
        lines = [
            f"marker in session {sid} ({name}): {_marker_text(m)}"
            for sid, m in marker.items()
            if isinstance(m, dict) and m.get("estimated")
        ]
        if lines:
            return lines
    return []


FRAME_TIMES = {
    "device": "the camera's own clock (the driver's buffer times)",
    "host": "this computer's clock as each frame arrived",
    "file": "the video's frames.csv (or its frame rate)",
    "simulated": "the simulated camera's exposure times",
}


def camera_lines(results: dict[str, Any]) -> list[str]:
    """Whose clock stamped the frames, beside the latency ml measured against the encoders: a
    constant latency is what the time offset absorbs, so a host-stamped camera's shows here. The
    line is named by the pose source: a scan matcher's stamps lag as a camera's do."""
    camera = results.get("camera") or {}
    clock, offset = camera.get("frame_times"), _number(camera.get("time_offset"))
    if offset is None and not clock:
        return []
    parts = [f"frames stamped by {FRAME_TIMES.get(str(clock), str(clock))}"] if clock else []
    if offset is not None:
        std = _number(camera.get("time_offset_std"))
        lag = plus_minus(offset * 1000, None if std is None else std * 1000, 1)
        how = "fitted" if camera.get("time_offset_fitted") else "too small to fit"
        parts.append(f"its stamps lag the encoders by {lag} ms ({camera.get('method') or 'ml'}, {how})")
    return [f"{pose_source_noun(results)}: " + "; ".join(parts)]


def umbmark_lines(results: dict[str, Any]) -> list[str]:
    """Which UMBmark correction its row shows, beside Borenstein's first-order one.

    The two differ by tens of percent on E_b for small squares (docs/estimation.md), and a lab
    comparing with a paper that used the first-order formulas needs to see both.
    """
    umb = (results.get("methods") or {}).get("umbmark") or {}
    shown = (umb.get("diagnostics") or {}).get("correction")
    e_d, e_b = _number(umb.get("E_d")), _number(umb.get("E_b"))
    if not shown or e_d is None or e_b is None:
        return []
    text = f"umbmark shows the {shown} correction: E_d {e_d:.5f}, E_b {e_b:.5f}"
    first = umb.get("first_order") or {}
    fo_d, fo_b = _number(first.get("E_d")), _number(first.get("E_b"))
    if shown.startswith("exact") and fo_d is not None and fo_b is not None:
        text += f" (Borenstein's first order: E_d {fo_d:.5f}, E_b {fo_b:.5f})"
    return [text]


def _marker_text(marker: dict[str, Any]) -> str:
    std = marker.get("std") or {}
    forward = with_std(marker.get("forward"), std.get("forward"), 2)
    left = with_std(marker.get("left"), std.get("left"), 2)
    text = f"forward {forward} mm, left {left} mm"
    yaw, yaw_std = _number(marker.get("yaw")), _number(std.get("yaw"))
    if yaw is not None:
        yaw_deg = None if yaw_std is None else math.degrees(yaw_std)
        text += f", yaw {plus_minus(math.degrees(yaw), yaw_deg, 2)} deg"
    elif marker.get("estimated"):
        text += " (a point: the positions have no heading, so no yaw)"
    conf = marker.get("configured") or {}
    if any(_number(conf.get(k)) for k in ("forward", "left", "yaw")):
        text += f" (the tracker was told {mm(conf.get('forward'), 1)}, {mm(conf.get('left'), 1)} mm"
        text += f", {math.degrees(_number(conf.get('yaw')) or 0.0):.2f} deg)"
    return text


def text_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """Columns padded to their widest cell: the first left-aligned, numbers right-aligned."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = (c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True))
        return "  ".join([first, *rest]).rstrip()

    return [line(header), *(line(r) for r in rows)]


def render_text(results: dict[str, Any], *, truth: Params | None = None) -> str:
    """The tables as plain text, for a terminal, a log or a pipe: what the CLI prints on stdout."""
    lines = [title_line(results), *text_table(*parameter_rows(results, truth=truth))]
    lines += legend_lines(results)
    header, rows = validation_rows(results)
    if rows:
        lines += ["", str(validation_caption(results)), *validation_marker_lines(results)]
        lines += text_table(header, rows)
    notes = note_lines(results)
    if notes:
        lines += ["", *notes]
    return "\n".join(lines)
