"""What the encoders' rounding does to a trajectory fit: the covariance it adds to the parameters.

Every encoder reading is the wheel angle rounded to a tick (600 a revolution on
the Khepera II: 1/12 mm of travel), an error uniform over one tick, variance
tick²/12, independent from reading to reading while the wheel turns. A
reading's error changes the heading of the two arcs on either side of it, so
the dead-reckoned positions after it all move by the same small vector (the
two chords turned by half the heading error, about α·ds·q ~ 2 µm): the
model's position error is a random walk in the readings, like a wheel slip
(docs/estimation.md, "Encoder rounding on long sessions"). A white-noise covariance of the
camera poses does not see it. Its effect on the parameters grows as √T
while the white-noise standard deviation shrinks as 1/√T: on `labtool
simulate`'s hour it is 7 times the white-noise std (0.0146 % of the radii
against 0.0021 %), on 600 s about as large (0.0054 % against 0.0058 %).

`encoder_covariance` is that covariance for a fit, to first order: the
parameter change of the weighted least-squares fit, profiled against each
track's start pose, for each reading's error, summed over the readings. It
is linear in the samples (reverse cumulative sums), as the fit itself is.

Two more errors of the readings enter the same way (`labtool.session.wheel_noise`):
- a side averaged from n wheels whose counts were summed and scaled to k =
  lcm(n_left, n_right) wheels carries n roundings of a wheel's count times k/n,
  k²/(12 n) stored counts² (k/12 for k wheels a side), not 1/12;
- wheel angles integrated from speeds carry a random walk: step j's error e_j
  (variance q dt_j over the dt_j from reading j-1 to j, q the import's
  `walk_variance_rad2_per_s`) is in every reading k >= j after it, so the
  parameters move by sum_j e_j S_j with S_j = sum_(k>=j) u_k, u_k the influence
  of reading k's error, and the walk adds q sum_j dt_j S_j S_j^T. A rate, not a
  variance per reading: the readings' steps need not be the speeds' own.
  Steps from the track's first reading on: what accumulated before it moves every
  angle of the track alike, and only the angles' differences enter the model.
  Each window of a long track (`ml.ROUNDING_WINDOW`) has its own start pose, so
  the walk is cut there as the rounding is.
"""

from __future__ import annotations

import numpy as np

from labtool.estimation.trajectory import (
    Normal,
    TrackBlock,
    TrajectoryModel,
    dead_reckon_grid,
    make_grid,
    normal_equations,
    sinc_half,
    sinc_half_derivative,
)
from labtool.session.wheel_noise import WheelNoise

SAMPLED = 6  # tracks whose readings are summed; more are represented by these (see encoder_covariance)


def encoder_covariance(
    model: TrajectoryModel,
    z: np.ndarray,
    sigma: tuple[float, float],
    tick: float,
    *,
    noise: WheelNoise | None = None,
    blocks: list[TrackBlock] | None = None,
    weights: list[np.ndarray] | None = None,
    normal: Normal | None = None,
) -> np.ndarray:
    """Covariance of the global parameters (radii, wheelbase, [offset], [marker]) from the encoders'
    rounding, for the fit at `z` with noise levels `sigma` (the blocks and weights of the fit if
    the caller has them, and their normal equations). `tick` is one count in radians of wheel
    angle (`TrackSet.tick`; 0: no rounding); `noise` says what the counts carry
    (`TrackSet.wheel_noise`: their rounding in counts², an integration's walk; one rounding of a
    count each and no walk when not given)."""
    noise = noise or WheelNoise()
    blocks = blocks if blocks is not None else model.blocks(z, sigma)
    normal = normal if normal is not None else normal_equations(blocks, weights)
    params, delta, poses = model.unpack(z)
    a = {"r": params.alpha_right, "l": params.alpha_left}
    rho = {"r": params.r_right, "l": params.r_left}
    ng = blocks[0].n_global
    rounding = {"r": noise.rounding.right * tick * tick, "l": noise.rounding.left * tick * tick}
    walk = {"r": noise.walk_rate.right, "l": noise.walk_rate.left}
    omega = np.zeros((ng, ng))
    # Tracks fitted in windows (`ml.ROUNDING_WINDOW`) are alike and independent given their start
    # poses: beyond SAMPLED of them, the sum over evenly spaced ones scaled by the samples stands for
    # all (an hour's 30 windows: 0.3 s of the one-second budget otherwise).
    # (sorted(set()) rather than np.unique, which imports numpy.ma: 8 ms of every estimate)
    chosen = sorted({round(float(v)) for v in np.linspace(0, len(blocks) - 1, min(len(blocks), SAMPLED))})
    scale = sum(len(t) for t in model.tracks) / sum(len(model.tracks[i]) for i in chosen)
    for i in chosen:
        track, b = model.tracks[i], blocks[i]
        n = len(track)
        w = np.ones(b.J.shape[0]) if weights is None else weights[i]
        # The residuals' influence on the global parameters, profiled against the track's start pose.
        M = (b.Jg - b.Jp @ (normal.Hgp[i] @ normal.Hpp_inv[i]).T) * w[:, None]
        mx, my = M[:n] / sigma[0], M[n : 2 * n] / sigma[0]
        mt = M[2 * n :] / sigma[1] if b.rows == 3 else np.zeros((n, ng))  # positions only: no heading
        cam_t = np.clip(track.t - delta, track.enc_t[0], track.enc_t[-1])
        grid = make_grid(track.enc_t, track.enc_r, track.enc_l, cam_t)
        _, _, theta = dead_reckon_grid(grid, params, poses[i])
        nodes = grid.phi_r.size
        d_r, d_l = np.diff(grid.phi_r), np.diff(grid.phi_l)
        ds = 0.5 * (params.r_right * d_r + params.r_left * d_l)
        dth = params.alpha_right * d_r + params.alpha_left * d_l
        h = 0.5 * dth
        sinc = sinc_half(h)
        head = theta[:-1] + h
        e = np.exp(1j * head)
        chord = ds * sinc * e
        # Sums of the influence over the camera samples at or after each node, and strictly after.
        at_node = np.zeros((nodes, ng), dtype=complex)
        at_node[grid.cam] = mx + 1j * my  # one camera sample per camera node
        after_or_at = np.cumsum(at_node[::-1], axis=0)[::-1]
        after = np.vstack([after_or_at[1:], np.zeros((1, ng), dtype=complex)])
        heading_at = np.zeros((nodes, ng))
        heading_at[grid.cam] = mt
        # The readings behind each node: an encoder node is one reading, a camera node interpolates two.
        is_enc = np.ones(nodes, dtype=bool)
        is_enc[grid.cam] = False
        enc_nodes = np.flatnonzero(is_enc)  # np.setdiff1d's, without its sort (nor numpy.ma)
        n_enc = track.enc_t.size
        idx = np.searchsorted(track.enc_t, cam_t, side="right")
        hi = np.clip(idx, 1, track.enc_t.size - 1)
        frac = np.clip((cam_t - track.enc_t[hi - 1]) / (track.enc_t[hi] - track.enc_t[hi - 1]), 0.0, 1.0)
        for wheel in ("r", "l"):
            aw, rw = a[wheel], rho[wheel]
            # A unit change of node k's angle: arc k-1 gains (rw/2, aw) in (ds, dtheta), arc k loses
            # them and starts aw further round. The positions at and after node k move by A_k, those
            # after node k + 1 by B_k too; the heading moves at node k only.
            A = np.zeros(nodes, dtype=complex)
            B = np.zeros(nodes, dtype=complex)
            A[1:] = 0.5 * rw * sinc * e + aw * (0.5 * ds * sinc_half_derivative(h) * e + 0.5j * chord)
            B[:-1] = -0.5 * rw * sinc * e - aw * 0.5 * ds * sinc_half_derivative(h) * e + 0.5j * aw * chord
            u = (
                (np.conj(A)[:, None] * after_or_at).real
                + (np.conj(B)[:, None] * after).real
                + aw * heading_at
            )
            u[0] = 0.0  # the first reading moves the whole track rigidly: its start pose absorbs it
            per_reading = u[enc_nodes]
            on_cam = u[grid.cam]
            for k in range(ng):
                per_reading[:, k] += np.bincount(hi - 1, (1.0 - frac) * on_cam[:, k], minlength=n_enc)
                per_reading[:, k] += np.bincount(hi, frac * on_cam[:, k], minlength=n_enc)
            omega += rounding[wheel] * per_reading.T @ per_reading
            if walk[wheel] > 0:
                # Step j (readings j-1 to j) moves readings j, j+1, ...: its influence is the sum of
                # theirs, its variance the rate times its time; the steps from the first reading on.
                after_step = np.cumsum(per_reading[::-1], axis=0)[::-1][1:]
                omega += walk[wheel] * after_step.T @ (np.diff(track.enc_t)[:, None] * after_step)
    S_inv = np.linalg.pinv(normal.S)
    cov = S_inv @ (scale * omega) @ S_inv
    return 0.5 * (cov + cov.T)
