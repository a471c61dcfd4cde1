"""Antonelli & Chiaverini 2007, Sect. 3.2: poses known only before and after each motion.

An endpoint session has one phase of kind `trajectory` per motion, poses at
rest before and after each, and dense encoders throughout. Step 1 has one row
per motion (the heading change against the wheel-angle changes); heading
changes are unwrapped against the nominal turning, since a motion may turn by
more than pi (a square turns 2 pi and ends where its heading began). Step 2 is
the discrete-time odometry of eq. 22-24, one x and one y row per motion,

    p_after - p_before = rL * sum_k u_k sinc(dtheta_k/2) (cos, sin)(theta_k + dtheta_k/2),

with u_k = (-alpha_R/alpha_L dphi_R + dphi_L)/2 over the encoder intervals of
the motion -- the paper's midpoint sum with the exact-arc factor sinc, so it
is exact however fast the encoders were read.

Poses at rest are averaged (all ok poses within a second of the boundary
whose wheel angles show the robot standing still): n samples divide the noise
variance by n, and their scatter measures the camera noise directly. The
covariance follows from which pose samples each row uses (a pose between two
motions serves both), with the noise pooled from that scatter and the fit
residuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.errors import NotIdentifiable
from labtool.estimation.result import Estimate
from labtool.estimation.stats import params_from_alphas, stack_step_covariance
from labtool.estimation.tracks import DEFAULT_MAX_GAP, WheelAngles, wrap_angle
from labtool.estimation.trajectory import sinc_half
from labtool.kinematics.params import Params
from labtool.session.data import Phase, SessionData

REST_WINDOW = 1.0  # s either side of a motion in which poses at rest are averaged
NEAREST_LIMIT = 2.0  # s; a boundary pose farther than this from its motion is not the motion's


@dataclass(frozen=True)
class RestPose:
    """The mean pose around a motion boundary and the wheel angles there."""

    t: float
    x: float
    y: float
    theta: float  # circular mean, on (-pi, pi]
    phi_r: float
    phi_l: float
    rows: np.ndarray  # indices into poses.csv of the samples averaged
    ss_theta: float  # sum of squared deviations of the samples (for the noise estimate)
    ss_xy: float

    @property
    def n(self) -> int:
        return int(self.rows.size)


def _angles_at(
    wheels: WheelAngles, t: np.ndarray, max_gap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wheel angles at times t; clamped to the nearest reading within NEAREST_LIMIT outside the stream."""
    et = wheels.t
    r = np.interp(t, et, wheels.right)
    lft = np.interp(t, et, wheels.left)
    idx = np.clip(np.searchsorted(et, t), 1, et.size - 1)
    gap = et[idx] - et[idx - 1]
    inside = (t >= et[0]) & (t <= et[-1])
    near = np.minimum(np.abs(t - et[0]), np.abs(t - et[-1])) <= NEAREST_LIMIT
    valid = np.where(inside, gap <= max(max_gap, NEAREST_LIMIT), near)
    return r, lft, valid


def rest_pose(
    data: SessionData, wheels: WheelAngles, t: float, side: str, *, max_gap: float = DEFAULT_MAX_GAP
) -> RestPose:
    """The pose at a motion boundary: samples at rest within REST_WINDOW, else the nearest ok sample."""
    poses = data.poses
    ok = poses.is_ok
    lo, hi = (t - REST_WINDOW, t) if side == "before" else (t, t + REST_WINDOW)
    cand = np.flatnonzero(ok & (poses.t >= lo) & (poses.t <= hi))
    tick = 2.0 * math.pi / data.ticks_per_rev
    # The wheel angles at rest: the last reading before the motion starts, or once it has settled after.
    ref_t = t if side == "before" else t + REST_WINDOW
    j = int(np.searchsorted(wheels.t, ref_t, side="right")) - 1
    rows = np.empty(0, dtype=int)
    if cand.size and j >= 0 and ref_t - wheels.t[j] <= REST_WINDOW:
        r, lft, valid = _angles_at(wheels, poses.t[cand], max_gap)
        still = (
            valid & (np.abs(r - wheels.right[j]) < 0.5 * tick) & (np.abs(lft - wheels.left[j]) < 0.5 * tick)
        )
        rows = cand[still]
    if rows.size == 0:
        # No rest: the nearest ok pose on the right side of the boundary, with its own wheel angles.
        pick = np.flatnonzero(ok & ((poses.t <= t) if side == "before" else (poses.t >= t)))
        if pick.size:
            j = pick[-1] if side == "before" else pick[0]
            if abs(poses.t[j] - t) <= NEAREST_LIMIT:
                rows = np.array([j])
    if rows.size == 0:
        raise NotIdentifiable(
            f"no camera pose {side} the motion at t = {t:.1f} s: an endpoint session needs a pose at rest "
            "before and after every motion; check that the camera saw the robot there"
        )
    r, lft, valid = _angles_at(wheels, poses.t[rows], max_gap)
    if not valid.all():
        raise NotIdentifiable(
            f"the encoders do not cover the pose at t = {poses.t[rows[0]]:.1f} s: record encoders from "
            "before the first motion to after the last"
        )
    th = poses.theta[rows]
    th_mean = float(np.arctan2(np.mean(np.sin(th)), np.mean(np.cos(th))))
    dev = wrap_angle(th - th_mean)
    x, y = poses.x[rows], poses.y[rows]
    return RestPose(
        float(np.mean(poses.t[rows])),
        float(np.mean(x)),
        float(np.mean(y)),
        th_mean,
        float(np.mean(r)),
        float(np.mean(lft)),
        rows,
        float(np.sum(dev**2)),
        float(np.sum((x - x.mean()) ** 2 + (y - y.mean()) ** 2)),
    )


@dataclass(frozen=True)
class Motion:
    phase: Phase
    before: RestPose
    after: RestPose
    phi_r: np.ndarray  # wheel angles from `before` to `after`: endpoints plus the readings in between
    phi_l: np.ndarray


def motions(data: SessionData, wheels: WheelAngles, phases: list[Phase]) -> list[Motion]:
    out = []
    for ph in phases:
        before = rest_pose(data, wheels, ph.t0, "before")
        after = rest_pose(data, wheels, ph.t1, "after")
        inside = (wheels.t > before.t) & (wheels.t < after.t)
        phi_r = np.concatenate(([before.phi_r], wheels.right[inside], [after.phi_r]))
        phi_l = np.concatenate(([before.phi_l], wheels.left[inside], [after.phi_l]))
        out.append(Motion(ph, before, after, phi_r, phi_l))
    return out


def _weights(ms: list[Motion]) -> np.ndarray:
    """Row m of W averages the samples of motion m's after-pose minus those of its before-pose."""
    index: dict[int, int] = {}
    for m in ms:
        for r in (*m.before.rows, *m.after.rows):
            index.setdefault(int(r), len(index))
    W = np.zeros((len(ms), len(index)))
    for i, m in enumerate(ms):
        for r in m.after.rows:
            W[i, index[int(r)]] += 1.0 / m.after.n
        for r in m.before.rows:
            W[i, index[int(r)]] -= 1.0 / m.before.n
    return W


def _rest_scatter(ms: list[Motion]) -> tuple[float, float, int]:
    """Within-rest sums of squares (heading, position) and degrees of freedom, each rest pose once."""
    seen: set[tuple[int, ...]] = set()
    ss_t = ss_p = 0.0
    dof = 0
    for m in ms:
        for p in (m.before, m.after):
            key = tuple(int(r) for r in p.rows)
            if key in seen or p.n < 2:
                continue
            seen.add(key)
            ss_t += p.ss_theta
            ss_p += p.ss_xy
            dof += p.n - 1
    return ss_t, ss_p, dof


def step1_rows(ms: list[Motion], nominal: Params) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[m.phi_r[-1] - m.phi_r[0], m.phi_l[-1] - m.phi_l[0]] for m in ms])
    pred = A @ np.array([nominal.alpha_right, nominal.alpha_left])
    raw = np.array([m.after.theta - m.before.theta for m in ms])
    return A, pred + wrap_angle(raw - pred)


def _regressors(ms: list[Motion], alpha: np.ndarray) -> np.ndarray:
    """(P, 2): the discrete odometry sum of eq. 22-24 per motion, without the factor rL."""
    rho = -alpha[0] / alpha[1]
    out = np.zeros((len(ms), 2))
    for i, m in enumerate(ms):
        d_r, d_l = np.diff(m.phi_r), np.diff(m.phi_l)
        dth = alpha[0] * d_r + alpha[1] * d_l
        turn_total = float(alpha @ np.array([m.phi_r[-1] - m.phi_r[0], m.phi_l[-1] - m.phi_l[0]]))
        measured = m.before.theta + wrap_angle(m.after.theta - m.before.theta - turn_total) + turn_total
        # Start heading from both ends, weighted by their number of samples.
        nb, na = m.before.n, m.after.n
        th0 = m.before.theta + na / (na + nb) * (measured - turn_total - m.before.theta)
        theta = th0 + np.concatenate(([0.0], np.cumsum(dth)[:-1]))
        head = theta + 0.5 * dth
        u = 0.5 * (rho * d_r + d_l) * sinc_half(0.5 * dth)
        out[i] = [np.sum(u * np.cos(head)), np.sum(u * np.sin(head))]
    return out


def _r_left(ms: list[Motion], alpha: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    Q = _regressors(ms, alpha)
    D = np.array([[m.after.x - m.before.x, m.after.y - m.before.y] for m in ms])
    return float(np.sum(Q * D) / np.sum(Q * Q)), Q, D


def estimate(data: SessionData, wheels: WheelAngles, phases: list[Phase]) -> Estimate:
    ms = motions(data, wheels, phases)
    if len(ms) < 2:
        raise NotIdentifiable(
            f"an endpoint session needs at least 2 motions with different turns (this one has {len(ms)}); "
            "record more trajectory phases, e.g. arcs of different curvature in both directions"
        )
    W = _weights(ms)
    WW = W @ W.T
    A, y = step1_rows(ms, data.nominal)
    AtA_inv = np.linalg.pinv(A.T @ A)
    alpha = AtA_inv @ A.T @ y
    e = y - A @ alpha
    H = A @ AtA_inv @ A.T
    ss_t, ss_p, dof_rest = _rest_scatter(ms)
    dof1 = float(np.trace((np.eye(len(ms)) - H) @ WW))
    if dof1 + dof_rest <= 0.5:
        raise NotIdentifiable(
            "the camera noise cannot be estimated: with two motions and one pose at each end nothing is left "
            "over; record a few poses at rest before and after each motion, or more motions"
        )
    sig_t2 = (float(e @ e) + ss_t) / (dof1 + dof_rest)
    cov1 = sig_t2 * AtA_inv @ A.T @ WW @ A @ AtA_inv
    rl, Q, D = _r_left(ms, alpha)
    qq = float(np.sum(Q * Q))
    E = D - rl * Q
    G = Q @ Q.T  # q_m . q_m'
    dof2 = 2.0 * float(np.trace(WW)) - float(np.sum(G * WW)) / qq
    sig_p2 = (float(np.sum(E * E)) + ss_p) / max(dof2 + 2.0 * dof_rest, 1e-9)
    var2 = sig_p2 * float(np.sum(G * WW)) / qq**2
    grad = np.zeros(2)
    for i in range(2):
        h = 1e-6 * abs(alpha[i])
        up, dn = alpha.copy(), alpha.copy()
        up[i] += h
        dn[i] -= h
        grad[i] = (_r_left(ms, up)[0] - _r_left(ms, dn)[0]) / (2 * h)
    cov3 = stack_step_covariance(cov1, grad, var2)
    params, cov = params_from_alphas(float(alpha[0]), float(alpha[1]), rl, cov3)
    diagnostics = {
        "motions": len(ms),
        "poses_per_end": float(np.mean([m.before.n for m in ms] + [m.after.n for m in ms])),
        "sigma_theta": math.sqrt(sig_t2),
        "sigma_xy": math.sqrt(sig_p2),
        "step1_residual_rms": float(np.sqrt(np.mean(e**2))),
        "step2_residual_rms": float(np.sqrt(np.mean(E**2))),
        "travel": float(np.sum(np.linalg.norm(D, axis=1))),
    }
    return Estimate("endpoints", params, cov, diagnostics)
