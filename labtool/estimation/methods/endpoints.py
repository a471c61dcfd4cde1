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

Sessions from other tools are read as their users expect: a pose within half
the files' last printed digit of a boundary is at it (159.1000 in poses.csv
against 159.100000000002 in the manifest); the encoders may not be read while
the robot rests or is carried back, which is rest when their counts are the
same on both sides of the gap; and rest samples that disagree beyond the
camera noise (the robot lifted, the wheels still) keep the group nearest the
motion. Each of these is said in a warning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.errors import NotIdentifiable
from labtool.estimation.preparation.encoders import DEFAULT_MAX_GAP
from labtool.estimation.preparation.stretches import boundary_tolerance
from labtool.estimation.preparation.wheels import WheelAngles
from labtool.estimation.result import Estimate
from labtool.estimation.stats import median, params_from_alphas, stack_step_covariance
from labtool.estimation.tracks import wrap_angle
from labtool.estimation.trajectory import sinc_half
from labtool.kinematics.params import Params
from labtool.session.data import Phase, SessionData

REST_WINDOW = 1.0  # s either side of a motion in which poses at rest are averaged
NEAREST_LIMIT = 2.0  # s; a boundary pose farther than this from its motion is not the motion's
# Successive rest samples further apart than this many times their median step (and than the floor)
# are not camera noise: the robot moved while its wheels did not.
REST_JUMP = 8.0
REST_JUMP_FLOOR = 0.005  # m
REST_TURN_FLOOR = math.radians(3.0)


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
    notes: tuple[str, ...] = ()  # what was read generously (a gap taken as rest, a lifted robot)

    @property
    def n(self) -> int:
        return int(self.rows.size)


def _angles_at(
    wheels: WheelAngles, t: np.ndarray, max_gap: float, tick: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Wheel angles at times t; clamped to the nearest reading within NEAREST_LIMIT outside the stream.

    Inside a gap in the readings longer than NEAREST_LIMIT the angles are known only if the wheels
    did not turn across it (the same counts, within `tick`, on both sides): that is rest, and the
    last array says which samples it bridged.
    """
    et = wheels.t
    r = np.interp(t, et, wheels.right)
    lft = np.interp(t, et, wheels.left)
    idx = np.clip(np.searchsorted(et, t), 1, et.size - 1)
    gap = et[idx] - et[idx - 1]
    inside = (t >= et[0]) & (t <= et[-1])
    near = np.minimum(np.abs(t - et[0]), np.abs(t - et[-1])) <= NEAREST_LIMIT
    short = gap <= max(max_gap, NEAREST_LIMIT)
    still = (np.abs(wheels.right[idx] - wheels.right[idx - 1]) < 0.5 * tick) & (
        np.abs(wheels.left[idx] - wheels.left[idx - 1]) < 0.5 * tick
    )
    valid = np.where(inside, short | still, near)
    return r, lft, valid, inside & ~short & still


def _nearest_group(rows: np.ndarray, data: SessionData, side: str) -> tuple[np.ndarray, str]:
    """The rest samples nearest the motion, if they fall into groups further apart than camera noise.

    With the wheels still the camera should see one pose; a jump between successive samples many
    times their usual step is the robot moved by hand (lifted, carried, pushed), and only the
    samples on the motion's side of the last such jump belong to it.
    """
    if rows.size < 2:
        return rows, ""
    poses = data.poses
    x, y, th = poses.x[rows], poses.y[rows], poses.theta[rows]
    step = np.hypot(np.diff(x), np.diff(y))
    turn = np.abs(wrap_angle(np.diff(th)))
    jump = (step > max(REST_JUMP * float(median(step)), REST_JUMP_FLOOR)) | (
        turn > max(REST_JUMP * float(median(turn)), REST_TURN_FLOOR)
    )
    if not jump.any():
        return rows, ""
    cut = np.flatnonzero(jump)
    keep = rows[cut[-1] + 1 :] if side == "before" else rows[: cut[0] + 1]
    other = np.setdiff1d(rows, keep)
    moved = math.hypot(
        float(np.mean(poses.x[keep]) - np.mean(poses.x[other])),
        float(np.mean(poses.y[keep]) - np.mean(poses.y[other])),
    )
    turned = abs(float(wrap_angle(_circular_mean(poses.theta[keep]) - _circular_mean(poses.theta[other]))))
    at = float(poses.t[rows[cut[-1] if side == "before" else cut[0]]])
    return keep, (
        f"the camera saw the robot move {moved:.3f} m and turn {math.degrees(turned):.0f} degrees at t = "
        f"{at:.1f} s while its wheels stood still (lifted or pushed?): the {keep.size} rest pose(s) nearest "
        f"the motion were kept, {other.size} left out"
    )


def _circular_mean(th: np.ndarray) -> float:
    return float(np.arctan2(np.mean(np.sin(th)), np.mean(np.cos(th))))


def rest_pose(
    data: SessionData,
    wheels: WheelAngles,
    t: float,
    side: str,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    tol: float | None = None,
) -> RestPose:
    """The pose at a motion boundary: samples at rest within REST_WINDOW, else the nearest ok sample.

    `tol`: how far outside the boundary a sample still counts as at it (default: half the last
    printed digit of the session's times, `preparation.stretches.boundary_tolerance`).
    """
    poses = data.poses
    ok = poses.is_ok
    tol = boundary_tolerance(data) if tol is None else tol
    lo, hi = (t - REST_WINDOW, t + tol) if side == "before" else (t - tol, t + REST_WINDOW)
    cand = np.flatnonzero(ok & (poses.t >= lo) & (poses.t <= hi))
    tick = 2.0 * math.pi / data.ticks_per_rev
    # The wheel angles at rest: the last reading before the motion starts, or once it has settled after.
    ref_t = t + tol if side == "before" else t + REST_WINDOW
    j = int(np.searchsorted(wheels.t, ref_t, side="right")) - 1
    rows = np.empty(0, dtype=int)
    notes: list[str] = []
    if cand.size and j >= 0 and ref_t - wheels.t[j] <= REST_WINDOW:
        r, lft, valid, _ = _angles_at(wheels, poses.t[cand], max_gap, tick)
        still = (
            valid & (np.abs(r - wheels.right[j]) < 0.5 * tick) & (np.abs(lft - wheels.left[j]) < 0.5 * tick)
        )
        rows, note = _nearest_group(cand[still], data, side)
        notes += [note] if note else []
    if rows.size == 0:
        # No rest: the nearest ok pose on the right side of the boundary, with its own wheel angles.
        pick = np.flatnonzero(ok & ((poses.t <= t + tol) if side == "before" else (poses.t >= t - tol)))
        if pick.size:
            j = pick[-1] if side == "before" else pick[0]
            if abs(poses.t[j] - t) <= NEAREST_LIMIT:
                rows = np.array([j])
    if rows.size == 0:
        raise NotIdentifiable(
            f"no camera pose {side} the motion at t = {t:.1f} s: an endpoint session needs a pose at rest "
            "before and after every motion; check that the camera saw the robot there"
        )
    r, lft, valid, bridged = _angles_at(wheels, poses.t[rows], max_gap, tick)
    if not valid.all():
        raise NotIdentifiable(
            f"the encoders do not cover the pose at t = {poses.t[rows[0]]:.1f} s: record encoders from "
            "before the first motion to after the last"
        )
    if bridged.any():
        k = int(np.clip(np.searchsorted(wheels.t, poses.t[rows][bridged][0]), 1, wheels.t.size - 1))
        notes.append(
            f"the encoders were not read for {wheels.t[k] - wheels.t[k - 1]:.1f} s from t = "
            f"{wheels.t[k - 1]:.1f} s, but their counts stood still across the gap: taken as rest"
        )
    th = poses.theta[rows]
    th_mean = _circular_mean(th)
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
        tuple(notes),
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
    tol = boundary_tolerance(data)
    for ph in phases:
        before = rest_pose(data, wheels, ph.t0, "before", tol=tol)
        after = rest_pose(data, wheels, ph.t1, "after", tol=tol)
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
        "warnings": list(dict.fromkeys(n for m in ms for p in (m.before, m.after) for n in p.notes)),
    }
    return Estimate("endpoints", params, cov, diagnostics)
