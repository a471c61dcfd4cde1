"""The overhead camera: intrinsics, lens distortion and floor pose, and pixel <-> floor mapping.

Pixels are mapped to the horizontal plane *at the marker's height*, not to the
floor: with the camera 2 m up and LEDs a few centimetres high, a z = 0 mapping
is off by centimetres towards the image edges (docs/background/vision.md). The lens is
inverted iteratively to convergence, since OpenCV's default of 5 fixed
iterations leaves a visible error in the image corners for k1 around -0.2.

The file format is `camera.json` of docs/session-format.md; `PaperCamera` is
the parameterisation of Antonelli & Chiaverini (one radial term k_r, focal
lengths, principal point, camera position and roll/pitch/yaw), for fitting and
reporting in the paper's terms.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from labtool.errors import BadInput, WriteFailed
from labtool.files.reading import read_text
from labtool.files.writing import write_atomic

FORMAT = "labtool-camera"
VERSION = 1
MODELS = ("paper", "full")
MAX_FILE_BYTES = 1 << 20  # a camera.json is about 1 kB; anything this large is something else
_KNOWN_KEYS = {
    "format", "version", "image_size", "K", "dist", "model", "R", "t",
    "marker_height", "rms_px", "floor_error_m", "scale_std",
}
# The optional numbers of camera.json; `scale_std` is the floor frame's relative metric-scale
# uncertainty (labtool/vision/floor_scale.py), which the estimates carry (docs/estimation.md).
_OPTIONAL = ("marker_height", "rms_px", "floor_error_m", "scale_std")
# Undistortion: iterate until the reprojection error is below 1e-9 px (at most 50 steps).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)


@dataclass
class CameraModel:
    """A calibrated camera; `R`, `t` (floor to camera) are None before the floor step."""

    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    model: str = "full"
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    marker_height: float | None = None
    rms_px: float | None = None
    floor_error_m: float | None = None
    scale_std: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if self.dist.size == 0:
            self.dist = np.zeros(5)
        if self.R is not None:
            self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        if self.t is not None:
            self.t = np.asarray(self.t, dtype=np.float64).reshape(3)

    # -- geometry --------------------------------------------------------------------------
    @property
    def has_floor(self) -> bool:
        return self.R is not None and self.t is not None

    def _floor_pose(self) -> tuple[np.ndarray, np.ndarray]:
        if self.R is None or self.t is None:
            raise BadInput(
                "the camera has no floor calibration yet: run 'labtool camera floor' first."
            )
        return self.R, self.t

    def camera_centre(self) -> np.ndarray:
        """The camera's optical centre in floor coordinates (metres)."""
        R, t = self._floor_pose()
        return -R.T @ t

    def project(self, points: np.ndarray) -> np.ndarray:
        """Floor-frame points (N,3) to pixels (N,2)."""
        R, t = self._floor_pose()
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        rvec, _ = cv2.Rodrigues(R)
        uv, _ = cv2.projectPoints(pts, rvec, t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def project_at_height(self, xy: np.ndarray, height: float) -> np.ndarray:
        """Floor positions (N,2) on the plane z = height, to pixels (N,2)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return self.project(np.column_stack([xy, np.full(len(xy), float(height))]))

    def normalised(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N,2) to undistorted normalised image coordinates (N,2), iterated to convergence."""
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
            out = cv2.undistortPointsIter(pts, self.K, self.dist, None, None, _UNDISTORT_CRITERIA)
        else:  # OpenCV 5.x takes the criteria in undistortPoints itself
            out = cv2.undistortPoints(pts, self.K, self.dist, criteria=_UNDISTORT_CRITERIA)
        return np.asarray(out).reshape(-1, 2)

    def pixels_to_plane(self, uv: np.ndarray, height: float = 0.0) -> np.ndarray:
        """Pixels (N,2) to floor positions (N,2) on the horizontal plane z = height.

        Rays parallel to the plane, or meeting it behind the camera, give NaN.
        """
        R, t = self._floor_pose()
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        out = np.full((len(uv), 2), np.nan)
        finite = np.all(np.isfinite(uv), axis=1)
        if not np.any(finite):
            return out
        xy = self.normalised(uv[finite])
        rays_c = np.column_stack([xy, np.ones(len(xy))])
        rays_w = rays_c @ R  # R.T @ ray, row-wise
        centre = -R.T @ t
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (float(height) - centre[2]) / rays_w[:, 2]
        good = np.isfinite(s) & (s > 0)
        pts = centre[None, :2] + s[:, None] * rays_w[:, :2]
        pts[~good] = np.nan
        out[finite] = pts
        return out

    def with_floor(
        self,
        R: np.ndarray,
        t: np.ndarray,
        *,
        floor_error_m: float | None = None,
        marker_height: float | None = None,
    ) -> CameraModel:
        """A copy with a floor pose (and, when given, its floor error and marker height); the old floor's
        scale uncertainty is not carried over (labtool/vision/floor_scale.py sets the new one's)."""
        return replace(
            self,
            scale_std=None,
            R=np.asarray(R, dtype=np.float64).reshape(3, 3),
            t=np.asarray(t, dtype=np.float64).reshape(3),
            floor_error_m=floor_error_m if floor_error_m is not None else self.floor_error_m,
            marker_height=marker_height if marker_height is not None else self.marker_height,
            extra=dict(self.extra),
        )

    # -- paper parameterisation --------------------------------------------------------------
    def to_paper(self) -> PaperCamera:
        """The paper's 11 parameters; only for a camera with k1 as its only distortion term."""
        R, _ = self._floor_pose()
        if np.any(np.abs(self.dist[1:]) > 0) or abs(self.K[0, 1]) > 0:
            raise BadInput(
                "this camera uses OpenCV's full model (k2, p1, p2, k3 or skew are not zero), "
                "which the paper's one-term model cannot represent: calibrate with --model paper."
            )
        roll, pitch, yaw = _angles_from_rotation(R)
        return PaperCamera(
            k_r=float(self.dist[0]),
            f=(float(self.K[0, 0]), float(self.K[1, 1])),
            c=(float(self.K[0, 2]), float(self.K[1, 2])),
            position=tuple(float(v) for v in self.camera_centre()),  # type: ignore[arg-type]
            roll=roll,
            pitch=pitch,
            yaw=yaw,
        )

    @classmethod
    def from_paper(
        cls, p: PaperCamera, image_size: tuple[int, int], **kwargs: Any
    ) -> CameraModel:
        R = rotation_from_angles(p.roll, p.pitch, p.yaw)
        K = np.array([[p.f[0], 0.0, p.c[0]], [0.0, p.f[1], p.c[1]], [0.0, 0.0, 1.0]])
        t = -R @ np.asarray(p.position, dtype=np.float64)
        return cls(image_size=image_size, K=K, dist=np.array([p.k_r, 0, 0, 0, 0.0]),
                   model="paper", R=R, t=t, **kwargs)

    # -- camera.json -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(self.extra)
        d.update(
            {
                "format": FORMAT,
                "version": VERSION,
                "image_size": [int(self.image_size[0]), int(self.image_size[1])],
                "K": _plain(self.K),
                "dist": _plain(self.dist),
                "model": self.model,
            }
        )
        if self.has_floor:
            d["R"] = _plain(self.R)
            d["t"] = _plain(self.t)
        for key in _OPTIONAL:
            value = getattr(self, key)
            if value is not None:
                d[key] = float(value)
        return d

    @classmethod
    def from_dict(cls, d: Any, source: str = "camera.json") -> CameraModel:
        if not isinstance(d, dict):
            raise BadInput(f"{source}: not a camera file (expected a JSON object).")
        if d.get("format") != FORMAT:
            raise BadInput(f"{source}: not a camera file ('format' must be \"{FORMAT}\").")
        if d.get("version") != VERSION:
            raise BadInput(
                f"{source}: camera file version {d.get('version')!r} is not supported "
                f"(this labtool reads version {VERSION}); update labtool or re-calibrate."
            )
        size = _matrix(d, "image_size", (2,), source)
        if np.any(size <= 0) or np.any(size != np.round(size)):
            raise BadInput(f"{source}: 'image_size' must be two positive integers [width, height].")
        K = _matrix(d, "K", (3, 3), source)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
            raise BadInput(f"{source}: 'K' is not a camera matrix [[fx,0,cx],[0,fy,cy],[0,0,1]].")
        dist = np.asarray(_matrix(d, "dist", None, source), dtype=np.float64).ravel()
        if dist.size == 4:  # OpenCV's shortest form: k3 = 0
            dist = np.append(dist, 0.0)
        if dist.size != 5:
            raise BadInput(f"{source}: 'dist' must have 5 numbers (k1, k2, p1, p2, k3).")
        model = d.get("model", "full")
        if model not in MODELS:
            raise BadInput(f"{source}: 'model' must be \"paper\" or \"full\", not {model!r}.")
        if model == "paper" and np.any(dist[1:] != 0):
            raise BadInput(f"{source}: a \"paper\" camera has k1 as its only distortion term.")
        R = t = None
        if ("R" in d) != ("t" in d):
            raise BadInput(f"{source}: 'R' and 't' (the floor pose) must be given together.")
        if "R" in d:
            R = _matrix(d, "R", (3, 3), source)
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
                raise BadInput(f"{source}: 'R' is not a rotation matrix.")
            t = _matrix(d, "t", (3,), source)
        opt = {key: _optional_float(d, key, source) for key in _OPTIONAL}
        if opt["scale_std"] is not None and not 0 <= opt["scale_std"] < 0.1:
            raise BadInput(
                f"{source}: 'scale_std' is a fraction of the scale (e.g. 0.001), not {opt['scale_std']:g}."
            )
        extra = {k: v for k, v in d.items() if k not in _KNOWN_KEYS}
        return cls(
            image_size=(int(size[0]), int(size[1])), K=K, dist=dist, model=model, R=R, t=t,
            extra=extra, **opt,
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write camera.json atomically (a temporary file renamed over the old one, never through a link)."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2) + "\n"
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WriteFailed(f"cannot write {path}: {exc.strerror or exc}.") from None
        write_atomic(path, text)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CameraModel:
        """A camera.json: one sentence (`BadInput`) for anything that is not one -- an image, a folder,
        a FIFO (refused without blocking), a missing or a huge file."""
        path = Path(path)
        text = read_text(path, limit=MAX_FILE_BYTES, what="camera file (camera.json)")
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BadInput(
                f"{path}: not a camera file: not valid JSON (line {exc.lineno}): {exc.msg}."
            ) from None
        except RecursionError:
            raise BadInput(f"{path}: not a camera file: nested too deeply to be one.") from None
        return cls.from_dict(data, str(path))


@dataclass(frozen=True)
class PaperCamera:
    """Antonelli & Chiaverini's 11 camera parameters.

    `position` is the camera centre in the floor frame (its z is the camera
    height). roll = pitch = yaw = 0 is a camera looking straight down with
    image x along floor x and image y along floor -y; the camera-to-floor
    rotation is Rz(yaw) Ry(pitch) Rx(roll) diag(1, -1, -1).
    """

    k_r: float
    f: tuple[float, float]
    c: tuple[float, float]
    position: tuple[float, float, float]
    roll: float
    pitch: float
    yaw: float

    NAMES = ("k_r", "fx", "fy", "cx", "cy", "x", "y", "z", "roll", "pitch", "yaw")

    def as_vector(self) -> np.ndarray:
        return np.array([self.k_r, *self.f, *self.c, *self.position, self.roll, self.pitch, self.yaw])

    @classmethod
    def from_vector(cls, v: np.ndarray) -> PaperCamera:
        v = [float(x) for x in np.asarray(v).ravel()]
        return cls(v[0], (v[1], v[2]), (v[3], v[4]), (v[5], v[6], v[7]), v[8], v[9], v[10])


_DOWN = np.diag([1.0, -1.0, -1.0])


def rotation_from_angles(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """World-to-camera rotation R for the paper's roll/pitch/yaw (see `PaperCamera`)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return (rz @ ry @ rx @ _DOWN).T


def _angles_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    m = R.T @ _DOWN  # = Rz Ry Rx
    pitch = math.asin(max(-1.0, min(1.0, -m[2, 0])))
    roll = math.atan2(m[2, 1], m[2, 2])
    yaw = math.atan2(m[1, 0], m[0, 0])
    return roll, pitch, yaw


def _plain(a: np.ndarray | None) -> Any:
    return np.asarray(a, dtype=float).tolist()


def _matrix(d: dict[str, Any], key: str, shape: tuple[int, ...] | None, source: str) -> np.ndarray:
    if key not in d:
        raise BadInput(f"{source}: missing '{key}'.")
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise BadInput(f"{source}: '{key}' must contain numbers only.") from exc
    if shape is not None and a.shape != shape:
        raise BadInput(f"{source}: '{key}' must have shape {list(shape)}, not {list(a.shape)}.")
    if not np.all(np.isfinite(a)):
        raise BadInput(f"{source}: '{key}' contains a non-finite number.")
    return a


def _optional_float(d: dict[str, Any], key: str, source: str) -> float | None:
    value = d.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise BadInput(f"{source}: '{key}' must be a number.")
    return float(value)
