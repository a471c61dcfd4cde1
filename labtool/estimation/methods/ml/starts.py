"""Where ml starts: each start on a probe of the session, the lowest robust cost kept; whether to fit the
marker's pose, judged before the fit."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labtool.estimation.identifiability import MARKER_OFFSET_STD, MARKER_YAW_STD
from labtool.estimation.methods.ml.gauss_newton import _fit
from labtool.estimation.methods.ml.options import MLOptions
from labtool.estimation.methods.ml.robust import _cost, _weights
from labtool.estimation.result import Estimate
from labtool.estimation.tracks import Track
from labtool.estimation.trajectory import (
    NO_MARKER,
    TrackBlock,
    TrajectoryModel,
    normal_equations,
)
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params

PROBE_POSES = 2000  # camera samples the starts are compared on (_probe_windows)


PROBE_WINDOWS = 4  # stretches of a long session the starts are compared on ...


PROBE_SECONDS = 30.0  # ... each this long


DISTINCT = 3.0  # starts whose minima differ by more than this many standard deviations are reported


@dataclass
class _Start:
    name: str
    params: Params
    z: np.ndarray | None = None
    sigma: tuple[float, float] = (0.0, 0.0)
    cost: float = math.inf
    iterations: int = 0


def start_at(name: str, params: Params) -> Estimate:
    """A start that is only parameters (nominal, or another method's): what ml starts from where paper
    cannot run (positions without a heading, whose paper step 1 has nothing to regress)."""
    return Estimate(name, params, np.full((3, 3), np.nan), {})


def _decimated(tracks: list, stride: int) -> list:
    """Every `stride`-th camera sample, with the wheel angles at those samples as the only encoder grid.

    Dead-reckoning arcs between decimated samples are coarser than the encoder
    grid, which is good enough to tell which minimum a start falls into and
    makes the probe cost proportional to its samples, not to the encoder rows.
    """
    if stride <= 1:
        return tracks
    out = []
    for t in tracks:
        keep = np.zeros(len(t), dtype=bool)
        keep[::stride] = True
        keep[-1] = True
        c = t.cut(keep)
        out.append(Track(c.phase, c.t, c.phi_r, c.phi_l, c.t, c.x, c.y, c.theta, c.phi_r, c.phi_l))
    return out


def _probe_windows(tracks: list[Track]) -> list[Track]:
    """A long session's probe: PROBE_WINDOWS stretches of PROBE_SECONDS spread over it, each its own
    track on the whole encoder grid, their camera samples thinned to PROBE_POSES in all.

    Which minimum a start falls into shows on a few minutes of data; an hour dead-reckoned from
    nominal values 2 % off drifts by radians, and Gauss-Newton from there shrank the whole path
    to a tenth (a minimum of far higher cost that was reported as a rival), while arcs between
    every k-th sample bent the probe's own minima 15 % off the truth. Short sessions are their
    own probe (the same list).
    """
    n = sum(len(t) for t in tracks)
    if n <= PROBE_POSES:
        return tracks
    total = sum(t.duration for t in tracks)
    out: list[Track] = []
    start = 0.0  # the session's time, counted along its tracks
    centres = [(k + 0.5) * total / PROBE_WINDOWS for k in range(PROBE_WINDOWS)]
    for t in tracks:
        for c in centres:
            if start <= c < start + t.duration:
                mid = float(t.t[0]) + c - start
                window = t.between(mid - PROBE_SECONDS / 2, mid + PROBE_SECONDS / 2)
                if window is not None:
                    out.append(window)
        start += t.duration
    kept = sum(len(w) for w in out)
    if kept < PROBE_POSES / 4:  # too broken up to take windows from: every k-th sample
        stride = max(1, math.ceil(n / PROBE_POSES))
        return [t.cut(slice(None, None, stride)) for t in tracks if len(t) >= 3 * stride]
    stride = max(1, math.ceil(kept / PROBE_POSES))
    return [w.cut(slice(None, None, stride)) for w in out] if stride > 1 else out


def _best_start(
    probe: TrajectoryModel, starts: list[_Start], sigma: tuple[float, float], robust: bool, max_iter: int
) -> tuple[_Start, TrajectoryModel, list[str]]:
    """Each start fitted on the probe (`_probe_windows`); the lowest robust cost at a common noise level
    wins.

    Gauss-Newton from one start can end in a wrong minimum (a start spoilt by bad
    frames went to r_right = 2 mm from paper while nominal reached the truth), and
    nothing in one run shows it. Minima are compared on a small probe so that
    an hour of data costs no more than a hundred seconds; the fit then goes on from
    the winner's optimum on all the data. Returns the winner, the probe model and warnings.
    """
    for st in starts:
        try:
            z0 = probe.pack(st.params, probe.initial_poses(st.params), 0.0)
            st.z, st.sigma, st.iterations, _ = _fit(probe, z0, sigma, robust, max_iter)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            st.z = None
    done = [st for st in starts if st.z is not None and np.all(np.isfinite(st.z))]
    if not done:
        raise ValueError("no start of the joint fit converged")
    common = (min(st.sigma[0] for st in done), min(st.sigma[1] for st in done))
    for st in done:
        st.cost = _cost(probe.residuals(st.z, common), robust)
    best = min(done, key=lambda st: st.cost)
    assert best.z is not None
    blocks = probe.blocks(best.z, common)
    std = np.sqrt(
        np.clip(np.diag(np.linalg.pinv(normal_equations(blocks, _weights(blocks, robust)).S))[:3], 0, None)
    )
    warnings = []
    for st in done:
        assert st.z is not None
        gap = np.abs(st.z[:3] - best.z[:3]) / np.maximum(std, 1e-300)
        if st is not best and gap.max() > DISTINCT:
            warnings.append(
                f"ml started from {st.name} ends in another minimum ({_mm(st.z[:3])}, {gap.max():.0f} sigma "
                f"away, a higher cost) than from {best.name} ({_mm(best.z[:3])}); the lowest cost was kept: "
                "look for wild frames or a start far from the truth"
            )
    return best, probe, warnings


def _mm(v: np.ndarray) -> str:
    return ", ".join(f"{x * 1000:.3f}" for x in v) + " mm"


def _start(
    model: TrajectoryModel,
    tracks: list,
    start: Estimate,
    options: MLOptions,
    sigma: tuple[float, float],
    warnings: list[str],
    tried: list[dict[str, Any]],
) -> tuple[np.ndarray, tuple[float, float], int, list[TrackBlock] | None]:
    """The fit from the best of the starts (see `_best_start`); (z, sigma, iterations, blocks at z).

    `tried` gets each start's name, its probe cost and whether it won (`diagnostics.starts`), so that
    a reader can see the starts were compared. With the time offset fitted too the probe compares
    the starts without it (a few milliseconds do not move a minimum), and the polish fits it.
    """
    robust = options.robust
    starts = [_Start(start.method, start.params)]
    for name, params in options.starts:
        if params.is_physical() and all(np.any(params.as_array() != st.params.as_array()) for st in starts):
            starts.append(_Start(name, params))
    params = start.params
    # The marker from where paper's linear step 2 put it, when the fit starts from paper.
    m0 = NO_MARKER
    if model.marker and start.marker is not None and start.marker.estimated:
        m0 = start.marker.correction
    windows = _probe_windows(tracks)
    if len(starts) > 1 or windows is not tracks:  # several starts to compare, or a long session
        # Which minimum a start falls into does not hang on a marker a few millimetres off: the probe
        # fits the marker only when it is the whole model (its optimum is then the answer).
        probe = TrajectoryModel(windows, marker=model.marker and windows is tracks)
        try:
            best, probe, notes = _best_start(probe, starts, sigma, robust, options.max_iter)
        except ValueError:
            if len(starts) > 1:
                raise
            best, notes = None, []  # one start, whose probe did not converge: the whole fit tries it
        warnings.extend(notes)
        if len(starts) > 1:
            tried.extend(
                {
                    "start": st.name,
                    "cost": st.cost if math.isfinite(st.cost) else None,
                    "params": None if st.z is None else [float(v) for v in st.z[:3]],
                    "won": st is best,
                }
                for st in starts
            )
        if best is not None and best.z is not None:
            whole = not model.offset and len(probe.tracks) == len(model.tracks)
            if whole and sum(len(t) for t in probe.tracks) == sum(len(t) for t in model.tracks):
                return best.z, best.sigma, best.iterations, None  # the probe was the whole model
            # The probe's optimum, not the winning start, is where the whole fit goes on from (with
            # the probe's marker where it fitted one): in ROUNDING_WINDOW windows, Gauss-Newton from a
            # start far off (paper's wheelbase 30 % out on a 300 s session) ends in another minimum,
            # and a fit on the whole tracks in between, which recovered, cost the 120 Hz hour 2.3 s of
            # its 3.4 s. The probe keeps every encoder reading (`Track.cut`), so its optimum is
            # unbiased, only less precise: a few of the whole fit's steps away.
            params = Params(*(float(v) for v in best.z[:3]))
            m0 = probe.marker_of(best.z) if probe.marker else m0
    z = model.pack(params, model.initial_poses(params, 0.0, m0), 0.0, m0)
    return _fit(model, z, sigma, robust, options.max_iter)


def _marker_choice(
    tracks: list[Track],
    params: Params,
    sigma: tuple[float, float],
    options: MLOptions,
    configured: MarkerMount,
) -> tuple[bool, str]:
    """Fit the marker's pose? As asked, else where the data pin it down; and the sentence when not.

    The marker's information is that of a decimated model at the start, scaled to all the
    samples (information grows with them): a few milliseconds whatever the session's length.
    A path that does not turn leaves the offset to the start pose, and one curvature leaves
    the lateral offset to the radii.
    """
    if options.marker is not None:
        assumed = f"ml assumes the configured marker ({configured.describe()}), as asked"
        return options.marker, "" if options.marker else assumed
    n = sum(len(t) for t in tracks)
    probe = TrajectoryModel(_decimated(tracks, max(1, math.ceil(n / PROBE_POSES))), marker=True)
    if len(probe.tracks) < len(tracks):  # short windows: decimating them would drop them
        probe = TrajectoryModel(tracks, marker=True)
    if not probe.tracks:
        return False, ""
    try:
        z = probe.pack(params, probe.initial_poses(params))
        info = normal_equations(probe.each_block(z, sigma)).S
        cov = np.linalg.pinv(info) * sum(len(t) for t in probe.tracks) / n
    except (ValueError, np.linalg.LinAlgError):
        return False, ""
    std = np.sqrt(np.clip(np.diag(cov)[probe.marker_slice], 0.0, None))
    yaw_known = std.size < 3 or std[2] <= MARKER_YAW_STD  # a point (positions only) has no yaw to know
    if std[0] <= MARKER_OFFSET_STD and std[1] <= MARKER_OFFSET_STD and yaw_known:
        return True, ""
    offset = max(std[0], std[1])
    return False, (
        "the path does not turn enough to tell the marker's offset from the axle from the wheel radii "
        f"(it would be known to ± {offset * 1000:.1f} mm): ml assumes the configured marker "
        f"({configured.describe()}); turns both ways, as on the generic or figure8 path, identify it"
    )
