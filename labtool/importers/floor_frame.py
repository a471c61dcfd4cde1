"""The floor frame of a pose stream, found from the data: planar poses of a robot on a tilted floor.

A motion-capture system reports the rigid body's 3-D pose in its own frame. That frame is
rarely level (a ground plane calibrated a few degrees off, a frame whose height axis is y, as
OptiTrack's default is) and the rigid body is rarely defined square to the robot (markers
stuck on by hand, the body created while the robot stood on a cable). Refusing such a stream
loses real data; taking its yaw as the heading is wrong by the tilts.

The robot drives on the floor, so the floor is the plane its positions lie in: a total
least-squares fit (the SVD of the centred positions) gives the plane's normal, which is the
floor's up. The rigid body is fixed to the robot, so the floor's up seen from the body is one
constant direction: its mean over the stream is the robot's up axis in the body's frame, and
its angle from the body's own nearest axis is the body's tilt on the robot. The robot's
forward axis is the in-plane body axis along which the robot travels (of the four candidates,
the one the speed-weighted motion follows best), made square to the robot's up. The heading is
that forward axis seen in the floor plane. What is left -- the yaw between the body's axis and
the robot's true forward direction, a few degrees -- is the marker yaw that the estimators
already fit with the marker's offset (docs/estimation.md, "The marker's pose on the robot").

`level` is the one entry point. It refuses, with a `BadInput`, only what cannot be a robot on
a floor: positions far off any plane, and a body whose tilt changes with time (the stream of
another body, or a robot that climbs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labtool.errors import BadInput

AXES = "xyz"

# Heights off the fitted plane, in metres rms, that a robot on a floor keeps: a lab floor is
# flat to a centimetre or two over a room and a rigid body on a robot keeps its height to within
# the suspension's travel. Beyond this the stream is not a robot driving on a floor (a hand-held
# body, a drone, the wrong rigid body).
MAX_PLANE_RMS = 0.025
# A single sample this far off the plane (and beyond 6 robust standard deviations of the heights)
# is a wild frame (a reflection, another body's marker): rejected, not fitted.
OFF_PLANE_OUTLIER = 0.05
OUTLIER_SIGMAS = 6.0
# The plane is taken from the positions only where the path spans it: its second principal
# extent (rms) at least MIN_PLANE_WIDTH, and wide enough beside the heights' scatter that the
# normal is known to PLANE_DOUBT. A straight run (or a robot standing still) leaves the tilt about
# the line unknown: the floor's up then comes from the body's mean up axis.
MIN_PLANE_WIDTH = 0.10
PLANE_DOUBT = math.radians(1.0)
# The body's tilt against the floor's up may wander this much from its mean before a sample is
# a glitch (a tracker that flips the body's orientation for a frame): a robot rocks on its
# suspension by a degree or two when it brakes or turns. Glitches are rejected; more than
# MAX_WANDER_FRACTION of them is a body whose tilt changes with time, which no floor and rigid
# mount give.
MAX_TILT_WANDER = math.radians(4.0)
MAX_WANDER_FRACTION = 0.01
# Above this share the largest outlier count is a stream that is not a floor at all.
MAX_OFF_PLANE_FRACTION = 0.01
# Travel (m) along which the forward axis is judged; over a shorter window the camera's noise
# would point the motion anywhere. Less total travel than MIN_TRAVEL: the axis is taken by
# convention (the first body axis after the up axis, x for a z-up body).
TRAVEL_WINDOW = 0.5  # s
MIN_TRAVEL = 0.05


@dataclass(frozen=True)
class LevelledPoses:
    """Planar poses in the fitted floor plane, and what was found about the frame and the body."""

    x: np.ndarray  # m, in the floor plane; NaN where not ok
    y: np.ndarray
    theta: np.ndarray  # rad, unwrapped over the ok samples
    ok: np.ndarray  # bool: the sample is a pose of the robot on the floor
    up: str  # the frame's height axis: "x", "y" or "z"
    up_given: bool  # forced by the caller (`--up`), not found from the data
    frame_tilt_deg: float  # the floor's normal from the frame's up axis
    body_tilt_deg: float | None  # the robot's up from the body's nearest axis; None if not measurable
    body_up: str  # the body axis nearest the robot's up, e.g. "+y"
    forward: str  # the body axis taken as the robot's forward, e.g. "+x"
    plane_from: str  # "positions" or "body" (a path too narrow to fix the plane)
    plane_rms: float  # m: heights of the ok samples off the plane
    tilt_wander_deg: float  # 95th percentile of the body tilt's change from its mean
    off_plane_rejected: int
    tilt_rejected: int
    invalid: int  # non-finite numbers or a zero quaternion
    notes: list[str] = field(default_factory=list)

    def as_source(self) -> dict[str, object]:
        """The manifest's `source.floor_frame` (docs/session-format.md)."""
        return {
            "up": self.up,
            "up_given": self.up_given,
            "frame_tilt_deg": round(self.frame_tilt_deg, 3),
            "body_tilt_deg": None if self.body_tilt_deg is None else round(self.body_tilt_deg, 3),
            "body_up_axis": self.body_up,
            "forward_axis": self.forward,
            "plane_from": self.plane_from,
            "plane_rms_m": round(self.plane_rms, 6),
            "tilt_wander_deg": round(self.tilt_wander_deg, 3),
            "poses_off_plane_rejected": self.off_plane_rejected,
            "poses_tilt_rejected": self.tilt_rejected,
            "notes": list(self.notes),
        }


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) body-to-frame rotations of unit quaternions (n, 4) in x, y, z, w order."""
    x, y, z, w = q.T
    out = np.empty((q.shape[0], 3, 3))
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - w * z)
    out[:, 0, 2] = 2 * (x * z + w * y)
    out[:, 1, 0] = 2 * (x * y + w * z)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - w * x)
    out[:, 2, 0] = 2 * (x * z - w * y)
    out[:, 2, 1] = 2 * (y * z + w * x)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def _axis_name(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] >= 0 else "-") + AXES[k]


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (rad) between unit vectors, rows against rows or against one vector."""
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


@dataclass(frozen=True)
class _Plane:
    normal: np.ndarray  # unit, up to sign
    inliers: np.ndarray  # bool over the valid samples
    rms: float
    width: float  # rms extent along the second principal direction
    length: float  # rms extent along the first
    along: np.ndarray  # the first principal direction


def _principal(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroid, rms extents in decreasing order, their directions as rows) of points (n, 3).

    The eigenvectors of the 3x3 scatter matrix are the SVD's right singular vectors, at a
    fraction of its cost on an hour of poses.
    """
    c = p.mean(axis=0)
    d = p - c
    values, vectors = np.linalg.eigh(d.T @ d / len(p))
    order = np.argsort(values)[::-1]
    return c, np.sqrt(np.clip(values[order], 0.0, None)), vectors[:, order].T


def _fit_plane(p: np.ndarray) -> _Plane:
    """Total least squares, once more without the wild frames the first fit shows."""
    inliers = np.ones(len(p), dtype=bool)
    for _ in range(2):
        c, _, axes = _principal(p[inliers])
        h = (p - c) @ axes[2]
        mid = float(np.median(h[inliers]))
        mad = 1.4826 * float(np.median(np.abs(h[inliers] - mid)))
        inliers = np.abs(h - mid) <= max(OFF_PLANE_OUTLIER, OUTLIER_SIGMAS * mad)
    _, extent, axes = _principal(p[inliers])
    return _Plane(axes[2], inliers, float(extent[2]), float(extent[1]), float(extent[0]), axes[0])


def level(
    t: np.ndarray,
    positions: np.ndarray,
    quaternions: np.ndarray,
    up: str | None = None,
    *,
    name: str = "the poses",
) -> LevelledPoses:
    """Planar poses (x, y, unwrapped heading) of a robot driving on a floor, in the fitted floor plane.

    `t` (s, increasing), `positions` (n, 3) in metres and `quaternions` (n, 4) x, y, z, w are the
    body's poses in the frame of the motion-capture system. `up` forces the frame's height axis
    ("x", "y" or "z"); otherwise the axis nearest the fitted floor normal is taken (z-up and y-up
    frames alike). Samples with a non-finite number or a zero quaternion are not ok
    (`invalid`); so are wild frames off the plane and frames whose body tilt is off the stream's
    (`off_plane_rejected`, `tilt_rejected`). `name` names the stream in errors.

    The floor-plane axes are the frame's first other axis and up x it (z up: x, y; y up: x, -z;
    x up: y, z), so a level z-up frame gives its own x, y and yaw back. BadInput when the
    positions lie far off any plane, when the body's tilt changes with time, or when `up`
    contradicts the data.
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(positions, dtype=float)
    q = np.asarray(quaternions, dtype=float)
    n_all = t.size
    if up is not None and up not in AXES:
        raise BadInput(f"--up {up!r}: choose x, y or z (the motion-capture frame's height axis)")
    norm = np.linalg.norm(q, axis=1) if n_all else np.zeros(0)
    valid = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(q), axis=1) & (norm > 1e-9)
    nan = np.full(n_all, np.nan)
    idx = np.flatnonzero(valid)
    if idx.size < 3:
        raise BadInput(f"{name}: {idx.size} valid pose(s); a calibration needs the robot's pose throughout")
    pv = p[idx]
    rot = rotation_matrices(q[idx] / norm[idx, None])
    notes: list[str] = []

    plane = _fit_plane(pv)
    spans = plane.width >= MIN_PLANE_WIDTH and plane.rms <= plane.width * math.tan(PLANE_DOUBT)
    if spans:
        k = AXES.index(up) if up is not None else int(np.argmax(np.abs(plane.normal)))
        normal = plane.normal * (1.0 if plane.normal[k] >= 0 else -1.0)
        if up is not None and math.degrees(math.acos(min(1.0, normal[k]))) > 45.0:
            raise BadInput(
                f"--up {up}: the floor fitted to {name} is {math.degrees(math.acos(normal[k])):.0f}° from "
                f"{up} (nearest is {AXES[int(np.argmax(np.abs(plane.normal)))]}); leave --up out or give "
                "the frame's height axis"
            )
        # The floor's up seen from the body: one direction for a body fixed to the robot.
        in_body = np.einsum("nji,j->ni", rot, normal)
        robot_up = in_body[plane.inliers].mean(axis=0)
        robot_up /= np.linalg.norm(robot_up)
        body_up = _axis_name(robot_up)
        plane_from = "positions"
    else:
        # The path is too narrow to fix the plane: the floor's up is the body's mean up axis.
        k = AXES.index(up) if up is not None else int(np.argmax(np.abs(plane.normal)))
        axis_means = rot.mean(axis=0)  # column j: the mean direction of body axis j in the frame
        j = int(np.argmax(np.abs(axis_means[k, :])))
        sign = 1.0 if axis_means[k, j] >= 0 else -1.0
        normal = sign * axis_means[:, j]
        if plane.length >= MIN_PLANE_WIDTH:  # a straight run lies in the floor: square the normal to it
            normal = normal - (normal @ plane.along) * plane.along
        normal /= np.linalg.norm(normal)
        body_up = ("+" if sign > 0 else "-") + AXES[j]
        in_body = np.einsum("nji,j->ni", rot, normal)
        robot_up = in_body.mean(axis=0)
        robot_up /= np.linalg.norm(robot_up)
        plane_from = "body"
        notes.append(
            f"the path spans {plane.width * 100:.1f} cm rms across its main direction, too little to fit the "
            f"floor plane to: the floor's up is the body's mean {body_up} axis (square to the path)"
            + ("" if up is not None else f", nearest the frame's {AXES[k]} (give --up if that is wrong)")
            + ", and the body's tilt on the robot is taken as zero"
        )
    up_axis = AXES[k]
    frame_tilt = math.degrees(math.acos(min(1.0, float(normal[k]))))

    # Heights off the plane (through the inliers' centroid).
    heights = (pv - pv[plane.inliers].mean(axis=0)) @ normal
    off_plane = ~plane.inliers if spans else np.zeros(idx.size, dtype=bool)
    wander = _angle(in_body, robot_up)
    tilted = (wander > MAX_TILT_WANDER) & ~off_plane
    good = ~off_plane & ~tilted
    n_valid = idx.size
    if off_plane.sum() > MAX_OFF_PLANE_FRACTION * n_valid:
        raise BadInput(
            f"{name}: {100 * off_plane.mean():.0f} % of the positions lie more than "
            f"{OFF_PLANE_OUTLIER * 100:.0f} cm off the plane of the rest: these are not the poses of a robot "
            "on a floor (check the rigid body or the topic)"
        )
    if tilted.sum() > MAX_WANDER_FRACTION * n_valid:
        p95 = math.degrees(float(np.percentile(wander, 95)))
        raise BadInput(
            f"{name}: the body's tilt against the floor changes with time ({100 * tilted.mean():.0f} % of "
            f"the poses are more than {math.degrees(MAX_TILT_WANDER):.0f}° off its mean, 95th percentile "
            f"{p95:.1f}°): a rigid body fixed to a robot on a floor keeps its tilt (check the rigid body, "
            "or --up)"
        )
    rms = float(np.sqrt(np.mean(heights[good] ** 2))) if spans else float(np.std(heights[good]))
    if rms > MAX_PLANE_RMS:
        raise BadInput(
            f"{name}: the positions lie {rms * 100:.1f} cm rms off the best plane (a robot on a floor "
            f"keeps within {MAX_PLANE_RMS * 100:.1f} cm): these are not the poses of a robot driving on a "
            "floor (check the rigid body or the topic)"
        )

    # Floor axes: the frame's first axis other than the height axis, laid into the plane, then up x it.
    e1 = np.eye(3)[0 if k != 0 else 1]
    e1 = e1 - (e1 @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    px, py = pv @ e1, pv @ e2

    forward, heading = _forward_axis(t[idx], px, py, rot, robot_up, e1, e2, good, k_up=body_up)
    body_tilt = None
    if plane_from == "positions":
        body_tilt = math.degrees(float(_angle(robot_up, _unit(body_up))))
    theta = nan.copy()
    ok = np.zeros(n_all, dtype=bool)
    ok[idx[good]] = True
    theta[idx[good]] = np.unwrap(heading[good])
    x, y = nan.copy(), nan.copy()
    x[idx[good]], y[idx[good]] = px[good], py[good]
    return LevelledPoses(
        x=x,
        y=y,
        theta=theta,
        ok=ok,
        up=up_axis,
        up_given=up is not None,
        frame_tilt_deg=frame_tilt,
        body_tilt_deg=body_tilt,
        body_up=body_up,
        forward=forward,
        plane_from=plane_from,
        plane_rms=rms,
        tilt_wander_deg=math.degrees(float(np.percentile(wander[good], 95))) if good.any() else 0.0,
        off_plane_rejected=int(off_plane.sum()),
        tilt_rejected=int(tilted.sum()),
        invalid=int(n_all - n_valid),
        notes=notes,
    )


def _unit(axis: str) -> np.ndarray:
    v = np.zeros(3)
    v[AXES.index(axis[1])] = 1.0 if axis[0] == "+" else -1.0
    return v


def _forward_axis(
    t: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    rot: np.ndarray,
    robot_up: np.ndarray,
    e1: np.ndarray,
    e2: np.ndarray,
    good: np.ndarray,
    k_up: str,
) -> tuple[str, np.ndarray]:
    """The body axis the robot travels along (made square to its up), and the heading of every sample.

    A differential drive moves along its forward axis: of the two body axes that lie in the floor
    and their opposites, the forward one is that whose heading the displacements over
    TRAVEL_WINDOW follow best, weighted by their length (spins, which move the body's point
    sideways by its offset from the axle, weigh little). A robot that mostly backs up would be
    taken as facing the other way; the estimators' wiring check says so (docs/estimation.md).
    """
    up_index = AXES.index(k_up[1])
    others = [j for j in range(3) if j != up_index]
    directions = []  # (cos, sin) of each candidate's heading, per sample
    for j in others:
        f = np.eye(3)[j] - robot_up[j] * robot_up  # the body axis made square to the robot's up
        f /= np.linalg.norm(f)
        world = np.einsum("nij,j->ni", rot, f)
        c, s = world @ e1, world @ e2
        norm = np.hypot(c, s)
        directions.append((c / norm, s / norm))
    tg, xg, yg = t[good], px[good], py[good]
    ahead = np.searchsorted(tg, tg + TRAVEL_WINDOW)
    has = ahead < tg.size
    a, b = np.flatnonzero(has), ahead[has]
    dx, dy = xg[b] - xg[a], yg[b] - yg[a]
    scores = []
    for c, s in directions:
        cg, sg = c[good], s[good]
        mc, ms = cg[a] + cg[b], sg[a] + sg[b]  # the mean heading of the two ends, unnormalised
        scores.append(float(np.sum((dx * mc + dy * ms) / np.maximum(np.hypot(mc, ms), 1e-12))))
    if float(np.hypot(dx, dy).sum()) < MIN_TRAVEL:
        # Too little motion to tell: the first body axis after the up axis, cyclically (x for z up).
        best, sign = others.index((up_index + 1) % 3), 1.0
    else:
        best = int(np.argmax(np.abs(scores)))
        sign = 1.0 if scores[best] >= 0 else -1.0
    c, s = directions[best]
    heading = np.arctan2(sign * s, sign * c)
    return ("+" if sign > 0 else "-") + AXES[others[best]], heading
