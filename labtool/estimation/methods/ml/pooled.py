"""Several sessions of one robot in one white-noise fit: shared parameters, each session its own start
poses, marker, time offset and noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.estimation.methods.ml.gauss_newton import (
    MAX_OFFSET,
    SIGMA_AFTER,
    SIGMA_TOLERANCE,
    STEP_TOLERANCE,
    _apply,
    _noise_levels,
)
from labtool.estimation.methods.ml.options import ROUNDING_WINDOW, MLOptions
from labtool.estimation.methods.ml.robust import _cost, _weights
from labtool.estimation.result import Estimate, MarkerEstimate, marker_cov
from labtool.estimation.stats import symmetric
from labtool.estimation.tracks import TrackSet, windows
from labtool.estimation.trajectory import (
    NO_MARKER,
    Normal,
    TrajectoryModel,
    normal_equations,
)
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params


@dataclass
class _Part:
    """One session of a pooled fit: its own model (start poses, marker, time offset), noise and fit."""

    name: str
    model: TrajectoryModel
    z: np.ndarray
    sigma: tuple[float, float]
    own: Estimate
    configured: MarkerMount


def _part(name: str, trackset: TrackSet, own: Estimate, params: Params) -> _Part:
    """The session's model as its own fit left it (time offset, marker), started at `params`."""
    offset = bool(own.extra.get("time_offset_fitted"))
    marker = own.marker is not None and own.marker.estimated
    model = TrajectoryModel(
        windows(trackset.tracks, ROUNDING_WINDOW),
        offset=offset,
        max_offset=MAX_OFFSET if offset else 0.0,
        marker=marker,
    )
    if not model.tracks:
        raise ValueError(f"session {name} has no track long enough for the joint fit")
    delta = float(own.extra.get("time_offset") or 0.0)
    m0 = own.marker.correction if (marker and own.marker is not None) else NO_MARKER
    z = model.pack(params, model.initial_poses(params, delta, m0), delta, m0)
    sigma = (float(own.extra["sigma_xy"]), float(own.extra["sigma_theta"] or 0.02))  # None: no heading
    return _Part(name, model, z, sigma, own, trackset.marker)


def _reduced(normals: list[Normal]) -> tuple[np.ndarray, np.ndarray]:
    """The sessions' normal equations summed over the shared parameters, each one's own profiled out."""
    S, rhs = np.zeros((3, 3)), np.zeros(3)
    for nm in normals:
        Sss, Ssn, Snn, rs, rn = nm.split(3)
        if Snn.size:
            A = Ssn @ np.linalg.inv(Snn)
            Sss, rs = Sss - A @ Ssn.T, rs - A @ rn
        S += Sss
        rhs += rs
    return S, rhs


def _pooled_step(
    normals: list[Normal], S: np.ndarray, rhs: np.ndarray, lam: float
) -> tuple[np.ndarray, list[tuple[np.ndarray, list[np.ndarray]]]]:
    """The shared step, then each session's own global and pose steps by back-substitution."""
    d = np.sqrt(np.clip(np.diag(S), 1e-300, None))
    dp = -np.linalg.solve(S / np.outer(d, d) + lam * np.eye(3), rhs / d) / d
    out = []
    for nm in normals:
        _, Ssn, Snn, _, rn = nm.split(3)
        dn = -np.linalg.solve(Snn, rn + Ssn.T @ dp) if Snn.size else np.empty(0)
        dg = np.concatenate([dp, dn])
        out.append((dg, nm.back(dg)))
    return dp, out


def _pooled_cost(parts: list[_Part], zs: list[np.ndarray], robust: bool) -> float:
    return sum(_cost(p.model.residuals(z, p.sigma), robust) for p, z in zip(parts, zs, strict=True))


def _pooled_fit(parts: list[_Part], robust: bool, max_iter: int) -> int:
    """Damped Gauss-Newton over all the sessions at once, each with its own noise levels (re-estimated
    near the optimum, as `_fit` does); the parts' z and sigma are updated in place. Returns the iterations.
    """
    cost = _pooled_cost(parts, [p.z for p in parts], robust)
    lam = 0.0
    for it in range(1, max_iter + 1):
        blocks = [p.model.blocks(p.z, p.sigma) for p in parts]
        weights = [_weights(b, robust) for b in blocks]
        while True:
            normals = [normal_equations(b, w, lam) for b, w in zip(blocks, weights, strict=True)]
            S, rhs = _reduced(normals)
            dp, steps = _pooled_step(normals, S, rhs, lam)
            z_new = [_apply(p.model, p.z, dg, dpose) for p, (dg, dpose) in zip(parts, steps, strict=True)]
            cost_new = _pooled_cost(parts, z_new, robust)
            if math.isfinite(cost_new) and cost_new <= cost * (1 + 1e-12) and np.all(z_new[0][:3] > 0):
                break
            lam = max(10.0 * lam, 1e-6)
            if lam > 1e8:
                return it
        lam = 0.0 if lam <= 1e-6 else lam / 10.0
        for p, z in zip(parts, z_new, strict=True):
            p.z = z
        moved = np.abs(dp) / np.maximum(np.sqrt(np.clip(np.diag(np.linalg.pinv(S)), 0.0, None)), 1e-300)
        change = math.inf
        if np.all(moved <= SIGMA_AFTER):
            change = 0.0
            for p in parts:
                new = _noise_levels(p.model, p.model.residuals(p.z, p.sigma), p.sigma)
                change = max(change, abs(new[0] / p.sigma[0] - 1), abs(new[1] / p.sigma[1] - 1))
                p.sigma = new
        cost = _pooled_cost(parts, [p.z for p in parts], robust)
        if np.all(moved <= STEP_TOLERANCE) and change < SIGMA_TOLERANCE:
            return it
    return max_iter


def estimate_pooled(
    sessions: list[tuple[str, TrackSet, Estimate]], options: MLOptions | None = None
) -> Estimate:
    """One robot's three parameters from several sessions, each with its own start poses, time base,
    camera, marker and noise: the joint maximum-likelihood fit, started from the inverse-covariance
    mean of the sessions' own fits (`sessions`: name, tracks, that session's ml estimate).

    Only the radii and wheelbase are shared; each session's marker pose and time offset are fitted
    as its own fit chose (a marker may be remounted, a camera moved). The covariance is a sandwich
    over the sessions -- (sum A)^-1 (sum A C A) (sum A)^-1 with A a session's profiled information
    and C its own honest covariance -- so a session whose own fit needed a jackknife (slip) keeps it;
    for white noise it is the inverse of the summed information. The CRLB is that of all the data.
    """
    options = options or MLOptions()
    if not sessions:
        raise ValueError("no session to pool")
    infos = [np.linalg.pinv(est.cov) for _, _, est in sessions]
    start = np.linalg.solve(
        sum(infos), sum(i @ est.params.as_array() for i, (_, _, est) in zip(infos, sessions, strict=True))
    )
    params0 = Params(*(float(v) for v in start))
    if not params0.is_physical():
        params0 = sessions[0][2].params
    parts = [_part(name, ts, est, params0) for name, ts, est in sessions]
    iterations = _pooled_fit(parts, options.robust, options.max_iter)
    blocks = [p.model.blocks(p.z, p.sigma) for p in parts]
    weights = [_weights(b, options.robust) for b in blocks]
    normals = [normal_equations(b, w) for b, w in zip(blocks, weights, strict=True)]
    bare = [normal_equations(b) for b in blocks]
    shares = [_reduced([nm])[0] for nm in normals]
    A_inv = np.linalg.pinv(sum(shares))
    omega = sum(a @ p.own.cov @ a for a, p in zip(shares, parts, strict=True))
    cov = symmetric(A_inv @ omega @ A_inv)
    crlb = symmetric(np.linalg.pinv(_reduced(bare)[0]))
    params, _, _ = parts[0].model.unpack(parts[0].z)
    markers: dict[str, MarkerEstimate] = {}
    for p, nm, nb in zip(parts, normals, bare, strict=True):
        markers[p.name] = _pooled_marker(p, nm, nb, cov, crlb)
    diagnostics = {
        "sessions": [p.name for p in parts],
        "iterations": iterations,
        "sigma_xy": {p.name: p.sigma[0] for p in parts},
        "sigma_theta": {p.name: p.sigma[1] if p.model.heading else None for p in parts},
        "tracks": sum(len(p.model.tracks) for p in parts),
        "n_poses": sum(sum(len(t) for t in p.model.tracks) for p in parts),
        "covariance": "sandwich of the sessions' own covariances",
        "crlb_cov": crlb.tolist(),
        "warnings": [],
    }
    extra = {"marker": {name: m.to_json() for name, m in markers.items()}}
    return Estimate("ml", params, cov, diagnostics, extra)


def _pooled_marker(
    p: _Part, weighted: Normal, bare: Normal, cov: np.ndarray, crlb: np.ndarray
) -> MarkerEstimate:
    """A session's marker pose in the pooled fit, its covariance with the shared parameters' carried."""
    if not p.model.marker:
        note = p.own.marker.note if p.own.marker is not None else ""
        return MarkerEstimate(p.configured, note=note)
    ms = slice(p.model.marker_slice.start - 3, p.model.marker_slice.stop - 3)
    out = []
    for nm, c in ((weighted, cov), (bare, crlb)):
        _, Ssn, Snn, _, _ = nm.split(3)
        n_inv = np.linalg.inv(Snn)
        B = n_inv @ Ssn.T
        out.append(marker_cov((n_inv + B @ c @ B.T)[ms, ms]))
    return MarkerEstimate(p.configured, p.model.marker_of(p.z), out[0], out[1], estimated=True)
