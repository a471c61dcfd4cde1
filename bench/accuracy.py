"""Monte Carlo accuracy of every estimator against the truth and the Cramér-Rao bound.

    .venv/bin/python bench/accuracy.py [--quick] [--runs N] [--workers K]

Sessions as the lab records them: 100 s of identification, camera at 20 Hz
with 2 mm / 1.5 degree pose noise, encoders every ~60 ms at 600 ticks/rev,
true parameters 1-3 % off nominal (random signs). Tables (markdown, for
docs/benchmarks.md):

1. noise-free data: the largest error of each method over the runs (target: < 0.02 %, all but four_param);
2. noisy data: bias +- standard error of the Monte Carlo mean, RMSE / CRLB, reported std / actual
   scatter, and 95 % interval coverage (targets: ml RMSE <= 1.5 CRLB, ml and paper |bias| <= 2 SE,
   coverage 90-98 %);
3. validation with the truth 2 % off nominal: max position error, nominal / calibrated (target >= 10x);
4. the noisy table again with wheel slip, to show how each method degrades;
5. the spoilt tracker: the noisy sessions spoilt by labtool.simulation.spoil (four camera gaps of 0.5-2 s,
   two of them cut by a glimpse of 3-15 frames, a flip run right after half of them; 1 % of the frames
   flipped in runs of 1-30, 0.5 % thrown 5-500 mm, an encoder glitch in a third of them) through the whole
   estimate_session (targets: every flip run and glitch found, ml RMSE <= 1.3 clean CRLB, paper
   |bias| <= 2 SE, no exit 0 with an estimate > 5 sigma off);
6. the default choice, clean and with slip: its validation error against the best method's, chosen
   with the validation phase and, hiding it, by cross-validation (target: within 10 % in >= 95 %);
7. the marker off the axle, unknown to labtool: 5-10 mm forward and sideways (random signs), 1-3 deg
   of yaw, the tracker told it is centred (targets: ml RMSE <= 1.3 x the CRLB of the model with the
   marker's pose, 95 % coverage 90-98 %, the marker's offsets back within 1 mm and 0.3 deg);
8. several sessions pooled: n equal sessions (other seeds and markers) shrink ml's std by sqrt(n)
   (target: within 15 %), and the pooled estimate's scatter and coverage;
9. 2796.8 ticks per revolution against 2797: the same counts give the radii scaled by 2796.8/2797
   and the same wheelbase (target: to 1e-6).

--quick runs 20 sessions per table instead of 100; --only classic runs tables 1-4, --only spoilt 5-6,
--only marker 7-9.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from labtool.estimation import estimate_session  # noqa: E402
from labtool.estimation.crlb import cramer_rao  # noqa: E402
from labtool.estimation.identifiability import motion_summary  # noqa: E402
from labtool.estimation.methods import endpoints, four_param, ml, paper, rls, velocity  # noqa: E402
from labtool.estimation.pooling import estimate_sessions  # noqa: E402
from labtool.estimation.preparation import prepare_tracks  # noqa: E402
from labtool.estimation.preparation.wheels import angles_from_counts, angles_from_speeds  # noqa: E402
from labtool.estimation.slip import MODEL as SLIP_MODEL  # noqa: E402
from labtool.estimation.slip.factors import Noise  # noqa: E402
from labtool.estimation.slip.fit import MIN_SLIP  # noqa: E402
from labtool.estimation.slip.fit import bound as slip_bound  # noqa: E402
from labtool.estimation.validation import validate  # noqa: E402
from labtool.kinematics.marker import MarkerMount  # noqa: E402
from labtool.kinematics.params import Params  # noqa: E402
from labtool.kinematics.profiles import load_profile  # noqa: E402
from labtool.planning.paths import make_path  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.core import LabConfig, Segment, simulate_segments  # noqa: E402
from labtool.simulation.segments import endpoint_session  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402
from labtool.simulation.spoil import spoil_session  # noqa: E402

NOMINAL = np.array([0.008, 0.008, 0.053])
NAMES = ("r_right", "r_left", "wheelbase")
SIGMA_XY = 0.002
SIGMA_TH = math.radians(1.5)
DENSE = ("ml", "paper", "rls", "default")


def truth_for(seed: int, lo: float = 0.01, hi: float = 0.03) -> Params:
    rng = np.random.default_rng(10_000 + seed)
    off = rng.choice([-1.0, 1.0], 3) * rng.uniform(lo, hi, 3)
    return Params.from_array(NOMINAL * (1 + off))


def _tracks(data, wheels=None):
    wheels = wheels or angles_from_counts(data.encoders, data.ticks_per_rev)
    return prepare_tracks(data, [data.phase("identification")], wheels)


def _one_way(ts) -> bool:
    """Did the path turn (almost) only one way? The bounded generic path sometimes circles one way."""
    X, _ = paper.heading_increments(ts.tracks)
    m = motion_summary(np.vstack(X), ts.nominal)
    return min(m["turn_left"], m["turn_right"]) < 0.1 * (m["turn_left"] + m["turn_right"])


def _record(out: dict[str, Any], name: str, est, truth: np.ndarray) -> None:
    out[name] = {"err": (est.params.as_array() / truth - 1).tolist(), "std": (est.std / truth).tolist()}


def dense_run(job: tuple[int, bool, float]) -> dict[str, Any]:
    """ml, paper, rls, four_param on a continuous session; the CRLB at the truth."""
    seed, noisy, slip = job
    true = truth_for(seed)
    sxy, sth = (SIGMA_XY, SIGMA_TH) if noisy else (0.0, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(
            duration=100, validation=0, seed=seed, true=true, sigma_xy=sxy, sigma_theta=sth, slip=slip
        )
        data = load(simulate_session(Path(tmp) / "s", cfg))
    ts = _tracks(data)
    truth = true.as_array()
    out: dict[str, Any] = {"one_way": _one_way(ts)}
    p = paper.estimate(ts)
    _record(out, "paper", p, truth)
    m = ml.estimate(ts, p)
    _record(out, "ml", m, truth)
    _record(out, "rls", rls.estimate(ts).estimate, truth)
    f = four_param.estimate(ts)
    out["four_param"] = {
        "err": (f.implied()[0].as_array() / truth - 1).tolist(),
        "z": f.consistency / f.consistency_std,
    }
    out["marker_fitted"] = bool(m.marker is not None and m.marker.estimated)
    out["slip_model"] = m.diagnostics.get("model") == SLIP_MODEL
    out["slip_estimated"] = m.diagnostics.get("slip_m_per_sqrt_m")
    if noisy:
        # The yardstick is the bound of the model ml fits: with the marker's pose where it fits it, and
        # with the wheels' slip where the session has it (at the true noise levels).
        marker = (0.0, 0.0, 0.0) if out["marker_fitted"] else None
        white = cramer_rao(ts.tracks, true, SIGMA_XY, SIGMA_TH, marker=marker).std / truth
        out["crlb_white"] = white.tolist()
        if slip > 0:
            noise = Noise(SIGMA_XY, SIGMA_TH, slip**2, MIN_SLIP)
            out["crlb"] = (np.sqrt(np.diag(slip_bound(ts.tracks, true, noise, marker))) / truth).tolist()
        else:
            out["crlb"] = white.tolist()
        out["crlb_no_marker"] = (cramer_rao(ts.tracks, true, SIGMA_XY, SIGMA_TH).std / truth).tolist()
    return out


def endpoint_run(job: tuple[int, bool]) -> dict[str, Any]:
    seed, noisy = job
    true = truth_for(seed)
    sxy, sth = (SIGMA_XY, SIGMA_TH) if noisy else (0.0, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = LabConfig(true=true, seed=seed, sigma_xy=sxy, sigma_theta=sth)
        data = load(endpoint_session(Path(tmp) / "e", cfg, motions=16))
    wheels = angles_from_counts(data.encoders, data.ticks_per_rev)
    est = endpoints.estimate(data, wheels, list(data.phases_named("trajectory")))
    out: dict[str, Any] = {}
    _record(out, "endpoints", est, true.as_array())
    return out


def velocity_run(job: tuple[int, bool]) -> dict[str, Any]:
    seed, noisy = job
    true = truth_for(seed)
    sxy, sth = (SIGMA_XY, SIGMA_TH) if noisy else (0.0, 0.0)
    sched = make_path("generic", 100, load_profile("khepera2"), seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = LabConfig(
            true=true, seed=seed, sigma_xy=sxy, sigma_theta=sth, wheel_speeds=True, zero_counts=True
        )
        data = load(
            simulate_segments(Path(tmp) / "v", [Segment("identification", sched.duration, sched)], cfg)
        )
    ts = _tracks(data, angles_from_speeds(data.encoders, data.ticks_per_rev))
    out: dict[str, Any] = {"one_way": _one_way(ts)}
    _record(out, "velocity", velocity.estimate(ts), true.as_array())
    return out


def validation_run(seed: int) -> dict[str, Any]:
    """Truth 2 % off nominal; 100 s identification, 60 s validation on another path."""
    rng = np.random.default_rng(20_000 + seed)
    signs = rng.choice([-1.0, 1.0], 3)
    true = Params.from_array(NOMINAL * (1 + 0.02 * signs))
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(duration=100, validation=60, seed=seed, true=true)
        data = load(simulate_session(Path(tmp) / "s", cfg))
    ts = _tracks(data)
    p = paper.estimate(ts)
    m = ml.estimate(ts, p)
    r = rls.estimate(ts).estimate
    res = validate(data, {"ml": m.params, "paper": p.params, "rls": r.params, "true": true})
    out: dict[str, Any] = {k: v.summary()["pos_max"] for k, v in res.items()}
    # All three off by the same factor: the nominal heading is right and only the scale is off.
    out["pure_scale"] = bool(np.all(signs == signs[0]))
    return out


# --------------------------------------------------------------------------- tables


def _pct(v: float) -> str:
    return f"{v * 100:.4f}"


def noise_free_table(rows: list[dict[str, Any]]) -> str:
    methods = [
        m for m in ("ml", "paper", "rls", "endpoints", "velocity", "four_param") if any(m in r for r in rows)
    ]
    lines = [
        "| method | runs | max error r_right % | r_left % | wheelbase % | 95th pct (worst param) % "
        "| max, paths turning both ways % | within 0.02 % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        sel = [r for r in rows if m in r]
        err = np.abs(np.array([r[m]["err"] for r in sel]))
        both = np.array([not r.get("one_way", False) for r in sel])
        worst = err.max(axis=0)
        p95 = np.percentile(err.max(axis=1), 95)
        worst_both = err[both].max() if both.any() else float("nan")
        if m == "four_param":
            ok = "n/a (4 parameters)"
        elif worst.max() < 2e-4:
            ok = "yes"
        else:
            ok = f"paths turning both ways: {'yes' if worst_both < 2e-4 else '**no**'}"
        lines.append(
            f"| {m} | {len(err)} | {_pct(worst[0])} | {_pct(worst[1])} | {_pct(worst[2])} | {_pct(p95)} "
            f"| {_pct(worst_both)} ({int(both.sum())} runs) | {ok} |"
        )
    return "\n".join(lines)


def noisy_table(rows: list[dict[str, Any]]) -> tuple[str, dict[str, Any]]:
    crlb = np.array([r["crlb"] for r in rows if "crlb" in r])
    crlb_rms = np.sqrt(np.mean(crlb**2, axis=0)) if crlb.size else None
    summary: dict[str, Any] = {}
    lines = [
        "| method | runs | bias ± SE r_right % | r_left % | wheelbase % | RMSE/CRLB (rR, rL, b) "
        "| reported std / scatter | 95 % coverage |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in ("ml", "paper", "rls", "endpoints", "velocity", "default"):
        sel = [r[m] for r in rows if m in r]
        if not sel:
            continue
        err = np.array([s["err"] for s in sel])
        std = np.array([s["std"] for s in sel])
        n = len(err)
        bias, se = err.mean(axis=0), err.std(axis=0, ddof=1) / math.sqrt(n)
        rmse = np.sqrt(np.mean(err**2, axis=0))
        ratio = rmse / crlb_rms if crlb_rms is not None and m in DENSE else None
        calib = std.mean(axis=0) / err.std(axis=0, ddof=1)
        cover = (np.abs(err) <= 1.96 * std).mean(axis=0)
        summary[m] = {
            "bias": bias.tolist(),
            "se": se.tolist(),
            "rmse": rmse.tolist(),
            "rmse_over_crlb": None if ratio is None else ratio.tolist(),
            "std_over_scatter": calib.tolist(),
            "coverage": cover.tolist(),
            "bias_in_se": (np.abs(bias) / se).tolist(),
        }
        cells = [f"{bias[k] * 100:+.4f} ± {se[k] * 100:.4f}" for k in range(3)]
        ratio_s = "-" if ratio is None else ", ".join(f"{v:.2f}" for v in ratio)
        lines.append(
            f"| {m} | {n} | {cells[0]} | {cells[1]} | {cells[2]} | {ratio_s} | "
            f"{', '.join(f'{v:.2f}' for v in calib)} | {', '.join(f'{v * 100:.0f} %' for v in cover)} |"
        )
    if crlb_rms is not None:
        lines.append(
            f"| CRLB (rms over runs) | | {_pct(crlb_rms[0])} | {_pct(crlb_rms[1])} | {_pct(crlb_rms[2])} "
            "| | | |"
        )
    four = [r["four_param"]["z"] for r in rows if "four_param" in r and "z" in r["four_param"]]
    if four:
        z = np.abs(np.array(four))
        lines.append("")
        lines.append(
            f"4-parameter consistency residual: |z| median {np.median(z):.2f}, "
            f"{(z > 3).mean() * 100:.0f} % of runs above 3 sigma"
        )
    return "\n".join(lines), summary


def validation_table(rows: list[dict[str, Any]]) -> tuple[str, dict[str, Any]]:
    lines = [
        "| odometry | median max error mm | worst max error mm | nominal / this: median | worst run "
        "| worst run, truth not a pure scale of nominal |",
        "|---|---|---|---|---|---|",
    ]
    nominal = np.array([r["nominal"] for r in rows])
    mixed = np.array([not r["pure_scale"] for r in rows])
    out: dict[str, Any] = {}
    for m in ("nominal", "ml", "paper", "rls", "true"):
        v = np.array([r[m] for r in rows])
        ratio = nominal / v
        out[m] = {
            "median": float(np.median(v)),
            "max": float(v.max()),
            "ratio_min": float(ratio.min()),
            "ratio_median": float(np.median(ratio)),
            "share_10x": float(np.mean(ratio >= 10)),
            "ratio_min_mixed": float(ratio[mixed].min()) if mixed.any() else float("nan"),
        }
        ratios = (
            "| | | |"
            if m == "nominal"
            else (
                f"| {np.median(ratio):.0f}x | {ratio.min():.1f}x "
                f"| {out[m]['ratio_min_mixed']:.1f}x ({int(mixed.sum())} runs) |"
            )
        )
        lines.append(f"| {m} | {np.median(v) * 1000:.1f} | {v.max() * 1000:.1f} {ratios}")
    return "\n".join(lines), out


def targets(noisy: dict[str, Any], clean_rows: list[dict[str, Any]], val: dict[str, Any]) -> list[str]:
    checks = []
    for m in ("ml", "paper", "rls", "endpoints", "velocity"):
        sel = [r for r in clean_rows if m in r]
        if not sel:
            continue
        err = np.abs(np.array([r[m]["err"] for r in sel]))
        both = np.array([not r.get("one_way", False) for r in sel])
        checks.append(
            f"noise-free {m} within 0.02 %: all runs {'PASS' if err.max() < 2e-4 else 'FAIL'}, "
            f"paths turning both ways {'PASS' if err[both].max() < 2e-4 else 'FAIL'}"
        )
    s = noisy["ml"]
    checks.append(f"ml RMSE <= 1.5 CRLB: {'PASS' if max(s['rmse_over_crlb']) <= 1.5 else 'FAIL'}")
    for m in ("ml", "paper"):
        checks.append(f"{m} |bias| <= 2 SE: {'PASS' if max(noisy[m]['bias_in_se']) <= 2 else 'FAIL'}")
        cov = noisy[m]["coverage"]
        checks.append(
            f"{m} 95 % coverage in 90-98 %: {'PASS' if all(0.9 <= c <= 0.98 for c in cov) else 'FAIL'}"
        )
    checks.append(
        f"validation: nominal/ml >= 10x: median {'PASS' if val['ml']['ratio_median'] >= 10 else 'FAIL'} "
        f"({val['ml']['ratio_median']:.0f}x); every run whose truth is not a pure scale of nominal "
        f"{'PASS' if val['ml']['ratio_min_mixed'] >= 10 else 'FAIL'} ({val['ml']['ratio_min_mixed']:.0f}x); "
        f">= 10x in {val['ml']['share_10x'] * 100:.0f} % of all runs"
    )
    return checks


# --------------------------------------------------------------------------- spoilt tracker, default choice

GLITCH_KINDS = ("value", "spike", "step")


def spoilt_run(seed: int) -> dict[str, Any]:
    """A noisy session spoilt as a real tracker and link spoil them, through the whole pipeline.

    Four camera gaps of 0.5-2 s, two of them cut by a glimpse of 3-15 frames, half of the gaps (and
    glimpses, whole) followed by a flip run; besides these, 1 % of the frames flipped in runs of 1-30,
    0.5 % thrown 5-500 mm (log-uniform), and in every third session one encoder glitch (a 9.2e18
    count, a one-reading jump or a lasting jump of 500-5000 ticks). The CRLB is the clean session's
    (before the gaps), at the truth.
    """
    true = truth_for(seed)
    truth = true.as_array()
    glitch = GLITCH_KINDS[(seed // 3) % 3] if seed % 3 == 0 else None
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(duration=100, validation=0, seed=seed, true=true)
        folder = simulate_session(Path(tmp) / "s", cfg)
        clean = _tracks(load(folder))
        crlb = (cramer_rao(clean.tracks, true, SIGMA_XY, SIGMA_TH).std / truth).tolist()
        spoilt = spoil_session(folder, 50_000 + seed, glitch=glitch)
        res = estimate_session(load(folder))
    out: dict[str, Any] = {"crlb": crlb, "ok": res.ok, "message": res.message, "default": res.default}
    out.update(_found(res, spoilt))
    for name in ("ml", "paper", "rls"):
        if name in res.estimates:
            _record(out, name, res.estimates[name], truth)
    if res.default in res.estimates:
        _record(out, "default", res.estimates[res.default], truth)
    return out


def _found(res, spoilt) -> dict[str, Any]:
    """What the screen found against what was spoilt: flipped frames that reached a fit uncorrected."""
    screened = res.screened
    used = screened.get("used", np.empty(0))
    corrected = screened.get("flips_corrected", np.empty(0))
    dropped = screened.get("flips_dropped", np.empty(0))
    flagged = np.concatenate([corrected, dropped])
    missed_runs = 0
    missed_frames = 0
    missed_after_gap = 0
    for run, after in zip(spoilt.flip_runs, spoilt.after_gap, strict=True):
        times = np.array(run)
        entered = np.isin(times, used) & ~np.isin(times, corrected)
        missed_frames += int(entered.sum())
        missed_runs += bool(entered.any())
        missed_after_gap += bool(entered.any()) and after
    glimpse_used = sum(bool(np.isin([a, b], used).all()) for a, b in spoilt.glimpses)
    flipped = spoilt.flipped_times
    thrown = np.array([d for _, d in spoilt.thrown])
    thrown_t = spoilt.thrown_times
    outliers = screened.get("outliers", np.empty(0))
    glitch_t = [g.t for g in screened.get("glitches", ())]
    return {
        "flip_runs": len(spoilt.flip_runs),
        "flipped": int(flipped.size),
        "missed_runs": missed_runs,
        "missed_frames": missed_frames,
        "after_gap": sum(spoilt.after_gap),
        "missed_after_gap": missed_after_gap,
        "gaps": len(spoilt.gaps),
        "glimpses": len(spoilt.glimpses),
        "glimpses_used": glimpse_used,
        "undecided": int(res.checks.get("undecided_headings_dropped", 0)),
        "false_flips": int(np.count_nonzero(~np.isin(flagged, flipped))),
        "corrected": int(corrected.size),
        "flips_dropped": int(dropped.size),
        "thrown": thrown.tolist(),
        "thrown_dropped": np.isin(thrown_t, np.concatenate([outliers, dropped])).tolist(),
        "clean_dropped": int(np.count_nonzero(~np.isin(outliers, thrown_t))),
        "glitches": [[g[2], any(abs(t - g[0]) < 1e-9 for t in glitch_t)] for g in spoilt.glitches],
        "false_glitches": max(0, len(glitch_t) - len(spoilt.glitches)),
    }


def default_run(job: tuple[int, float]) -> dict[str, Any]:
    """100 s identification + 60 s validation: the default chosen with and without the validation phase.

    Without it (as most sessions are recorded) the choice comes from the cross-validation of the
    identification data; either way the validation phase then says how good the choice was.
    """
    seed, slip = job
    true = truth_for(seed)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(duration=100, validation=60, seed=seed, true=true, slip=slip)
        data = load(simulate_session(Path(tmp) / "s", cfg))
    with_val = estimate_session(data, ["ml", "paper"])
    ident_only = replace(data, phases=(data.phase("identification"),))
    by_cv = estimate_session(ident_only, ["ml", "paper"])
    errors = {
        m: v.summary() for m, v in validate(data, {m: e.params for m, e in by_cv.estimates.items()}).items()
    }
    return {
        "rms": {m: errors[m]["pos_rms"] for m in ("ml", "paper")},
        "max": {m: errors[m]["pos_max"] for m in ("ml", "paper")},
        "by_cv": by_cv.default,
        "by_validation": with_val.default,
        "validation_rms": {m: with_val.validation[m].summary()["pos_rms"] for m in ("ml", "paper")},
    }


def spoilt_table(rows: list[dict[str, Any]]) -> tuple[str, dict[str, Any]]:
    ok = [r for r in rows if r["ok"]]
    crlb = np.array([r["crlb"] for r in rows])
    crlb_rms = np.sqrt(np.mean(crlb**2, axis=0))
    lines = [
        "| method | runs | bias ± SE r_right % | r_left % | wheelbase % | RMSE / clean CRLB (rR, rL, b) "
        "| reported std / scatter | 95 % coverage | max abs(error)/std |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    summary: dict[str, Any] = {}
    for m in ("ml", "paper", "rls", "default"):
        sel = [r[m] for r in ok if m in r]
        if not sel:
            continue
        err = np.array([s["err"] for s in sel])
        std = np.array([s["std"] for s in sel])
        n = len(err)
        bias, se = err.mean(axis=0), err.std(axis=0, ddof=1) / math.sqrt(n)
        rmse = np.sqrt(np.mean(err**2, axis=0))
        z = np.abs(err) / std
        summary[m] = {
            "bias_in_se": (np.abs(bias) / se).tolist(),
            "rmse_over_crlb": (rmse / crlb_rms).tolist(),
            "coverage": (z <= 1.96).mean(axis=0).tolist(),
            "max_z": float(z.max()),
        }
        cells = [f"{bias[k] * 100:+.4f} ± {se[k] * 100:.4f}" for k in range(3)]
        lines.append(
            f"| {m} | {n} | {cells[0]} | {cells[1]} | {cells[2]} | "
            f"{', '.join(f'{v:.2f}' for v in rmse / crlb_rms)} | "
            f"{', '.join(f'{v:.2f}' for v in std.mean(axis=0) / err.std(axis=0, ddof=1))} | "
            f"{', '.join(f'{v * 100:.0f} %' for v in (z <= 1.96).mean(axis=0))} | {z.max():.1f} |"
        )
    thrown = np.concatenate([np.array(r["thrown"]) for r in rows])
    dropped = np.concatenate([np.array(r["thrown_dropped"], dtype=bool) for r in rows])
    glitches = [g for r in rows for g in r["glitches"]]
    far = [
        r
        for r in ok
        if any(
            max(abs(e) / s for e, s in zip(r[m]["err"], r[m]["std"], strict=True)) > 5
            for m in ("ml", "paper", "rls", "default")
            if m in r
        )
    ]
    summary["five_sigma"] = len(far)
    summary["found"] = {
        "flip_runs": sum(r["flip_runs"] for r in rows),
        "missed_runs": sum(r["missed_runs"] for r in rows),
        "flipped": sum(r["flipped"] for r in rows),
        "missed_frames": sum(r["missed_frames"] for r in rows),
        "after_gap": sum(r["after_gap"] for r in rows),
        "missed_after_gap": sum(r["missed_after_gap"] for r in rows),
        "gaps": sum(r["gaps"] for r in rows),
        "glimpses": sum(r["glimpses"] for r in rows),
        "glimpses_used": sum(r["glimpses_used"] for r in rows),
        "undecided": sum(r["undecided"] for r in rows),
        "false_flips": sum(r["false_flips"] for r in rows),
        "glitches": len(glitches),
        "glitches_missed": sum(not g[1] for g in glitches),
        "false_glitches": sum(r["false_glitches"] for r in rows),
        "not_ok": [r["message"] for r in rows if not r["ok"]],
    }
    f = summary["found"]
    lines += [
        "",
        f"- flips: {f['flip_runs']} runs ({f['flipped']} frames) spoilt; {f['missed_runs']} runs "
        f"({f['missed_frames']} frames) reached a fit uncorrected; {sum(r['corrected'] for r in rows)} "
        f"corrected, {sum(r['flips_dropped'] for r in rows)} dropped (position wrong too), "
        f"{f['false_flips']} flagged that were not flipped",
        f"- camera gaps: {f['gaps']} of 0.5-2 s, {f['glimpses']} pairs of them with a glimpse of 3-15 frames "
        f"between ({f['glimpses_used']} of the glimpses reached a fit; {f['undecided']} frames dropped whose "
        "front and back nothing could tell); "
        f"{f['after_gap']} of the flip runs start right after a gap, {f['missed_after_gap']} of them missed",
        f"- thrown poses: {thrown.size} ({np.mean(thrown >= 0.01) * 100:.0f} % of them >= 10 mm); dropped "
        f"{dropped.sum()} ({dropped[thrown >= 0.01].mean() * 100:.0f} % of those >= 10 mm, "
        f"{dropped[thrown < 0.01].mean() * 100 if (thrown < 0.01).any() else 0:.0f} % of the 5-10 mm ones); "
        f"{sum(r['clean_dropped'] for r in rows)} clean poses dropped",
        f"- encoder glitches: {f['glitches']} spoilt ("
        + ", ".join(f"{k} {sum(g[0] == k for g in glitches)}" for k in GLITCH_KINDS)
        + f"), {f['glitches_missed']} missed, {f['false_glitches']} false",
        f"- sessions refused (exit 5): {len(f['not_ok'])}"
        + (f" ({'; '.join(sorted(set(f['not_ok'])))})" if f["not_ok"] else ""),
        f"- sessions with exit 0 and an estimate more than 5 sigma from the truth: {len(far)}",
    ]
    return "\n".join(lines), summary


def default_table(rows: list[dict[str, Any]], label: str) -> tuple[str, dict[str, Any]]:
    """How good the chosen default was on the validation phase, chosen without it (cv) and with it."""
    out: dict[str, Any] = {}
    lines = []
    for key, what in (
        ("by_cv", "cross-validation (validation phase hidden)"),
        ("by_validation", "validation"),
    ):
        within = []
        for r in rows:
            rms = r["rms"] if key == "by_cv" else r["validation_rms"]
            within.append(rms[r[key]] <= 1.1 * min(rms.values()))
        share = float(np.mean(within))
        chosen = {m: sum(r[key] == m for r in rows) for m in ("ml", "paper")}
        out[key] = {"within_10pct": share, "chosen": chosen}
        lines.append(
            f"| {label} | {what} | {len(rows)} | ml {chosen['ml']}, paper {chosen['paper']} | "
            f"{share * 100:.0f} % |"
        )
    return "\n".join(lines), out


def spoilt_targets(sp: dict[str, Any], defaults: dict[str, dict[str, Any]]) -> list[str]:
    f = sp["found"]
    checks = [
        f"every flip run found: {'PASS' if f['missed_runs'] == 0 else 'FAIL'} ({f['missed_runs']} of "
        f"{f['flip_runs']} missed)",
        f"every glitch found: {'PASS' if f['glitches_missed'] == 0 else 'FAIL'} ({f['glitches_missed']} of "
        f"{f['glitches']} missed)",
    ]
    if "ml" in sp:
        worst = max(sp["ml"]["rmse_over_crlb"])
        checks.append(
            f"spoilt: ml RMSE <= 1.3 clean CRLB: {'PASS' if worst <= 1.3 else 'FAIL'} ({worst:.2f})"
        )
    if "paper" in sp:
        worst = max(sp["paper"]["bias_in_se"])
        checks.append(f"spoilt: paper |bias| <= 2 SE: {'PASS' if worst <= 2 else 'FAIL'} ({worst:.1f} SE)")
    checks.append(
        f"spoilt: no exit 0 with an estimate > 5 sigma from the truth: "
        f"{'PASS' if sp['five_sigma'] == 0 else 'FAIL'} ({sp['five_sigma']} sessions)"
    )
    for label, d in defaults.items():
        for key in ("by_cv", "by_validation"):
            share = d[key]["within_10pct"]
            checks.append(
                f"default ({label}, chosen by {key[3:]}) within 10 % of the best validation error in >= 95 % "
                f"of sessions: {'PASS' if share >= 0.95 else 'FAIL'} ({share * 100:.0f} %)"
            )
    return checks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="20 runs per table instead of 100")
    ap.add_argument("--runs", type=int, help="runs per table")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--slip", type=float, default=0.001, help="wheel slip of the last table (m per sqrt(m))")
    ap.add_argument(
        "--only",
        choices=("all", "classic", "spoilt", "marker", "slip", "other-runs"),
        default="all",
        help="classic: tables 1-4; spoilt: the spoilt-tracker and default-choice tables; marker: the "
        "marker off the axle, pooling and real ticks; slip: ml with slip in its model, alone and pooled; "
        "other-runs: the default calibrated on one run, judged on three others (with --slip)",
    )
    args = ap.parse_args()
    n = args.runs or (20 if args.quick else 100)
    if args.only == "spoilt":
        return spoilt_main(n, args.workers, args.slip)
    if args.only == "marker":
        return marker_main(n, args.workers)
    if args.only == "slip":
        return slip_main(n, args.workers, args.slip)
    if args.only == "other-runs":
        return other_runs_main(n, args.workers, args.slip)
    started = time.perf_counter()
    with mp.Pool(args.workers) as pool:
        clean = pool.map(dense_run, [(s, False, 0.0) for s in range(n)])
        clean += pool.map(endpoint_run, [(s, False) for s in range(n)])
        clean += pool.map(velocity_run, [(s, False) for s in range(n)])
        noisy = pool.map(dense_run, [(s, True, 0.0) for s in range(n)])
        noisy += pool.map(endpoint_run, [(s, True) for s in range(n)])
        noisy += pool.map(velocity_run, [(s, True) for s in range(n)])
        val = pool.map(validation_run, range(n))
        slip = pool.map(dense_run, [(s, True, args.slip) for s in range(n)])
    noisy_md, noisy_sum = noisy_table(noisy)
    slip_md, slip_sum = noisy_table(slip)
    val_md, val_sum = validation_table(val)
    print(f"# Estimation accuracy, {n} runs per table ({time.perf_counter() - started:.0f} s)\n")
    print("## Noise-free data\n")
    print(noise_free_table(clean))
    print("\n## Noisy data (2 mm, 1.5 deg)\n")
    print(noisy_md)
    print("\n## Validation, truth 2 % off nominal (60 s validation path)\n")
    print(val_md)
    print(f"\n## Noisy data with wheel slip {args.slip} m/sqrt(m)\n")
    print(slip_md)
    print("\n## Targets\n")
    for line in targets(noisy_sum, clean, val_sum):
        print(f"- {line}")
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "accuracy.json").write_text(
        json.dumps({"runs": n, "noisy": noisy_sum, "slip": slip_sum, "validation": val_sum}, indent=1)
    )
    if args.only == "all":
        return spoilt_main(n, args.workers, args.slip) or marker_main(n, args.workers)
    return 0


def spoilt_main(n: int, workers: int, slip: float) -> int:
    """The spoilt-tracker table and the default-choice table (docs/benchmarks.md)."""
    started = time.perf_counter()
    with mp.Pool(workers) as pool:
        spoilt = pool.map(spoilt_run, range(n))
        clean_default = pool.map(default_run, [(s, 0.0) for s in range(n)])
        slip_default = pool.map(default_run, [(s, slip) for s in range(n)])
    sp_md, sp_sum = spoilt_table(spoilt)
    clean_md, clean_sum = default_table(clean_default, "clean")
    slip_md, slip_sum = default_table(slip_default, f"slip {slip}")
    print(
        f"# Spoilt tracker and default choice, {n} runs per table ({time.perf_counter() - started:.0f} s)\n"
    )
    print(
        "## Spoilt tracker (4 camera gaps of 0.5-2 s, 2 cut by a glimpse of 3-15 frames, a flip run after "
        "half of them; 1 % flipped in runs of 1-30, 0.5 % thrown 5-500 mm, a glitch in 1/3)\n"
    )
    print(sp_md)
    print("\n## Default choice: validation error of the default against the best of ml and paper\n")
    print("| sessions | chosen by | runs | chosen | within 10 % of the best |\n|---|---|---|---|---|")
    print(clean_md)
    print(slip_md)
    print("\n## Targets\n")
    for line in spoilt_targets(sp_sum, {"clean": clean_sum, f"slip {slip}": slip_sum}):
        print(f"- {line}")
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "accuracy_spoilt.json").write_text(
        json.dumps(
            {"runs": n, "spoilt": sp_sum, "default_clean": clean_sum, "default_slip": slip_sum}, indent=1
        )
    )
    return 0


def other_runs_run(job: tuple[int, float]) -> dict[str, Any]:
    """Calibrated on one 100 s run without a validation phase (the default by cross-validation), each
    method's parameters checked on three other runs of the same robot (60 s figure-8s)."""
    seed, slip = job
    true = truth_for(seed)
    with tempfile.TemporaryDirectory() as tmp:
        cal = load(
            simulate_session(
                Path(tmp) / "c", SimulationConfig(duration=100, validation=0, seed=seed, true=true, slip=slip)
            )
        )
        res = estimate_session(cal, ["ml", "paper", "rls"])
        models = {m: e.params for m, e in res.estimates.items()}
        errors: dict[str, list[float]] = {m: [] for m in models}
        for k in range(3):
            cfg = SimulationConfig(
                kind="figure8", duration=20, validation=60, seed=5000 + 10 * seed + k, true=true, slip=slip
            )
            held = validate(load(simulate_session(Path(tmp) / f"o{k}", cfg)), models)
            for m in models:
                errors[m].append(held[m].summary()["pos_rms"])
    cv = res.cross_validation or {}
    return {
        "default": res.default,
        "score": {m: float(np.sqrt(np.mean(np.square(e)))) for m, e in errors.items()},
        "cv": {m: cv[m]["pos_rms"] for m in models if m in cv},
    }


def other_runs_main(n: int, workers: int, slip: float) -> int:
    """Which choice of the default predicts other runs best (docs/estimation.md, "How the default is
    chosen"): the default, each method always, and the lowest cross-validation error alone."""
    started = time.perf_counter()
    with mp.Pool(workers) as pool:
        rows = pool.map(other_runs_run, [(s, slip) for s in range(n)])
    took = time.perf_counter() - started
    print(f"# The default on other runs, slip {slip} m/sqrt(m), {n} sessions ({took:.0f} s)\n")
    print("| choice | RMS error on the other runs / the best method's, mean | the best | within 10 % |")
    print("|---|---|---|---|")
    for rule in ("default", "ml", "paper", "rls", "lowest cross-validation error"):
        ratios = []
        for r in rows:
            if rule == "default":
                pick = r["default"]
            elif rule.startswith("lowest"):
                pick = min(r["cv"], key=r["cv"].get)
            else:
                pick = rule
            ratios.append(r["score"][pick] / min(r["score"].values()))
        a = np.array(ratios)
        best, near = (a <= 1.0 + 1e-9).mean() * 100, (a <= 1.1).mean() * 100
        print(f"| {rule} | {a.mean():.3f} | {best:.0f} % | {near:.0f} % |")
    return 0


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def slip_main(n: int, workers: int, slip: float) -> int:
    """The slip table: ml with the wheels' slip in its model against the bound of that model, alone and
    pooled (docs/benchmarks.md)."""
    started = time.perf_counter()
    sets = max(10, n // 4)
    with mp.Pool(workers) as pool:
        rows = pool.map(dense_run, [(s, True, slip) for s in range(n)])
        pooled = pool.map(pooled_slip_run, [(s, slip) for s in range(sets)])
    md, summary = noisy_table(rows)
    pool_md, pool_sum = pooled_table(pooled)
    est = np.array([r["slip_estimated"] or 0.0 for r in rows])
    used = sum(bool(r["slip_model"]) for r in rows)
    white = np.array([r["crlb_white"] for r in rows])
    bound = np.array([r["crlb"] for r in rows])
    widen = np.sqrt(np.mean(bound**2, axis=0)) / np.sqrt(np.mean(white**2, axis=0))
    print(f"# Wheel slip {slip} m/sqrt(m), {n} sessions of 100 s ({time.perf_counter() - started:.0f} s)\n")
    print("RMSE/CRLB against the bound of the model with slip at the true noise levels\n")
    print(md)
    print(
        f"\nml fitted the model with slip in {used} of {n} sessions; its slip estimate "
        f"{np.median(est) * 1000:.3f} mm/sqrt(m) median ({np.percentile(est, 10) * 1000:.3f}-"
        f"{np.percentile(est, 90) * 1000:.3f}, 10-90 %); the bound with slip is "
        f"{', '.join(f'{v:.2f}' for v in widen)} x the white-noise bound (rR, rL, b)"
    )
    print(f"\n## Pooled with slip ({sets} sets of four 100 s figure-8s)\n")
    print(pool_md)
    ml_s = summary["ml"]
    checks = [
        f"ml RMSE <= 1.15 x the bound with slip: {'PASS' if max(ml_s['rmse_over_crlb']) <= 1.15 else 'FAIL'} "
        f"({', '.join(f'{v:.2f}' for v in ml_s['rmse_over_crlb'])})",
        f"ml std / scatter in 0.8-1.2: {_verdict(all(0.8 <= v <= 1.2 for v in ml_s['std_over_scatter']))}"
        f" ({', '.join(f'{v:.2f}' for v in ml_s['std_over_scatter'])})",
        f"ml 95 % coverage in 90-98 %: {_verdict(all(0.9 <= v <= 0.98 for v in ml_s['coverage']))}"
        f" ({', '.join(f'{v * 100:.0f} %' for v in ml_s['coverage'])})",
    ]
    for k, v in pool_sum.items():
        ok = all(0.9 <= c <= 0.98 for c in v["coverage"])
        checks.append(
            f"pooled {k}: coverage in 90-98 %: {'PASS' if ok else 'FAIL'} "
            f"({', '.join(f'{c * 100:.0f} %' for c in v['coverage'])}); std shrink over sqrt({k}) "
            f"{', '.join(f'{x:.3f}' for x in v['shrink'])}"
        )
    print("\n## Targets\n")
    for line in checks:
        print(f"- {line}")
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "accuracy_slip.json").write_text(
        json.dumps({"runs": n, "slip": summary, "pooled": pool_sum}, indent=1)
    )
    return 0


# --------------------------------------------------------------------------- the marker, pooling, ticks


def marker_for(seed: int) -> MarkerMount:
    """5-10 mm forward and sideways, 1-3 degrees of yaw, random signs."""
    rng = np.random.default_rng(30_000 + seed)
    forward, left = rng.choice([-1.0, 1.0], 2) * rng.uniform(0.005, 0.010, 2)
    yaw = float(rng.choice([-1.0, 1.0]) * math.radians(rng.uniform(1.0, 3.0)))
    return MarkerMount(0.04, float(forward), float(left), yaw)


def marker_run(seed: int) -> dict[str, Any]:
    """ml and paper on a noisy session whose marker sits off the axle, the tracker told it is centred."""
    true = truth_for(seed)
    mount = marker_for(seed)
    truth = true.as_array()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(duration=100, validation=0, seed=seed, true=true, marker=mount)
        data = load(simulate_session(Path(tmp) / "s", cfg))
    ts = _tracks(data)
    out: dict[str, Any] = {"one_way": _one_way(ts)}
    p = paper.estimate(ts)
    m = ml.estimate(ts, p)
    _record(out, "paper", p, truth)
    _record(out, "ml", m, truth)
    _record(out, "paper_assuming", paper.estimate(ts, marker=False), truth)
    bound = cramer_rao(ts.tracks, true, SIGMA_XY, SIGMA_TH, marker=mount.offsets)
    out["crlb"] = (bound.std / truth).tolist()
    for name, est in (("ml", m), ("paper", p)):
        if est.marker is None or not est.marker.estimated:
            out[f"{name}_marker"] = None
            continue
        got = est.marker.mount
        std = est.marker.std
        out[f"{name}_marker"] = {
            "err": [got.forward - mount.forward, got.left - mount.left, got.yaw - mount.yaw],
            "std": None if std is None else std.tolist(),
        }
    return out


def marker_table(rows: list[dict[str, Any]]) -> tuple[str, dict[str, Any]]:
    crlb = np.array([r["crlb"] for r in rows])
    crlb_rms = np.sqrt(np.mean(crlb**2, axis=0))
    lines = [
        "| method | runs | bias ± SE r_right % | r_left % | wheelbase % | RMSE / CRLB with the marker "
        "| reported std / scatter | 95 % coverage |",
        "|---|---|---|---|---|---|---|---|",
    ]
    summary: dict[str, Any] = {}
    for m, label in (("ml", "ml"), ("paper", "paper"), ("paper_assuming", "paper, marker assumed centred")):
        err = np.array([r[m]["err"] for r in rows])
        std = np.array([r[m]["std"] for r in rows])
        n = len(err)
        bias, se = err.mean(axis=0), err.std(axis=0, ddof=1) / math.sqrt(n)
        rmse = np.sqrt(np.mean(err**2, axis=0))
        calib = std.mean(axis=0) / err.std(axis=0, ddof=1)
        cover = (np.abs(err) <= 1.96 * std).mean(axis=0)
        summary[m] = {
            "rmse_over_crlb": (rmse / crlb_rms).tolist(),
            "coverage": cover.tolist(),
            "bias_in_se": (np.abs(bias) / se).tolist(),
            "rmse": rmse.tolist(),
        }
        cells = [f"{bias[k] * 100:+.4f} ± {se[k] * 100:.4f}" for k in range(3)]
        lines.append(
            f"| {label} | {n} | {cells[0]} | {cells[1]} | {cells[2]} | "
            f"{', '.join(f'{v:.2f}' for v in rmse / crlb_rms)} | {', '.join(f'{v:.2f}' for v in calib)} | "
            f"{', '.join(f'{v * 100:.0f} %' for v in cover)} |"
        )
    lines.append(
        f"| CRLB with the marker (rms over runs) | | {_pct(crlb_rms[0])} | {_pct(crlb_rms[1])} "
        f"| {_pct(crlb_rms[2])} | | | |"
    )
    lines += [
        "",
        "| marker's pose | runs estimated | max error forward mm | left mm | yaw deg | RMSE forward mm | "
        "left mm | yaw deg | 95 % coverage |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m in ("ml", "paper"):
        got = [r[f"{m}_marker"] for r in rows if r[f"{m}_marker"] is not None]
        if not got:
            continue
        err = np.array([g["err"] for g in got])
        std = np.array([g["std"] for g in got])
        scale = np.array([1000.0, 1000.0, math.degrees(1.0)])
        worst = np.abs(err).max(axis=0) * scale
        rmse = np.sqrt(np.mean(err**2, axis=0)) * scale
        cover = (np.abs(err) <= 1.96 * std).mean(axis=0)
        summary[f"{m}_marker"] = {"max": worst.tolist(), "estimated": len(got), "coverage": cover.tolist()}
        lines.append(
            f"| {m} | {len(got)} of {len(rows)} | {worst[0]:.3f} | {worst[1]:.3f} | {worst[2]:.3f} | "
            f"{rmse[0]:.3f} | {rmse[1]:.3f} | {rmse[2]:.3f} | "
            f"{', '.join(f'{v * 100:.0f} %' for v in cover)} |"
        )
    return "\n".join(lines), summary


POOL_SIZES = (2, 4)


def pooled_run(seed: int) -> dict[str, Any]:
    """Four equal sessions of one robot -- the same 100 s figure-8, other noise, each its own marker --
    each alone, the first two pooled, all four pooled."""
    return _pooled(seed, 0.0)


def pooled_slip_run(job: tuple[int, float]) -> dict[str, Any]:
    """The same with the wheels slipping."""
    return _pooled(*job)


def _pooled(seed: int, slip: float) -> dict[str, Any]:
    true = truth_for(seed)
    truth = true.as_array()
    with tempfile.TemporaryDirectory() as tmp:
        datas = []
        for k in range(max(POOL_SIZES)):
            s = 1000 * (seed + 1) + k
            cfg = SimulationConfig(
                kind="figure8", duration=100, validation=0, seed=s, true=true, marker=marker_for(s), slip=slip
            )
            datas.append(load(simulate_session(Path(tmp) / f"s{k}", cfg)))
    out: dict[str, Any] = {"single": []}
    for d in datas:
        res = estimate_session(d, ["ml", "paper"], validation=False)
        est = res.estimates["ml"]
        out["single"].append(
            {"std": (est.std / truth).tolist(), "err": (est.params.as_array() / truth - 1).tolist()}
        )
    for n in POOL_SIZES:
        res = estimate_sessions(datas[:n], ["ml", "paper"])
        _record(out, f"pooled{n}", res.estimates["ml"], truth)
    return out


def pooled_table(rows: list[dict[str, Any]]) -> tuple[str, dict[str, Any]]:
    single = np.array([[s["std"] for s in r["single"]] for r in rows])  # runs x sessions x 3
    lines = [
        "| sessions pooled | sets | std of one session / pooled std, over sqrt(n) (rR, rL, b) "
        "| RMSE pooled % (rR, rL, b) | reported std / scatter | 95 % coverage |",
        "|---|---|---|---|---|---|",
    ]
    summary: dict[str, Any] = {}
    for n in (1, *POOL_SIZES):
        if n == 1:  # each session alone
            err = np.array([s["err"] for r in rows for s in r["single"]])
            std = np.array([s["std"] for r in rows for s in r["single"]])
        else:
            err = np.array([r[f"pooled{n}"]["err"] for r in rows])
            std = np.array([r[f"pooled{n}"]["std"] for r in rows])
        # The std a session alone reports, over the pooled one, against sqrt(n): 1 is the sqrt(n) law.
        shrink = (single[:, :n, :].mean(axis=1) / std).mean(axis=0) / math.sqrt(n) if n > 1 else None
        rmse = np.sqrt(np.mean(err**2, axis=0))
        calib = std.mean(axis=0) / err.std(axis=0, ddof=1)
        cover = (np.abs(err) <= 1.96 * std).mean(axis=0)
        if n > 1:
            summary[n] = {"shrink": shrink.tolist(), "coverage": cover.tolist()}  # type: ignore[union-attr]
        lines.append(
            f"| {n if n > 1 else '1 (each alone)'} | {len(err)} | "
            f"{', '.join(f'{v:.3f}' for v in shrink) if shrink is not None else '-'} | "
            f"{', '.join(f'{v * 100:.4f}' for v in rmse)} | {', '.join(f'{v:.2f}' for v in calib)} | "
            f"{', '.join(f'{v * 100:.0f} %' for v in cover)} |"
        )
    return "\n".join(lines), summary


def ticks_run(seed: int) -> dict[str, Any]:
    """One session read at 2797 and at 2796.8 ticks per revolution: the same counts."""
    import dataclasses
    import shutil

    from labtool.kinematics.profiles import profile_toml

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "geared.toml"
        profile = dataclasses.replace(load_profile("khepera2"), ticks_per_rev=2797, model="geared")
        path.write_text(profile_toml(profile))
        cfg = SimulationConfig(duration=100, validation=0, seed=seed, profile=str(path))
        folder = simulate_session(Path(tmp) / "a", cfg)
        other = Path(tmp) / "b"
        shutil.copytree(folder, other)
        manifest = json.loads((other / "session.json").read_text())
        manifest["robot"]["ticks_per_rev"] = 2796.8
        (other / "session.json").write_text(json.dumps(manifest))
        a = estimate_session(load(folder), ["ml", "paper"], validation=False)
        b = estimate_session(load(other), ["ml", "paper"], validation=False)
    scale = np.array([2796.8 / 2797, 2796.8 / 2797, 1.0])
    return {
        m: (b.estimates[m].params.as_array() / (a.estimates[m].params.as_array() * scale) - 1).tolist()
        for m in ("ml", "paper")
    }


def marker_main(n: int, workers: int) -> int:
    """Tables 7-9: the marker unknown to labtool, several sessions pooled, real ticks per revolution."""
    started = time.perf_counter()
    sets = max(10, n)
    with mp.Pool(workers) as pool:
        marker_rows = pool.map(marker_run, range(n))
        pooled_rows = pool.map(pooled_run, range(sets))
        ticks_rows = pool.map(ticks_run, range(10))
    mk_md, mk_sum = marker_table(marker_rows)
    pool_md, pool_sum = pooled_table(pooled_rows)
    dev = {m: float(np.abs(np.array([r[m] for r in ticks_rows])).max()) for m in ("ml", "paper")}
    print(f"# The marker, pooling and real ticks, {n} runs ({time.perf_counter() - started:.0f} s)\n")
    print("## The marker off the axle, unknown to labtool (5-10 mm forward and sideways, 1-3 deg)\n")
    print(mk_md)
    print(f"\n## Several sessions pooled ({sets} sets of four 100 s figure-8s, each its own marker)\n")
    print(pool_md)
    print("\n## 2796.8 ticks per revolution against 2797 (10 sessions, the same counts)\n")
    print(
        "largest deviation from radii x 2796.8/2797 and the same wheelbase: "
        + ", ".join(f"{m} {v:.1e}" for m, v in dev.items())
    )
    ml_s, ml_m = mk_sum["ml"], mk_sum["ml_marker"]
    checks = [
        f"ml RMSE <= 1.3 CRLB (with the marker): {'PASS' if max(ml_s['rmse_over_crlb']) <= 1.3 else 'FAIL'} "
        f"({', '.join(f'{v:.2f}' for v in ml_s['rmse_over_crlb'])})",
        "ml 95 % coverage in 90-98 %: "
        + ("PASS" if all(0.9 <= c <= 0.98 for c in ml_s["coverage"]) else "FAIL"),
        f"marker back within 1 mm and 0.3 deg (every run): "
        f"{'PASS' if max(ml_m['max'][:2]) <= 1.0 and ml_m['max'][2] <= 0.3 else 'FAIL'} "
        f"({ml_m['max'][0]:.2f}, {ml_m['max'][1]:.2f} mm, {ml_m['max'][2]:.2f} deg; "
        f"estimated in {ml_m['estimated']} of {n})",
    ]
    for k, v in pool_sum.items():
        ok = all(0.85 <= x <= 1.15 for x in v["shrink"])
        checks.append(
            f"pooling {k} sessions shrinks ml's std by sqrt({k}) within 15 %: {'PASS' if ok else 'FAIL'} "
            f"({', '.join(f'{x:.3f}' for x in v['shrink'])})"
        )
    checks.append(f"2796.8 ticks = 2797 scaled, to 1e-6: {'PASS' if max(dev.values()) <= 1e-6 else 'FAIL'}")
    print("\n## Targets\n")
    for line in checks:
        print(f"- {line}")
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "accuracy_marker.json").write_text(
        json.dumps({"runs": n, "marker": mk_sum, "pooled": pool_sum, "ticks": dev}, indent=1)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
