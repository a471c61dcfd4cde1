"""The Results tables as rows of text, from the `labtool estimate --json` object (docs/cli.md).

Plain functions of the JSON, so the screen, its tests and any other front end
show the same numbers: lengths in millimetres at the edge (SI inside), a
method the session could not run shown as '-', never as a made-up zero.
"""

from __future__ import annotations

import math
from typing import Any

from labtool.kinematics.params import PARAM_NAMES, Params

DIGITS = {"r_right": 4, "r_left": 4, "wheelbase": 3}
METHOD_ORDER = ("paper", "four_param", "ml")
VALIDATION_ORDER = ("nominal", "paper", "four_param", "ml")


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def mm(value: Any, digits: int = 3) -> str:
    v = _number(value)
    return "-" if v is None else f"{v * 1000:.{digits}f}"


def with_std(value: Any, std: Any, digits: int) -> str:
    v, s = _number(value), _number(std)
    if v is None:
        return "-"
    return f"{v * 1000:.{digits}f}" + ("" if s is None else f" ± {s * 1000:.{digits}f}")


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


PARAMETER_HEADER = ["method", "r_right mm", "r_left mm", "wheelbase mm", "σ/CRLB"]


def parameter_rows(
    results: dict[str, Any], nominal: Params, truth: Params | None = None
) -> tuple[list[str], list[list[str]]]:
    """One row per method (as in the paper's Table 1): values ± std in mm and std / CRLB.

    Rows: nominal, paper, four_param, ml, then any other method the session
    supported, then the simulator's truth when known; the default method is
    marked with '*'.
    """
    methods = results.get("methods") or {}
    best = default_method(results)
    names = [m for m in METHOD_ORDER if m in methods]
    names += [m for m in methods if m not in names]
    rows = [["nominal", *(mm(getattr(nominal, n), DIGITS[n]) for n in PARAM_NAMES), ""]]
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
    if truth is not None:
        rows.append(["true (sim)", *(mm(getattr(truth, n), DIGITS[n]) for n in PARAM_NAMES), ""])
    return list(PARAMETER_HEADER), rows


def _crlb_ratios(results: dict[str, Any], method: str) -> str:
    data = (results.get("methods") or {}).get(method) or {}
    ratios = []
    for name in PARAM_NAMES:
        ratio = _number((data.get("crlb_ratio") or {}).get(name))
        if ratio is None:
            std = _number((data.get("std") or {}).get(name))
            bound = _number((results.get("crlb") or {}).get(name))
            ratio = std / bound if std is not None and bound else None
        ratios.append("-" if ratio is None else f"{ratio:.1f}")
    return " ".join(ratios) if any(r != "-" for r in ratios) else "-"


VALIDATION_HEADER = ["method", "RMS mm", "max", "end", "θ RMS °"]


def validation_rows(results: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and one row per method of the validation errors (mm, degrees); empty without validation."""
    validation = results.get("validation") or {}
    header = list(VALIDATION_HEADER)
    names = [m for m in VALIDATION_ORDER if m in validation]
    names += [m for m in validation if m not in names]
    rows = []
    for m in names:
        v = validation[m] or {}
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
    return header, rows


def identifiability_line(results: dict[str, Any]) -> str:
    ident = results.get("identifiability") or {}
    cond = _number(ident.get("condition"))
    text = "identifiable" if ident.get("ok", True) else "NOT identifiable"
    if cond is not None:
        text += f" (condition {cond:.1f})"
    if ident.get("message"):
        text += f": {ident['message']}"
    return text
