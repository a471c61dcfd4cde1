"""The HTML report of a session: one self-contained file with the figures the paper shows.

A colleague opens `report.html` in a browser, without labtool: the figures are
PNG images embedded in the page. They are the trajectory (the poses, nominal
odometry, calibrated odometry), the estimates converging over time (the
paper's Fig. 4), the validation error over time per method (the paper's
Fig. 10), and the parameter table with intervals. matplotlib draws them (Agg,
no display needed).

The odometry starts where the validation starts it (`validation.aligned_odometry`: aligned on the
first seconds of poses), so that a figure and the validation table beside it show one comparison,
and a pose source of positions only, whose first pose has no heading, still gets its odometry
drawn. The words are the session's: its pose source's noun (`tables.pose_source_noun`), and the
marker pose the validation used (`tables.validation_marker_lines`), as the CLI prints them.
"""

from __future__ import annotations

import base64
import html
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labtool import __version__
from labtool.estimation import SessionResults
from labtool.estimation.sync import interpolate_counts
from labtool.estimation.tracks import Track
from labtool.estimation.trajectory import make_grid
from labtool.estimation.validation import ALIGN_SECONDS, aligned_odometry
from labtool.export.tables import pose_source_noun, validation_marker_lines, wheelbase_label
from labtool.kinematics.odometry import wheel_angles
from labtool.kinematics.params import PARAM_NAMES, Params
from labtool.session.data import Phase, SessionData


@dataclass(frozen=True)
class Trajectories:
    """One phase's poses and its odometry with each parameter set, started as the validation starts it."""

    phase: Phase
    t: np.ndarray
    camera: np.ndarray  # (N, 3): x, y, theta of the pose source (theta NaN for positions only)
    odometry: dict[str, np.ndarray]  # name -> (N, 3)


def phase_trajectories(data: SessionData, phase: Phase, params: dict[str, Params]) -> Trajectories | None:
    """The poses of a phase and the odometry of each parameter set at the same times, from the start
    pose the poses of the phase's first ALIGN_SECONDS give (`validation.aligned_odometry`)."""
    part = data.select(phase)
    t, x, y, theta = part.poses.ok()
    enc = part.encoders
    if t.size < 2 or len(enc) < 2:
        return None
    counts, valid = interpolate_counts(enc.t, np.column_stack([enc.left, enc.right]), t)
    t, x, y, theta, counts = t[valid], x[valid], y[valid], theta[valid], counts[valid]
    if t.size < 2:
        return None
    tpr = data.ticks_per_rev
    phi = wheel_angles(counts, tpr)
    enc_t = np.asarray(enc.t, dtype=float)
    track = Track(
        phase.name, enc_t, wheel_angles(enc.right, tpr), wheel_angles(enc.left, tpr),
        t, x, y, theta, phi[:, 1], phi[:, 0],
    )  # fmt: skip
    grid = make_grid(track.enc_t, track.enc_r, track.enc_l, track.t)
    odometry = {name: np.column_stack(aligned_odometry(track, p, grid=grid)) for name, p in params.items()}
    return Trajectories(phase, t, np.column_stack([x, y, theta]), odometry)


def trajectory_caption(results: dict[str, Any]) -> str:
    """The trajectory figure's caption: what recorded the poses, and where the odometry starts."""
    return (
        f"Trajectory: {pose_source_noun(results)} against odometry, started as the validation starts it "
        f"(aligned on the first {ALIGN_SECONDS:g} s of each phase)"
    )


def parameter_sets(results: SessionResults, obj: dict[str, Any], truth: Params | None) -> dict[str, Params]:
    out = {"nominal": results.nominal}
    for name, est in results.estimates.items():
        out[name] = est.params
    if truth is not None:
        out["truth (simulation)"] = truth
    return out


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figures(data: SessionData, results: SessionResults, obj: dict[str, Any]) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    figures: list[tuple[str, str]] = []
    default = obj.get("default")
    shown = {"nominal": results.nominal}
    if default and default in results.estimates:
        shown[f"calibrated ({default})"] = results.estimates[default].params
    phases = [p for p in data.phases if p.name in ("identification", "validation", "trajectory")] or list(
        data.phases
    )
    trajs = [tr for p in phases if (tr := phase_trajectories(data, p, shown)) is not None]
    noun = pose_source_noun(obj)
    if trajs:
        fig, axes = plt.subplots(1, len(trajs), figsize=(5.2 * len(trajs), 4.8), squeeze=False)
        for ax, tr in zip(axes[0], trajs, strict=True):
            ax.plot(tr.camera[:, 0], tr.camera[:, 1], "k.", ms=1.5, label=noun)
            for (name, xy), style in zip(tr.odometry.items(), ("r--", "b-"), strict=False):
                ax.plot(xy[:, 0], xy[:, 1], style, lw=1.2, label=f"odometry, {name}")
            ax.set_title(f"{tr.phase.name}: {tr.phase.kind or 'path'}")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=8, loc="best")
        figures.append((trajectory_caption(obj), _png(fig)))
        plt.close(fig)

    if results.rls is not None and results.rls.series.t.size > 1:
        s = results.rls.series
        final = results.best()
        truth = data.truth
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for k, (ax, name) in enumerate(zip(axes, PARAM_NAMES, strict=True)):
            v, sd = s.values[:, k] * 1000, s.std[:, k] * 1000
            ax.plot(s.t, v, "b-", lw=1, label="recursive estimate")
            ax.fill_between(s.t, v - 2 * sd, v + 2 * sd, color="b", alpha=0.15, label="±2 std")
            ax.axhline(getattr(results.nominal, name) * 1000, color="r", ls="--", lw=1, label="nominal")
            if final is not None:
                ax.axhline(getattr(final.params, name) * 1000, color="k", lw=1, label=f"final ({default})")
            if truth is not None:
                ax.axhline(getattr(truth, name) * 1000, color="g", ls=":", lw=1.5, label="truth (simulation)")
            ax.set_ylabel(f"{name} (mm)")
            finite = v[np.isfinite(v)]
            if finite.size:
                lo, hi = (
                    np.percentile(finite[finite.size // 10 :], [1, 99])
                    if finite.size > 20
                    else (
                        finite.min(),
                        finite.max(),
                    )
                )
                pad = max(hi - lo, 1e-3) * 0.5
                ax.set_ylim(lo - pad, hi + pad)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7, ncol=3, loc="upper right")
        axes[-1].set_xlabel("session time (s)")
        figures.append(("Estimates converging during the identification (the paper's Fig. 4)", _png(fig)))
        plt.close(fig)

    if results.validation:
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for name, v in results.validation.items():
            style = "r--" if name == "nominal" else "-"
            axes[0].plot(v.t, v.pos_err * 1000, style, lw=1, label=name)
            axes[1].plot(v.t, np.degrees(np.abs(v.heading_err)), style, lw=1, label=name)
        axes[0].set_ylabel("position error (mm)")
        axes[1].set_ylabel("heading error (deg)")
        axes[1].set_xlabel("session time (s)")
        axes[0].set_yscale("log")
        for ax in axes:
            ax.grid(alpha=0.3, which="both")
        axes[0].legend(fontsize=8)
        figures.append(
            ("Validation error over time on the validation phase (the paper's Fig. 10)", _png(fig))
        )
        plt.close(fig)
    return figures


def _mm(v: Any, digits: int = 4) -> str:
    return "–" if v is None else f"{float(v) * 1000:.{digits}f}"


def _label(obj: dict[str, Any], name: str) -> str:
    """The column's name: a skid-steer's averaged sides have an effective wheelbase (export.tables)."""
    return wheelbase_label(obj) if name == "wheelbase" else name


def _parameter_table(obj: dict[str, Any]) -> str:
    rows = []
    nominal = obj["nominal"]
    errors = obj.get("validation") or obj.get("cross_validation") or {}
    head = (
        "<tr><th>method</th>"
        + "".join(f"<th>{_label(obj, n)} (mm)</th><th>95 % interval (mm)</th>" for n in PARAM_NAMES)
        + "<th>std / CRLB</th><th>validation RMS / max (mm)</th></tr>"
    )

    def err(name: str) -> str:
        e = errors.get(name) if isinstance(errors, dict) else None
        if not isinstance(e, dict) or e.get("pos_rms") is None:
            return "–"
        return f"{e['pos_rms'] * 1000:.1f} / {e['pos_max'] * 1000:.1f}"

    rows.append(
        "<tr><td>nominal</td>"
        + "".join(f"<td>{_mm(nominal[n])}</td><td></td>" for n in PARAM_NAMES)
        + f"<td></td><td>{err('nominal')}</td></tr>"
    )
    for name, m in obj["methods"].items():
        if "r_right" not in m:
            continue
        ci = m.get("ci95") or {}
        std = m.get("std") or {}
        ratio = m.get("crlb_ratio") or {}
        cells = "".join(
            f"<td>{_mm(m[n])} ± {_mm(std.get(n))}</td>"
            f"<td>{_mm((ci.get(n) or [None])[0])} … {_mm((ci.get(n) or [None, None])[1])}</td>"
            for n in PARAM_NAMES
        )
        ratios = " ".join("–" if ratio.get(n) is None else f"{ratio[n]:.1f}" for n in PARAM_NAMES)
        rows.append(f"<tr><td>{html.escape(name)}</td>{cells}<td>{ratios}</td><td>{err(name)}</td></tr>")
    crlb = obj.get("crlb")
    if crlb:
        rows.append(
            "<tr><td>Cramér–Rao bound</td>"
            + "".join(f"<td>± {_mm(crlb.get(n))}</td><td></td>" for n in PARAM_NAMES)
            + "<td></td><td></td></tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
table { border-collapse: collapse; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
td:first-child, th:first-child { text-align: left; }
figure { margin: 1.5em 0; } figcaption { font-weight: bold; margin-bottom: 0.4em; }
.warn { color: #a40; }
"""


def render_report(data: SessionData, results: SessionResults) -> str:
    obj = results.to_json()
    figures = _figures(data, results, obj)
    m = data.manifest
    phases = "".join(
        f"<li>{html.escape(p.name)}: {html.escape(p.kind or '?')}, {p.t0:.1f} s to {p.t1:.1f} s"
        f"{' (' + html.escape(str(p.info.get('drive'))) + ')' if p.info.get('drive') else ''}</li>"
        for p in data.phases
    )
    four = obj["methods"].get("four_param")
    four_line = (
        f"<p>4-parameter model: consistency c11·c22 + c12·c21 = {four['consistency']:.3g} "
        f"({four.get('consistency_relative', 0) * 100:+.2f} %)</p>"
        if four
        else ""
    )
    ident = obj.get("identifiability") or {}
    warnings = "".join(f"<li class='warn'>{html.escape(w)}</li>" for w in obj.get("warnings", []))
    truth = data.truth
    truth_line = (
        "<p>Simulated session; truth: "
        + ", ".join(f"{k} {v * 1000:.4f} mm" for k, v in truth.as_dict().items())
        + "</p>"
        if truth
        else ""
    )
    body = [
        f"<h1>Odometry calibration — session {html.escape(data.id)}</h1>",
        f"<p>Status <b>{html.escape(data.status)}</b>"
        + (f" ({html.escape(str(m.get('reason')))})" if m.get("reason") else "")
        + f"; created {html.escape(str(m.get('created', '?')))}"
        + f"; robot {html.escape(str(m['robot'].get('model', '?')))}, {data.ticks_per_rev} ticks/rev"
        + f"; default method <b>{html.escape(str(obj.get('default')))}</b>.</p>",
        f"<ul>{phases}</ul>",
        truth_line,
        "<h2>Parameters</h2>",
        _parameter_table(obj),
        "".join(f"<p>{html.escape(line)}</p>" for line in validation_marker_lines(obj)),
        four_line,
        f"<p>Identifiability: step-1 condition number {ident.get('condition') or '–'}"
        + (f" — {html.escape(ident.get('message') or '')}" if ident.get("message") else "")
        + "</p>",
    ]
    if warnings:
        body.append(f"<h2>Warnings</h2><ul>{warnings}</ul>")
    for caption, png in figures:
        body.append(
            f"<figure><figcaption>{html.escape(caption)}</figcaption>"
            f"<img alt='{html.escape(caption)}' src='data:image/png;base64,{png}'></figure>"
        )
    body.append(f"<p><small>labtool {__version__}</small></p>")
    return (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>labtool report {html.escape(data.id)}</title><style>{STYLE}</style></head><body>"
        + "\n".join(body)
        + "</body></html>\n"
    )


def write_report(data: SessionData, results: SessionResults, path: Path) -> Path:
    path.write_text(render_report(data, results), encoding="utf-8")
    return path
