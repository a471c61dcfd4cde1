"""Dead-reckoned poses at the camera times, and their derivatives: the model of `ml` and the CRLB.

Camera times are inserted into the encoder grid (wheel angles interpolated
linearly, i.e. constant wheel speed between encoder readings) and the union
grid is dead-reckoned with `labtool.kinematics.odometry`, whose exact arc update makes
the pose at a camera time the exact partial arc of its encoder interval.

The Jacobian with respect to (r_right, r_left, wheelbase) is analytic and
vectorised (cumulative sums of the derivatives of every arc), so an hour of
data costs milliseconds per evaluation. The initial pose of each track is a
nuisance parameter; so is, optionally, a camera-encoder time offset: the pose
stamped t by the camera is the dead-reckoned pose at t - offset.

Optionally, too, the marker's pose on the robot (Censi et al. 2013 calibrate
the sensor pose jointly in the same way): the camera reports the point the
tracker was told is the axle midpoint, which is off it by (forward, left) in
the vehicle frame when the marker was measured wrong (or not at all), and a
heading off by `yaw`. The model's camera pose is then

    x_c = x + cos(theta) f - sin(theta) l,   y_c = y + sin(theta) f + cos(theta) l,   theta_c = theta + yaw,

three more global columns whose derivatives are closed-form, so the cost stays
linear in the samples. A constant offset is hidden by the start pose while the
heading stays put; turning makes it visible (`labtool.estimation.methods.ml` fits
it only where the data identify it).

A reference of positions only (UWB anchors, a total station, a tracker of one
LED: `pose_source.heading` false, theta NaN) has no heading rows: each sample is
two residuals, x and y. The start heading of each track stays a nuisance
column, which the direction of travel identifies, and the marker is a point:
its forward and left offsets are two global columns, its yaw none (a point has
no heading to turn). The model reads which it is from its tracks (`heading`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from labtool.estimation.tracks import Track, wrap_angle
from labtool.kinematics.odometry import increments, integrate
from labtool.kinematics.params import Params


@dataclass(frozen=True)
class Grid:
    """Encoder and camera times merged; `cam` indexes the camera samples in it."""

    phi_r: np.ndarray
    phi_l: np.ndarray
    cam: np.ndarray
    rate_r: np.ndarray  # wheel speed (rad/s) in the encoder interval of each camera sample
    rate_l: np.ndarray


def make_grid(enc_t: np.ndarray, enc_r: np.ndarray, enc_l: np.ndarray, cam_t: np.ndarray) -> Grid:
    """cam_t (sorted) must lie within [enc_t[0], enc_t[-1]]."""
    n = enc_t.size
    idx = np.searchsorted(enc_t, cam_t, side="right")
    hi = np.clip(idx, 1, n - 1)
    lo = hi - 1
    span = enc_t[hi] - enc_t[lo]
    frac = np.clip((cam_t - enc_t[lo]) / span, 0.0, 1.0)
    rate_r = (enc_r[hi] - enc_r[lo]) / span
    rate_l = (enc_l[hi] - enc_l[lo]) / span
    cr = enc_r[lo] + frac * (enc_r[hi] - enc_r[lo])
    cl = enc_l[lo] + frac * (enc_l[hi] - enc_l[lo])
    phi_r = np.insert(enc_r, idx, cr)
    phi_l = np.insert(enc_l, idx, cl)
    cam = idx + np.arange(cam_t.size)
    return Grid(phi_r, phi_l, cam, rate_r, rate_l)


def dead_reckon_grid(
    grid: Grid, params: Params, pose0: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at every grid node (the first node is the first encoder reading)."""
    ds, dth = increments(theta_right=grid.phi_r, theta_left=grid.phi_l, params=params)
    return integrate(ds, dth, pose0)


def sinc_half(h: np.ndarray) -> np.ndarray:
    """sin(h)/h (np.sinc is several times slower and takes h/pi)."""
    small = np.abs(h) < 1e-4
    safe = np.where(small, 1.0, h)
    return np.where(small, 1.0 - h * h / 6.0, np.sin(safe) / safe)


def sinc_half_derivative(h: np.ndarray) -> np.ndarray:
    """d/dh of sin(h)/h."""
    small = np.abs(h) < 1e-4
    safe = np.where(small, 1.0, h)
    out = (safe * np.cos(safe) - np.sin(safe)) / safe**2
    return np.where(small, -h / 3.0, out)


def param_jacobian(
    grid: Grid, params: Params, theta_nodes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """d(x, y, theta)/d(r_right, r_left, wheelbase) at the camera samples, each (n_cam, 3).

    The heading is linear in the wheel angles, theta_k - theta_0 =
    (rR dphi_R - rL dphi_L)/b since the start, so its derivatives need no
    sum; each position derivative is one cumulative sum of per-arc terms.
    """
    rr, rl, b = params.r_right, params.r_left, params.wheelbase
    d_r = np.diff(grid.phi_r)
    d_l = np.diff(grid.phi_l)
    ds = 0.5 * (rr * d_r + rl * d_l)
    dth = (rr * d_r - rl * d_l) / b
    h = 0.5 * dth
    sinc = sinc_half(h)
    chord = ds * sinc
    head = theta_nodes[:-1] + h
    c, s = np.cos(head), np.sin(head)
    q = 0.5 * ds * sinc_half_derivative(h)
    a1, a2 = sinc * c, sinc * s
    p1, p2 = chord * s, chord * c
    q1, q2 = q * c - 0.5 * p1, q * s + 0.5 * p2
    rel_r = grid.phi_r - grid.phi_r[0]
    rel_l = grid.phi_l - grid.phi_l[0]
    rel_t = theta_nodes - theta_nodes[0]
    # (d ds, d dtheta, d theta at the nodes) for each parameter
    terms = (
        (0.5 * d_r, d_r / b, rel_r / b),
        (0.5 * d_l, -d_l / b, -rel_l / b),
        (None, -dth / b, -rel_t / b),
    )
    cam = grid.cam
    n = cam.size
    jx, jy, jt = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for k, (a, cc, tn) in enumerate(terms):
        t_before = tn[:-1]
        ix = cc * q1 - p1 * t_before
        iy = cc * q2 + p2 * t_before
        if a is not None:
            ix += a * a1
            iy += a * a2
        cx = np.cumsum(ix)
        cy = np.cumsum(iy)
        # Node 0 has zero derivative; node j > 0 is the sum of the first j arcs.
        nz = cam > 0
        jx[:, k] = np.where(nz, cx[np.maximum(cam - 1, 0)], 0.0)
        jy[:, k] = np.where(nz, cy[np.maximum(cam - 1, 0)], 0.0)
        jt[:, k] = tn[cam]
    return jx, jy, jt


def has_heading(track: Track) -> bool:
    """Whether a track's camera samples carry a heading (a positioning system's have NaN)."""
    return bool(np.isfinite(track.theta).any())


def align_pose0(
    x_rel: np.ndarray,
    y_rel: np.ndarray,
    th_rel: np.ndarray,
    track: Track,
    select: np.ndarray | slice = slice(None),
) -> tuple[float, float, float]:
    """Initial pose that best lays a trajectory dead-reckoned from (0, 0, 0) onto the camera samples.

    Heading: the circular mean of the heading differences; position: the mean
    offset after that rotation. Positions without a heading: the rotation that
    lays the centred dead-reckoned points best onto the centred camera points
    (2-D Procrustes, closed form), which the direction of travel fixes.
    `select` restricts the camera samples used (validation aligns on the first
    seconds only).
    """
    xr, yr = x_rel[select], y_rel[select]
    if has_heading(track):
        dth = wrap_angle(track.theta[select] - th_rel[select])
        th0 = float(np.arctan2(np.mean(np.sin(dth)), np.mean(np.cos(dth))))
    else:
        px, py = xr - np.mean(xr), yr - np.mean(yr)
        qx, qy = track.x[select] - np.mean(track.x[select]), track.y[select] - np.mean(track.y[select])
        th0 = float(np.arctan2(np.sum(px * qy - py * qx), np.sum(px * qx + py * qy)))
    c, s = np.cos(th0), np.sin(th0)
    x0 = float(np.mean(track.x[select] - (c * xr - s * yr)))
    y0 = float(np.mean(track.y[select] - (s * xr + c * yr)))
    return x0, y0, th0


Marker = tuple[float, float, float]  # (forward, left, yaw) of the camera's point off the axle
NO_MARKER: Marker = (0.0, 0.0, 0.0)


def marker_point(
    x: np.ndarray, y: np.ndarray, th: np.ndarray, marker: Marker
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose the camera reports for axle poses (x, y, th) when its point is `marker` off the axle."""
    f, lt, yaw = marker
    if f == 0.0 and lt == 0.0 and yaw == 0.0:
        return x, y, th
    c, s = np.cos(th), np.sin(th)
    return x + c * f - s * lt, y + s * f + c * lt, th + yaw


def axle_from_marker(track: Track, marker: Marker) -> Track:
    """The track's camera poses moved from the marker's point to the axle (the inverse of `marker_point`)."""
    f, lt, yaw = marker
    if f == 0.0 and lt == 0.0 and yaw == 0.0:
        return track
    th = track.theta - yaw
    c, s = np.cos(th), np.sin(th)
    x, y = track.x - (c * f - s * lt), track.y - (s * f + c * lt)
    t = track
    return Track(t.phase, t.enc_t, t.enc_r, t.enc_l, t.t, x, y, th, t.phi_r, t.phi_l)


def to_axle(tracks: list[Track], marker: Marker) -> tuple[list[Track], Marker]:
    """The tracks' camera poses moved to the axle by `marker`, and NO_MARKER; positions without a heading
    cannot be moved (the offset turns with a heading they lack), so they stay, and the marker is
    returned for the caller to move its dead-reckoned poses to the point instead (`marker_point`)."""
    if marker == NO_MARKER or all(has_heading(t) for t in tracks):
        return [axle_from_marker(t, marker) for t in tracks], NO_MARKER
    return list(tracks), marker


# The stored Jacobian's precision: seven digits, where a Gauss-Newton step needs two (a Jacobian 1 %
# stale still converges, `ml.gauss_newton.REFRESH`) and a standard deviation three; every product
# with it is summed in double (`_moments`), and the residuals stay double. Half the memory of an
# hour at 120 Hz (1.3 M rows x 9 columns: 47 MB, not 95).
JACOBIAN_DTYPE = np.float32


@dataclass
class TrackBlock:
    """One track's scaled residuals and Jacobian: global columns and its own three pose columns."""

    r: np.ndarray  # (3n,) [x..., y..., theta...] / sigma, camera minus model; (2n,) without headings
    J: np.ndarray  # (3n or 2n, n_global + 3): the global columns, then the track's pose columns
    n_global: int
    t: np.ndarray  # camera times of the n samples

    @property
    def Jg(self) -> np.ndarray:
        return self.J[:, : self.n_global]

    @property
    def Jp(self) -> np.ndarray:
        return self.J[:, self.n_global :]

    @property
    def rows(self) -> int:
        """Residuals per sample: 3 (x, y, heading), or 2 for positions without a heading."""
        return self.J.shape[0] // max(self.t.size, 1)


class TrajectoryModel:
    """Residuals and Jacobian of the camera poses given (params, [offset], [marker], pose0 of each track).

    Parameter vector: r_right, r_left, wheelbase, then the time offset if
    `offset`, then the marker's forward, left and yaw if `marker` (forward and
    left only without headings), then x0, y0, theta0 for each track. Residuals
    are stacked per track as [x..., y..., theta...] ([x..., y...] without
    headings), each divided by its noise level. The Jacobian is returned per
    track (`blocks`): the pose columns of different tracks never overlap, so
    normal equations are solved by a Schur complement and memory stays linear
    in the number of samples.

    `heading`: whether the camera samples carry a heading; None reads it from the tracks (a
    positioning system's theta is NaN throughout).
    """

    def __init__(
        self,
        tracks: list[Track],
        *,
        offset: bool = False,
        max_offset: float = 0.0,
        marker: bool = False,
        heading: bool | None = None,
    ) -> None:
        self.offset = offset
        self.marker = marker
        self.tracks: list[Track] = []
        for t in tracks:
            if max_offset > 0:
                keep = (t.t - max_offset >= t.enc_t[0]) & (t.t + max_offset <= t.enc_t[-1])
                t = t.cut(keep)
            if len(t) >= 3:
                self.tracks.append(t)
        known = self.tracks or tracks
        self.heading = all(has_heading(t) for t in known) if heading is None else heading
        self.rows = 3 if self.heading else 2  # residuals per camera sample
        self.n_marker = (3 if self.heading else 2) if marker else 0
        self.n_global = 3 + (1 if offset else 0) + self.n_marker
        self.n_params = self.n_global + 3 * len(self.tracks)
        self._grids: dict[int, tuple[float, Grid]] = {}
        self._dr: dict[int, tuple[tuple[Params, float], tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}

    def heading_rows(self) -> list[slice]:
        """Where each track's headings sit in the stacked residual vector (its positions just before);
        empty slices without headings."""
        out, start = [], 0
        for t in self.tracks:
            n = len(t)
            out.append(slice(start + 2 * n, start + self.rows * n))
            start += self.rows * n
        return out

    def split(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The position and the heading entries of a stacked vector, each in order; views for one track."""
        heads = self.heading_rows()
        if len(heads) == 1:
            return r[: heads[0].start], r[heads[0]]
        positions = [r[h.start - 2 * len(t) : h.start] for h, t in zip(heads, self.tracks, strict=True)]
        return np.concatenate(positions), np.concatenate([r[h] for h in heads])

    @property
    def marker_slice(self) -> slice:
        """Where (forward, left[, yaw]) sit in the parameter vector (empty without `marker`)."""
        start = 4 if self.offset else 3
        return slice(start, start + self.n_marker)

    def marker_of(self, z: np.ndarray) -> Marker:
        """The marker's (forward, left, yaw); a point's yaw (positions only) is 0: it has none."""
        if not self.marker:
            return NO_MARKER
        v = [float(x) for x in z[self.marker_slice]]
        return v[0], v[1], (v[2] if self.heading else 0.0)

    def pose_slice(self, i: int) -> slice:
        start = self.n_global + 3 * i
        return slice(start, start + 3)

    def _grid(self, i: int, delta: float) -> Grid:
        cached = self._grids.get(i)
        if cached is not None and cached[0] == delta:
            return cached[1]
        t = self.tracks[i]
        cam_t = np.clip(t.t - delta, t.enc_t[0], t.enc_t[-1])
        grid = make_grid(t.enc_t, t.enc_r, t.enc_l, cam_t)
        self._grids[i] = (delta, grid)
        return grid

    def _dead_reckon(
        self,
        i: int,
        g: Grid,
        params: Params,
        pose0: tuple[float, float, float],
        delta: float,
        at: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """dead_reckon_grid from pose0; the trajectory from (0, 0, 0) is remembered per track for the last
        parameters, and moving it rigidly to another start pose costs far less than integrating again
        (the fit asks for the same parameters with several poses: residuals, blocks, alignment).
        `at`: only these grid nodes (the camera samples, about half of them) are moved and returned."""
        key = (params, delta)
        hit = self._dr.get(i)
        if hit is None or hit[0] != key:
            hit = (key, dead_reckon_grid(g, params, (0.0, 0.0, 0.0)))
            self._dr[i] = hit
        xr, yr, thr = hit[1]
        if at is not None:
            xr, yr, thr = xr[at], yr[at], thr[at]
        x0, y0, th0 = pose0
        c, s = np.cos(th0), np.sin(th0)
        return x0 + c * xr - s * yr, y0 + s * xr + c * yr, th0 + thr

    def pack(
        self,
        params: Params,
        poses: list[tuple[float, float, float]],
        delta: float = 0.0,
        marker: Marker = NO_MARKER,
    ) -> np.ndarray:
        z = [params.r_right, params.r_left, params.wheelbase]
        if self.offset:
            z.append(delta)
        if self.marker:
            z.extend(marker[: self.n_marker])
        for p in poses:
            z.extend(p)
        return np.array(z, dtype=float)

    def unpack(self, z: np.ndarray) -> tuple[Params, float, list[tuple[float, float, float]]]:
        params = Params(float(z[0]), float(z[1]), float(z[2]))
        delta = float(z[3]) if self.offset else 0.0
        poses = [tuple(float(v) for v in z[self.pose_slice(i)]) for i in range(len(self.tracks))]
        return params, delta, poses  # type: ignore[return-value]

    def initial_poses(
        self, params: Params, delta: float = 0.0, marker: Marker = NO_MARKER
    ) -> list[tuple[float, float, float]]:
        out = []
        for i, t in enumerate(self.tracks):
            g = self._grid(i, delta)
            x, y, th = self._dead_reckon(i, g, params, (0.0, 0.0, 0.0), delta, at=g.cam)
            # The marker's point rotates with the trajectory: the rigid alignment lays it on the camera.
            out.append(align_pose0(*marker_point(x, y, th, marker), t))
        return out

    def _camera_minus_model(self, z: np.ndarray) -> Iterator[tuple[np.ndarray, ...]]:
        """Per track, one at a time: camera minus model in x, y and (wrapped) heading, unscaled; x and y
        only without headings."""
        params, delta, poses = self.unpack(z)
        marker = self.marker_of(z)
        for i, t in enumerate(self.tracks):
            g = self._grid(i, delta)
            xc, yc, thc = marker_point(*self._dead_reckon(i, g, params, poses[i], delta, at=g.cam), marker)
            if self.heading:
                yield t.x - xc, t.y - yc, wrap_angle(t.theta - thc)
            else:
                yield t.x - xc, t.y - yc

    def raw_residuals(self, z: np.ndarray) -> list[np.ndarray]:
        """Per track an (n, 3) array of camera minus model (x, y, wrapped heading), unscaled; (n, 2)
        without headings."""
        return [np.column_stack(r) for r in self._camera_minus_model(z)]

    def residuals(self, z: np.ndarray, sigma: tuple[float, float]) -> np.ndarray:
        """The stacked residual vector, [x..., y..., theta...] per track, each over its noise level
        (written in place track by track: the fit asks for one at every trial step)."""
        out = np.empty(self.rows * sum(len(t) for t in self.tracks))
        start = 0
        for r in self._camera_minus_model(z):
            for k, part in enumerate(r):
                n = part.size
                np.divide(part, sigma[0] if k < 2 else sigma[1], out=out[start : start + n])
                start += n
        return out

    def offset_columns(self, z: np.ndarray, sigma: tuple[float, float]) -> Iterator[np.ndarray]:
        """Per track, the column `blocks` would add for a time offset: d(scaled residual)/d(offset);
        one at a time, for a caller that sums each into its track's moments and lets it go.

        The pose stamped t is the dead-reckoned one at t - offset, so the
        derivative is minus the velocity; residuals are camera minus model.
        """
        params, delta, poses = self.unpack(z)
        marker = self.marker_of(z)
        for i in range(len(self.tracks)):
            g = self._grid(i, delta)
            _, _, th = self._dead_reckon(i, g, params, poses[i], delta, at=g.cam)
            vx, vy, w = _point_velocity(g, params, th, marker)
            parts = [vx / sigma[0], vy / sigma[0]] + ([w / sigma[1]] if self.heading else [])
            yield np.concatenate(parts)

    def blocks(self, z: np.ndarray, sigma: tuple[float, float]) -> list[TrackBlock]:
        return list(self.each_block(z, sigma))

    def each_block(self, z: np.ndarray, sigma: tuple[float, float]) -> Iterator[TrackBlock]:
        """The blocks one at a time: what only sums them (`normal_equations`: a bound, an
        information) holds one track's Jacobian, not all of them."""
        for i in range(len(self.tracks)):
            yield self.block(i, z, sigma)

    def block(self, i: int, z: np.ndarray, sigma: tuple[float, float]) -> TrackBlock:
        """Track i's scaled residuals and Jacobian at z."""
        params, delta, poses = self.unpack(z)
        marker = self.marker_of(z)
        ms = self.marker_slice
        t = self.tracks[i]
        g = self._grid(i, delta)
        x, y, th = self._dead_reckon(i, g, params, poses[i], delta)
        n = len(t)
        c = g.cam
        tc = th[c]
        jx, jy, jt = param_jacobian(g, params, th)
        xc, yc, thc = marker_point(x[c], y[c], tc, marker)
        ng = self.n_global
        J = np.zeros((self.rows * n, ng + 3), dtype=JACOBIAN_DTYPE)
        if self.marker:
            # The offset turns with the heading: d(offset vector)/d theta = (-(y_c - y), x_c - x).
            jx -= (yc - y[c])[:, None] * jt
            jy += (xc - x[c])[:, None] * jt
            cs, sn = np.cos(tc), np.sin(tc)
            J[:n, ms.start], J[n : 2 * n, ms.start] = cs, sn
            J[:n, ms.start + 1], J[n : 2 * n, ms.start + 1] = -sn, cs
            if self.heading:
                J[2 * n :, ms.start + 2] = 1.0
        J[:n, :3], J[n : 2 * n, :3] = jx, jy
        if self.offset:
            vx, vy, w = _point_velocity(g, params, tc, marker)
            J[:n, 3], J[n : 2 * n, 3] = -vx, -vy
            if self.heading:
                J[2 * n :, 3] = -w
        x0, y0, _ = poses[i]
        J[:n, ng] = 1.0
        J[n : 2 * n, ng + 1] = 1.0
        J[:n, ng + 2] = -(yc - y0)
        J[n : 2 * n, ng + 2] = xc - x0
        parts = [(t.x - xc) / sigma[0], (t.y - yc) / sigma[0]]
        if self.heading:
            J[2 * n :, :3] = jt
            J[2 * n :, ng + 2] = 1.0
            parts.append(wrap_angle(t.theta - thc) / sigma[1])
        r = np.concatenate(parts)
        # Residuals are camera minus model: their derivative is minus the model's.
        J[: 2 * n] /= -sigma[0]
        J[2 * n :] /= -sigma[1]
        return TrackBlock(r, J, ng, t.t)


def _point_velocity(
    g: Grid, params: Params, th: np.ndarray, marker: Marker
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity (x, y, heading) of the camera's point at the camera samples: the axle's, plus the offset's
    turn."""
    rr, rl, b = params.r_right, params.r_left, params.wheelbase
    v = 0.5 * (rr * g.rate_r + rl * g.rate_l)
    w = (rr * g.rate_r - rl * g.rate_l) / b
    c, s = np.cos(th), np.sin(th)
    f, lt, _ = marker
    return v * c - w * (s * f + c * lt), v * s + w * (c * f - s * lt), w


@dataclass
class Normal:
    """Normal equations of the stacked blocks, reduced to the global parameters (Schur complement)."""

    S: np.ndarray  # reduced information of the global parameters
    rhs: np.ndarray  # reduced gradient
    Hgp: list[np.ndarray]
    Hpp_inv: list[np.ndarray]
    gp: list[np.ndarray]
    # Each block's own J' W J and J' W r (undamped): what a column added later, or other weights, need.
    H: list[np.ndarray] = field(default_factory=list)
    g: list[np.ndarray] = field(default_factory=list)

    def step(self, lam: float = 0.0) -> tuple[np.ndarray, list[np.ndarray]]:
        """Gauss-Newton (lam = 0) or damped step: global part, then each track's pose part."""
        d = np.sqrt(np.clip(np.diag(self.S), 1e-300, None))
        Ss = self.S / np.outer(d, d) + lam * np.eye(self.S.shape[0])
        dg = -np.linalg.solve(Ss, self.rhs / d) / d
        return dg, self.back(dg)

    def back(self, dg: np.ndarray) -> list[np.ndarray]:
        """Each track's pose step for the global step `dg` (back-substitution)."""
        parts = zip(self.Hpp_inv, self.gp, self.Hgp, strict=True)
        return [-Hinv @ (g + Hgp.T @ dg) for Hinv, g, Hgp in parts]

    def split(self, shared: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(S_ss, S_sn, S_nn, rhs_s, rhs_n): the first `shared` global parameters against the others
        (a pooled fit shares the radii and wheelbase; each session keeps its own marker and offset)."""
        k = shared
        return self.S[:k, :k], self.S[:k, k:], self.S[k:, k:], self.rhs[:k], self.rhs[k:]


CHUNK_ROWS = 1 << 12  # rows per pass: the weighted rows (300 kB at 9 columns) stay in cache (twice 1 << 16)


def _moments(J: np.ndarray, r: np.ndarray, w: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """J' W J and J' W r, summed over chunks of rows (an hour's J is 200 000 x 6; a day's, 3 M)."""
    m = J.shape[1]
    H = np.zeros((m, m))
    g = np.zeros(m)
    for a in range(0, J.shape[0], CHUNK_ROWS):
        Jc = J[a : a + CHUNK_ROWS].astype(float)  # single-precision rows, summed in double
        WJ = Jc if w is None else Jc * w[a : a + CHUNK_ROWS, None]
        H += WJ.T @ Jc
        g += WJ.T @ r[a : a + CHUNK_ROWS]
    return H, g


def normal_equations(
    blocks: Iterable[TrackBlock], weights: list[np.ndarray] | None = None, lam: float = 0.0
) -> Normal:
    """Schur-reduced normal equations; `lam` damps the pose blocks (Levenberg) before the reduction.
    `blocks` may be `TrajectoryModel.each_block`: each is let go once summed."""
    Hs, gs, ng = [], [], 0
    for k, b in enumerate(blocks):
        H, g = _moments(b.J, b.r, None if weights is None else weights[k])
        Hs.append(H)
        gs.append(g)
        ng = b.n_global
    return reduce_blocks(Hs, gs, ng, lam)


def reduce_blocks(Hs: list[np.ndarray], gs: list[np.ndarray], ng: int, lam: float = 0.0) -> Normal:
    """The Schur reduction of each block's J' W J and J' W r to the `ng` global parameters."""
    S = np.zeros((ng, ng))
    rhs = np.zeros(ng)
    Hgp_all, Hinv_all, gp_all = [], [], []
    for H, g in zip(Hs, gs, strict=True):
        Hgg, Hgp, Hpp = H[:ng, :ng], H[:ng, ng:], H[ng:, ng:]
        if lam:
            Hpp = Hpp + lam * np.diag(np.diag(Hpp))
        gg, gp = g[:ng], g[ng:]
        Hinv = np.linalg.inv(Hpp)
        S += Hgg - Hgp @ Hinv @ Hgp.T
        rhs += gg - Hgp @ Hinv @ gp
        Hgp_all.append(Hgp)
        Hinv_all.append(Hinv)
        gp_all.append(gp)
    return Normal(S, rhs, Hgp_all, Hinv_all, gp_all, list(Hs), list(gs))


def unweighted(normal: Normal, blocks: list[TrackBlock], weights: list[np.ndarray]) -> Normal:
    """The normal equations without the robust weights, from the weighted ones: only the rows a
    weight turned down are added back (a few in a thousand), not the whole J' J again."""
    Hs, gs = [], []
    for H, g, b, w in zip(normal.H, normal.g, blocks, weights, strict=True):
        rows = np.flatnonzero(w < 1.0)
        if rows.size:
            J = b.J[rows]
            dJ = J * (1.0 - w[rows])[:, None]
            H, g = H + dJ.T @ J, g + dJ.T @ b.r[rows]
        Hs.append(H)
        gs.append(g)
    return reduce_blocks(Hs, gs, blocks[0].n_global)


def with_column(
    normal: Normal,
    blocks: list[TrackBlock],
    weights: Iterable[np.ndarray],
    columns: Iterable[np.ndarray],
    at: int,
) -> Normal:
    """The normal equations with one more global column (`columns`: one per block) inserted at `at`,
    from the ones without it: J' W c, c' W c and c' W r are matrix-vector products, not a new J' W J.
    The weights and columns may come one block at a time (`TrajectoryModel.offset_columns`)."""
    Hs, gs = [], []
    for H, g, b, w, c in zip(normal.H, normal.g, blocks, weights, columns, strict=True):
        wc = w * c
        jc = b.J.T @ wc
        Hn = np.insert(np.insert(H, at, jc, axis=0), at, np.insert(jc, at, float(c @ wc)), axis=1)
        Hs.append(Hn)
        gs.append(np.insert(g, at, float(wc @ b.r)))
    return reduce_blocks(Hs, gs, blocks[0].n_global + 1)
