"""The factors of one track: odometry between consecutive camera times, and the camera at each.

Variables: the axle's pose p_k = (x, y, theta) at each camera time of the track; globally the radii
and wheelbase beta and, where `ml` fits it, the marker's correction m = (forward, left, yaw).

*Odometry factor* between p_k and p_k+1: the relative motion seen from p_k,

    e_k = (R(-theta_k) (xy_k+1 - xy_k), theta_k+1 - theta_k) - mu_k(beta),

with mu_k the encoders' relative motion over the same interval (the union grid of encoder and camera
times dead-reckoned with exact arcs, `labtool.estimation.trajectory`). Its noise is the wheels':
each wheel's rolled distance is the encoder's plus a random walk of variance `slip` per metre it
rolled, so forward = (dR + dL)/2 and heading = (dR - dL)/b carry a 2x2 covariance; sideways, a
random walk of variance `lateral` per metre (a skidding robot; a differential drive that does not
skid drives it to its floor). Floors keep a resting robot's factor finite: an odometry step is never
known better than FLOOR of a camera pose.

*Pose factor* at p_k: camera minus the marker's point, white (sigma_xy, sigma_xy, sigma_theta),
heading wrapped. Residuals and Jacobians are vectorised over the track.

*Positions without a heading* (a UWB tag, a total station, a single LED: theta NaN): the pose
factor has its x and y rows only, and the marker is a point (forward, left; no yaw). Each pose's
heading stays a variable, known through the factors around it: the odometry factor's forward and
sideways rows tie the heading of p_k to the direction from p_k to p_k+1, which the positions fix
while the robot moves, and its turn row carries it across a rest or a spin in place. The heading
row is kept in the arrays with a zero weight and a zero residual, so that the solver's 3x3 blocks
serve both kinds of track; sigma_theta is then no noise level of the model (its log-determinant
leaves it out, and `fit` does not search it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labtool.estimation.stats import wrap_angle
from labtool.estimation.tracks import Track
from labtool.estimation.trajectory import (
    Grid,
    Marker,
    dead_reckon_grid,
    has_heading,
    make_grid,
    param_jacobian,
)
from labtool.kinematics.params import Params

FLOOR = 1e-4  # an odometry step's standard deviation is at least this fraction of the camera's


@dataclass(frozen=True)
class Noise:
    """The model's noise levels: camera white noise, and the wheels' and the sideways random walks."""

    sigma_xy: float  # m
    sigma_theta: float  # rad
    slip: float  # m^2 of variance per metre each wheel rolled (slip_m_per_sqrt_m squared)
    lateral: float  # m^2 of sideways variance per metre rolled
    # An odometry-like pose source (a scan matcher, visual odometry) drifts: its pose is the last one
    # composed with a matched relative motion whose error is white, so the error of each step between
    # two of its poses, whatever the wheels did, has this variance each way (m^2) and in heading
    # (rad^2). It adds to the odometry factor's (the poses are then the source's, white noise ~ 0).
    drift_xy: float = 0.0
    drift_theta: float = 0.0

    @property
    def slip_m_per_sqrt_m(self) -> float:
        return float(np.sqrt(max(self.slip, 0.0)))

    @property
    def lateral_m_per_sqrt_m(self) -> float:
        return float(np.sqrt(max(self.lateral, 0.0)))


@dataclass(frozen=True)
class TrackData:
    """What does not change during a fit: the camera samples and the grid at their (shifted) times."""

    track: Track
    grid: Grid
    cam: np.ndarray  # (n, 3) camera poses, headings unwrapped (NaN without a heading)
    heading: bool = True  # False: positions only, the pose factor's x and y rows alone

    def __len__(self) -> int:
        return int(self.cam.shape[0])


def track_data(track: Track, delta: float = 0.0) -> TrackData:
    """The grid of `track` at the camera times shifted by the time offset (as `TrajectoryModel`)."""
    cam_t = np.clip(track.t - delta, track.enc_t[0], track.enc_t[-1])
    grid = make_grid(track.enc_t, track.enc_r, track.enc_l, cam_t)
    cam = np.column_stack([track.x, track.y, track.theta])
    return TrackData(track, grid, cam, has_heading(track))


@dataclass(frozen=True)
class Odometry:
    """The encoders' relative motion over each camera interval, and its derivatives in beta."""

    mu: np.ndarray  # (n-1, 3): forward, left (in the frame of the first pose), turn
    dmu: np.ndarray  # (n-1, 3, 3): d mu / d (r_right, r_left, wheelbase)
    travel_r: np.ndarray  # (n-1,) m rolled by each wheel in the interval
    travel_l: np.ndarray
    wheelbase: float


def odometry(data: TrackData, params: Params) -> Odometry:
    g = data.grid
    x, y, th = dead_reckon_grid(g, params, (0.0, 0.0, 0.0))
    jx, jy, jt = param_jacobian(g, params, th)
    c = g.cam
    X, Y, T = x[c], y[c], th[c]
    dx, dy = np.diff(X), np.diff(Y)
    cs, sn = np.cos(T[:-1]), np.sin(T[:-1])
    mu = np.column_stack([cs * dx + sn * dy, -sn * dx + cs * dy, np.diff(T)])
    ddx, ddy, dT0 = np.diff(jx, axis=0), np.diff(jy, axis=0), jt[:-1]
    dmu = np.empty((mu.shape[0], 3, 3))
    dmu[:, 0] = cs[:, None] * ddx + sn[:, None] * ddy + mu[:, 1, None] * dT0
    dmu[:, 1] = -sn[:, None] * ddx + cs[:, None] * ddy - mu[:, 0, None] * dT0
    dmu[:, 2] = np.diff(jt, axis=0)
    travel_r = np.abs(params.r_right * np.diff(g.phi_r[c]))
    travel_l = np.abs(params.r_left * np.diff(g.phi_l[c]))
    return Odometry(mu, dmu, travel_r, travel_l, params.wheelbase)


@dataclass
class Linearised:
    """Both kinds of factor at one point: residuals, Jacobians, weights and the log-determinant of
    their noise (what the marginal likelihood needs)."""

    e: np.ndarray  # (n-1, 3) odometry residuals
    A: np.ndarray  # (n-1, 3, 3) d e_k / d p_k
    B: np.ndarray  # (n-1, 3, 3) d e_k / d p_k+1
    G: np.ndarray  # (n-1, 3, 3) d e_k / d beta
    W: np.ndarray  # (n-1, 3, 3) inverse covariance of e_k
    r: np.ndarray  # (n, 3) pose residuals, camera minus model
    C: np.ndarray  # (n, 3, 3) d r_k / d p_k
    M: np.ndarray  # (n, 3, 3) d r_k / d marker; (n, 3, 2) for a point (positions only: no yaw)
    rw: np.ndarray  # (3,) inverse variances of the pose factor (the heading's 0 without a heading)
    logdet: float  # log det of every factor's covariance
    heading: bool = True

    def reweighted(self, odo: Odometry, noise: Noise) -> Linearised:
        """The same residuals and Jacobians under other noise levels."""
        W, logdet_odo = odometry_weights(odo, noise)
        rw = pose_weights(noise, self.heading)
        n = self.r.shape[0]
        logdet = logdet_odo + pose_logdet(n, noise, self.heading)
        return Linearised(self.e, self.A, self.B, self.G, W, self.r, self.C, self.M, rw, logdet, self.heading)

    @property
    def cost(self) -> float:
        We = (self.W @ self.e[:, :, None])[:, :, 0]
        return float(np.sum(self.e * We) + np.sum(self.r**2 * self.rw))


def odometry_weight_entries(odo: Odometry, noise: Noise) -> tuple[np.ndarray, float]:
    """The distinct entries of each odometry residual's inverse covariance, (4, n-1): forward,
    forward x turn, turn, sideways (forward and turn share the wheels' slip; sideways is apart);
    and the log-determinant of all their covariances."""
    floor = (FLOOR * noise.sigma_xy) ** 2
    v_r = noise.slip * odo.travel_r + floor
    v_l = noise.slip * odo.travel_l + floor
    b = odo.wheelbase
    a = 0.25 * (v_r + v_l)  # forward
    c = 0.5 * (v_r - v_l) / b  # forward x turn
    d = (v_r + v_l) / b**2  # turn
    lat = noise.lateral * 0.5 * (odo.travel_r + odo.travel_l) + floor
    det = v_r * v_l / b**2  # = a d - c^2, without its cancellation when one wheel rests
    if noise.drift_xy or noise.drift_theta:  # the source's drift: (a + q)(d + u) - c^2, each term >= 0
        q, u = noise.drift_xy, noise.drift_theta
        det = det + a * u + q * d + q * u
        a, d, lat = a + q, d + u, lat + q
    entries = np.stack([d / det, -c / det, a / det, 1.0 / lat])
    return entries, float(np.sum(np.log(det)) + np.sum(np.log(lat)))


def odometry_weights(odo: Odometry, noise: Noise) -> tuple[np.ndarray, float]:
    """The inverse covariance of each odometry residual (forward, left, turn) and its log-determinant."""
    (w00, w02, w22, w11), logdet = odometry_weight_entries(odo, noise)
    W = np.zeros((w00.size, 3, 3))
    W[:, 0, 0], W[:, 0, 2], W[:, 2, 0], W[:, 2, 2], W[:, 1, 1] = w00, w02, w02, w22, w11
    return W, logdet


def linearise(data: TrackData, odo: Odometry, poses: np.ndarray, marker: Marker, noise: Noise) -> Linearised:
    n = len(data)
    p, q = poses[:-1], poses[1:]
    cs, sn = np.cos(p[:, 2]), np.sin(p[:, 2])
    dx, dy = q[:, 0] - p[:, 0], q[:, 1] - p[:, 1]
    mx, my = cs * dx + sn * dy, -sn * dx + cs * dy
    e = np.column_stack([mx, my, q[:, 2] - p[:, 2]]) - odo.mu
    A = np.zeros((n - 1, 3, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = -cs, -sn, my
    A[:, 1, 0], A[:, 1, 1], A[:, 1, 2] = sn, -cs, -mx
    A[:, 2, 2] = -1.0
    B = np.zeros((n - 1, 3, 3))
    B[:, 0, 0], B[:, 0, 1] = cs, sn
    B[:, 1, 0], B[:, 1, 1] = -sn, cs
    B[:, 2, 2] = 1.0
    W, logdet_odo = odometry_weights(odo, noise)

    f, lt, yaw = marker
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    model = np.column_stack([poses[:, 0] + c * f - s * lt, poses[:, 1] + s * f + c * lt, poses[:, 2] + yaw])
    r = data.cam - model
    r[:, 2] = wrap_angle(r[:, 2]) if data.heading else 0.0
    C = np.zeros((n, 3, 3))
    C[:, 0, 0] = C[:, 1, 1] = C[:, 2, 2] = -1.0
    C[:, 0, 2] = s * f + c * lt
    C[:, 1, 2] = -(c * f - s * lt)
    M = np.zeros((n, 3, 3))
    M[:, 0, 0], M[:, 0, 1] = -c, s
    M[:, 1, 0], M[:, 1, 1] = -s, -c
    M[:, 2, 2] = -1.0
    if not data.heading:  # a point: its forward and left columns
        M = M[:, :, :2]
    logdet = logdet_odo + pose_logdet(n, noise, data.heading)
    return Linearised(e, A, B, -odo.dmu, W, r, C, M, pose_weights(noise, data.heading), logdet, data.heading)


def pose_weights(noise: Noise, heading: bool = True) -> np.ndarray:
    return np.array([noise.sigma_xy**-2, noise.sigma_xy**-2, noise.sigma_theta**-2 if heading else 0.0])


def pose_logdet(n: int, noise: Noise, heading: bool = True) -> float:
    if not heading:
        return n * float(np.log(noise.sigma_xy**4))
    return n * float(np.log(noise.sigma_xy**4 * noise.sigma_theta**2))
