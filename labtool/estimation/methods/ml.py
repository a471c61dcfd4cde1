"""Maximum likelihood: the camera poses against the dead-reckoned trajectory, all parameters at once.

Joint nonlinear least squares over (r_right, r_left, wheelbase), the initial
pose of every track (nuisance) and, optionally, a camera-encoder time offset,
weighted by noise levels estimated from the residuals, started from `paper`.
For white pose noise and exact encoders this is the maximum-likelihood
estimate, and it reaches the Cramér-Rao bound (the notes measure 1.1-1.6 x).

Robustness: a Huber loss at 3 sigma keeps the odd outlier (a reflection, a
slipping wheel) from pulling the fit; heading residuals are wrapped, so no
unwrapping decision enters the fit. When the residuals are serially
correlated (wheel slip, a time offset, camera calibration error), the
white-noise covariance is optimistic, so it is replaced by a batch-means
sandwich and a warning says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.estimation.result import Estimate
from labtool.estimation.stats import symmetric
from labtool.estimation.tracks import TrackSet, windows
from labtool.estimation.trajectory import Normal, TrackBlock, TrajectoryModel, normal_equations

HUBER_SCALE = 3.0
MAX_OFFSET = 0.2  # s; a larger camera-encoder offset is a synchronisation failure, not something to fit
CORRELATED = 0.3  # lag-1 autocorrelation of position residuals above which white-noise errors are not trusted


@dataclass
class MLOptions:
    time_offset: bool | None = None  # None: fit it and keep it only if significant
    robust: bool = True  # Huber loss at 3 sigma
    window: float | None = None  # s; cut tracks into windows with their own initial pose (None: whole tracks)
    max_iter: int = 40  # Gauss-Newton steps per pass
    covariance: bool = True  # False: the point estimate only (cross-validation folds)
    one_step: bool = False  # a single Gauss-Newton step from the start, unchecked (start already near)


def _robust_sigma(r: np.ndarray) -> float:
    """RMS of the residuals within 4 robust standard deviations of zero."""
    if r.size == 0:
        return math.nan
    mad = 1.4826 * float(np.median(np.abs(r)))
    inl = np.abs(r) <= 4.0 * mad if mad > 0 else np.ones(r.size, dtype=bool)
    return float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else mad


def _noise(raw: list[np.ndarray]) -> tuple[float, float]:
    allr = np.vstack(raw)
    return _robust_sigma(allr[:, :2].ravel()), _robust_sigma(allr[:, 2])


def _lag1(raw: list[np.ndarray], col: slice) -> float:
    num = den = 0.0
    for r in raw:
        v = r[:, col]
        num += float(np.sum(v[:-1] * v[1:]))
        den += float(np.sum(v * v))
    return num / den if den > 0 else 0.0


def _huber(r: np.ndarray) -> tuple[float, np.ndarray]:
    """Huber cost (quadratic within HUBER_SCALE) and the IRLS weights psi(r)/r."""
    a = np.abs(r)
    big = a > HUBER_SCALE
    cost = float(np.sum(np.where(big, HUBER_SCALE * (2.0 * a - HUBER_SCALE), a * a)))
    w = np.ones_like(r)
    w[big] = HUBER_SCALE / a[big]
    return cost, w


def _cost(r: np.ndarray, robust: bool) -> float:
    return _huber(r)[0] if robust else float(r @ r)


def _weights(blocks: list[TrackBlock], robust: bool) -> list[np.ndarray]:
    return [_huber(b.r)[1] if robust else np.ones_like(b.r) for b in blocks]


def _apply(model: TrajectoryModel, z: np.ndarray, dg: np.ndarray, dp: list[np.ndarray]) -> np.ndarray:
    out = z + np.concatenate([dg, *dp])
    if model.offset:
        out[3] = float(np.clip(out[3], -MAX_OFFSET, MAX_OFFSET))
    return out


def _rescale(
    r: np.ndarray, heading: np.ndarray, old: tuple[float, float], new: tuple[float, float]
) -> np.ndarray:
    return np.where(heading, r * (old[1] / new[1]), r * (old[0] / new[0]))


def _fit(
    model: TrajectoryModel,
    z: np.ndarray,
    sigma: tuple[float, float],
    robust: bool,
    max_iter: int = 40,
    update_sigma: bool = True,
) -> tuple[np.ndarray, tuple[float, float], int]:
    """Damped Gauss-Newton, reweighted for the Huber loss, with the noise levels re-estimated as it goes.

    A good start (paper) makes this converge in a handful of steps; each costs
    one Jacobian and a Schur-reduced solve, which is what lets an hour of data
    fit in a fraction of a second. After each accepted step the noise levels
    are re-estimated from the residuals (the weights only set the balance of
    positions and headings). Iteration stops when no global parameter moves
    by more than 1 % of its standard deviation and the noise levels by less
    than 1 %.
    """
    heading = model.heading_mask
    r = model.residuals(z, sigma)
    cost = _cost(r, robust)
    lam = 0.0
    for it in range(1, max_iter + 1):
        blocks = model.blocks(z, sigma)
        weights = _weights(blocks, robust)
        while True:
            normal = normal_equations(blocks, weights, lam)
            dg, dp = normal.step(lam)
            z_new = _apply(model, z, dg, dp)
            r_new = model.residuals(z_new, sigma)
            cost_new = _cost(r_new, robust)
            if np.isfinite(cost_new) and cost_new <= cost * (1 + 1e-12) and np.all(z_new[:3] > 0):
                break
            lam = max(10.0 * lam, 1e-6)
            if lam > 1e8:
                return z, sigma, it
        lam = 0.0 if lam <= 1e-6 else lam / 10.0
        z, r, cost = z_new, r_new, cost_new
        change = 0.0
        if update_sigma:
            new = (
                max(sigma[0] * _robust_sigma(r[~heading]), 1e-7),
                max(sigma[1] * _robust_sigma(r[heading]), 1e-6),
            )
            change = max(abs(new[0] / sigma[0] - 1), abs(new[1] / sigma[1] - 1))
            r = _rescale(r, heading, sigma, new)
            cost = _cost(r, robust)
            sigma = new
        std = np.sqrt(np.clip(np.diag(np.linalg.pinv(normal.S)), 0.0, None))
        if np.all(np.abs(dg) <= 1e-2 * std) and change < 0.01:
            return z, sigma, it
    return z, sigma, max_iter


def _batch_means_covariance(
    blocks: list[TrackBlock], weights: list[np.ndarray], normal: Normal, cov: np.ndarray, block_s: float = 5.0
) -> np.ndarray:
    """Sandwich covariance with scores summed over blocks of `block_s` seconds (serially correlated noise).

    Each sample's score on the global parameters is profiled against its
    track's pose parameters, so the nuisance poses do not absorb it twice.
    """
    ng = cov.shape[0]
    omega = np.zeros((ng, ng))
    for b, w, Hgp, Hinv in zip(blocks, weights, normal.Hgp, normal.Hpp_inv, strict=True):
        n = b.t.size
        wr = w * b.r
        sg = b.Jg * wr[:, None]
        sp = b.Jp * wr[:, None]
        per_sample_g = sg[:n] + sg[n : 2 * n] + sg[2 * n :]
        per_sample_p = sp[:n] + sp[n : 2 * n] + sp[2 * n :]
        profiled = per_sample_g - per_sample_p @ (Hgp @ Hinv).T
        block = np.floor((b.t - b.t[0]) / block_s).astype(int)
        sums = np.zeros((int(block.max()) + 1, ng))
        np.add.at(sums, block, profiled)
        omega += sums.T @ sums
    return cov @ omega @ cov


def _offset_test(
    tracks: list, z: np.ndarray, sigma: tuple[float, float], robust: bool
) -> tuple[float, float]:
    """One Gauss-Newton step in the time offset from the fit without it: (offset, its std)."""
    probe = TrajectoryModel(tracks, offset=True)
    zo = np.insert(z, 3, 0.0)
    blocks = probe.blocks(zo, sigma)
    normal = normal_equations(blocks, _weights(blocks, robust))
    dg, _ = normal.step()
    cov = np.linalg.pinv(normal.S)
    return float(dg[3]), float(math.sqrt(max(cov[3, 3], 0.0)))


def estimate(trackset: TrackSet, start: Estimate, options: MLOptions | None = None) -> Estimate:
    options = options or MLOptions()
    robust = options.robust
    warnings: list[str] = []
    sigma = (
        max(float(start.diagnostics.get("sigma_xy") or 0.002), 1e-6),
        max(float(start.diagnostics.get("sigma_theta") or 0.02), 1e-5),
    )
    tracks = windows(trackset.tracks, options.window)
    model = TrajectoryModel(tracks, offset=bool(options.time_offset))
    if options.time_offset:
        model = TrajectoryModel(tracks, offset=True, max_offset=MAX_OFFSET)
    if not model.tracks:
        raise ValueError("no track is long enough for the joint fit")
    z = model.pack(start.params, model.initial_poses(start.params), 0.0)
    if options.one_step:
        # One Newton step from a consistent start is as good as the optimum to first order.
        blocks = model.blocks(z, sigma)
        dg, dp = normal_equations(blocks, _weights(blocks, robust)).step()
        params, _, _ = model.unpack(_apply(model, z, dg, dp))
        return Estimate("ml", params, np.full((3, 3), np.nan), {"iterations": 1})
    z, sigma, iterations = _fit(model, z, sigma, robust, options.max_iter)
    if not options.covariance:
        params, _, _ = model.unpack(z)
        return Estimate("ml", params, np.full((3, 3), np.nan), {"iterations": iterations})
    offset_info: dict[str, float | bool | None] = {
        "fitted": bool(options.time_offset),
        "value": 0.0,
        "std": None,
    }
    if options.time_offset is None:
        # Is there a camera-encoder time offset? One Gauss-Newton step in it tells, for one Jacobian.
        delta, delta_std = _offset_test(model.tracks, z, sigma, robust)
        offset_info.update(value=delta, std=delta_std)
        if abs(delta) > 3.0 * delta_std and abs(delta) > 0.002:
            model = TrajectoryModel(tracks, offset=True, max_offset=MAX_OFFSET)
            params, _, _poses = TrajectoryModel(tracks).unpack(z)
            z = model.pack(params, model.initial_poses(params, delta), delta)
            z, sigma, it = _fit(model, z, sigma, robust, options.max_iter)
            iterations += it
            offset_info["fitted"] = True
    blocks = model.blocks(z, sigma)
    weights = _weights(blocks, robust)
    normal = normal_equations(blocks, weights)
    cov_g = symmetric(np.linalg.pinv(normal.S))
    if model.offset:
        offset_info.update(value=float(z[3]), std=float(math.sqrt(max(cov_g[3, 3], 0.0))))
        if offset_info["fitted"]:
            warnings.append(
                f"the camera timestamps lag the encoders by {z[3] * 1000:.0f} ms "
                f"(± {math.sqrt(max(cov_g[3, 3], 0.0)) * 1000:.1f} ms); ml corrects for it, but check the "
                "clock synchronisation"
            )
    # The Cramér-Rao bound at this estimate and noise: the same blocks without the Huber weights.
    crlb = np.linalg.pinv(normal_equations(blocks).S)[:3, :3]
    raw = model.raw_residuals(z)
    rho_xy = 0.5 * (_lag1(raw, slice(0, 1)) + _lag1(raw, slice(1, 2)))
    rho_th = _lag1(raw, slice(2, 3))
    cov = cov_g[:3, :3]
    serial = max(rho_xy, rho_th) > CORRELATED
    if serial:
        sandwich = _batch_means_covariance(blocks, weights, normal, cov_g)
        d = np.sqrt(np.maximum(np.diag(sandwich)[:3] / np.diag(cov_g)[:3], 1.0))
        cov = cov * np.outer(d, d)
        warnings.append(
            f"the ml residuals are serially correlated (lag-1 {max(rho_xy, rho_th):.2f}; wheel slip, "
            "a time offset or camera calibration error): its uncertainty is widened from 5 s batch means"
        )
    params, _, _ = model.unpack(z)
    outliers = float(np.mean(np.concatenate(weights) < 1.0))
    if outliers > 0.05:
        warnings.append(
            f"{outliers * 100:.0f} % of the camera samples are more than 3 sigma from the fitted trajectory; "
            "look for reflections, a lost marker or wheel slip"
        )
    allraw = np.vstack(raw)
    diagnostics = {
        "sigma_xy": sigma[0],
        "sigma_theta": sigma[1],
        "iterations": iterations,
        "tracks": len(model.tracks),
        "n_poses": sum(len(t) for t in model.tracks),
        "outlier_fraction": outliers,
        "lag1_xy": rho_xy,
        "lag1_theta": rho_th,
        "serially_correlated": serial,
        "residual_rms_xy": float(np.sqrt(np.mean(allraw[:, :2] ** 2))),
        "residual_rms_theta": float(np.sqrt(np.mean(allraw[:, 2] ** 2))),
        "robust_loss": "huber" if robust else "none",
        "crlb_cov": symmetric(crlb).tolist(),
        "warnings": warnings,
    }
    extra = {
        "sigma_xy": sigma[0],
        "sigma_theta": sigma[1],
        "time_offset": float(z[3]) if model.offset else 0.0,
        "time_offset_fitted": bool(offset_info["fitted"]),
        "time_offset_probe": offset_info["value"],
        "time_offset_std": offset_info["std"],
    }
    return Estimate("ml", params, symmetric(cov), diagnostics, extra)
