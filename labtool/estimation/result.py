"""What an estimator returns, and how it is written to results.json (docs/cli.md).

Every method that yields physical parameters returns an `Estimate`: the
parameters, their full 3x3 covariance (the three are 0.96-0.99 correlated, so
standard deviations alone mislead), and diagnostics. The 4-parameter model is
not physical and has its own `FourParamEstimate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from labtool.estimation.stats import Z95, symmetric
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import PARAM_NAMES, Params

MARKER_NAMES = ("forward", "left", "yaw")


def jsonable(value: Any) -> Any:
    """numpy scalars and arrays to plain JSON values; non-finite numbers to None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def marker_cov(cov: np.ndarray) -> np.ndarray:
    """A fit's covariance of the marker's (forward, left, yaw); a point's (positions without a heading:
    two columns, forward and left) with the yaw's rows NaN, which `MarkerEstimate.point` reads: a point
    has no heading, so no yaw is estimated."""
    if cov.shape[0] == 3:
        return symmetric(cov)
    out = np.full((3, 3), np.nan)
    out[:2, :2] = symmetric(cov)
    return out


@dataclass
class MarkerEstimate:
    """The marker's pose on the robot as a method found it, or the one it assumed.

    `correction` is what the fit estimated: the camera's point relative to the axle as the
    tracker was configured (forward, left in the vehicle frame, metres; yaw, radians), zero
    when the configured marker is right. The marker's pose on the robot is the configured
    mount composed with it (`mount`). Without an estimate (`estimated` false) the method
    assumed the configured marker, and `note` says why.
    """

    configured: MarkerMount
    correction: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cov: np.ndarray | None = None  # 3x3 over the correction (forward, left, yaw)
    crlb: np.ndarray | None = None
    estimated: bool = False
    note: str = ""

    @property
    def mount(self) -> MarkerMount:
        """The configured mount moved by the correction: where the marker really sits."""
        df, dl, dyaw = self.correction
        c = self.configured
        cs, sn = math.cos(dyaw), math.sin(dyaw)
        forward = df + cs * c.forward - sn * c.left
        left = dl + sn * c.forward + cs * c.left
        yaw = math.remainder(c.yaw + dyaw, 2 * math.pi)
        return MarkerMount(c.separation, forward, left, yaw)

    def _mount_cov(self, cov: np.ndarray) -> np.ndarray:
        """The covariance of `mount`'s (forward, left, yaw) from that of the correction; a point's
        (positions without a heading: yaw NaN, not estimated) keeps its offsets' and no yaw."""
        if not np.isfinite(cov[2, 2]):
            out = np.full((3, 3), np.nan)
            out[:2, :2] = cov[:2, :2]
            return out
        _, _, dyaw = self.correction
        c = self.configured
        cs, sn = math.cos(dyaw), math.sin(dyaw)
        g = np.eye(3)
        g[0, 2] = -sn * c.forward - cs * c.left
        g[1, 2] = cs * c.forward - sn * c.left
        return g @ cov @ g.T

    @property
    def point(self) -> bool:
        """Whether what was estimated is a point (positions without a heading): no yaw was fitted."""
        return self.cov is not None and not np.isfinite(self.cov[2, 2])

    @property
    def std(self) -> np.ndarray | None:
        if self.cov is None:
            return None
        return np.sqrt(np.clip(np.diag(self._mount_cov(self.cov)), 0.0, None))

    def to_json(self) -> dict[str, Any]:
        m = self.mount if self.estimated else self.configured
        out: dict[str, Any] = {
            "estimated": self.estimated,
            "forward": m.forward,
            "left": m.left,
            "yaw": m.yaw,
            "std": None,
            "crlb": None,
            "configured": {k: v for k, v in self.configured.as_dict().items() if k != "separation"},
        }
        if self.estimated and self.cov is not None:
            out["std"] = dict(zip(MARKER_NAMES, self._std_list(self.cov), strict=True))
            out["correction"] = dict(zip(MARKER_NAMES, self.correction, strict=True))
            if self.point:  # positions without a heading: the fit found a point, which has no yaw
                out["yaw"] = None
        if self.estimated and self.crlb is not None:
            out["crlb"] = dict(zip(MARKER_NAMES, self._std_list(self.crlb), strict=True))
        if self.note:
            out["note"] = self.note
        return jsonable(out)

    def _std_list(self, cov: np.ndarray) -> list[float]:
        return np.sqrt(np.clip(np.diag(self._mount_cov(cov)), 0.0, None)).tolist()


@dataclass
class Estimate:
    """Physical parameters from one method, with their covariance."""

    method: str
    params: Params
    cov: np.ndarray
    diagnostics: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)  # method-specific top-level JSON fields
    # What the fit leaves for cheap refits on part of its data (ml: `ml.Refit`); never written out.
    refit: Any = field(default=None, repr=False, compare=False)
    # The marker's pose the method estimated, or assumed (methods that fit camera poses).
    marker: MarkerEstimate | None = None

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    @property
    def ci95(self) -> tuple[np.ndarray, np.ndarray]:
        values = self.params.as_array()
        return values - Z95 * self.std, values + Z95 * self.std

    def to_json(self, crlb_std: np.ndarray | None = None) -> dict[str, Any]:
        p = self.params
        lo, hi = self.ci95
        out: dict[str, Any] = {
            "r_right": p.r_right,
            "r_left": p.r_left,
            "wheelbase": p.wheelbase,
            "alpha_right": p.alpha_right,
            "alpha_left": p.alpha_left,
            "cov": self.cov.tolist(),
            "std": dict(zip(PARAM_NAMES, self.std.tolist(), strict=True)),
            "ci95": {n: [float(a), float(b)] for n, a, b in zip(PARAM_NAMES, lo, hi, strict=True)},
            "correlation": correlation(self.cov).tolist(),
        }
        if crlb_std is not None:
            out["crlb_ratio"] = {
                n: (float(s / c) if c > 0 else None)
                for n, s, c in zip(PARAM_NAMES, self.std, crlb_std, strict=True)
            }
        out.update(self.extra)
        if self.marker is not None:
            out["marker"] = self.marker.to_json()
        out["diagnostics"] = self.diagnostics
        return jsonable(out)


@dataclass
class FourParamEstimate:
    """The unconstrained C of [v, w] = C [wR, wL] (Antonelli, Chiaverini & Fusco 2005)."""

    c: np.ndarray  # 2x2
    cov: np.ndarray  # 4x4 over c11, c12, c21, c22
    diagnostics: dict[str, Any] = field(default_factory=dict)
    method: str = "four_param"

    @property
    def consistency(self) -> float:
        """c11 c22 + c12 c21: zero when the physical model holds."""
        c = self.c
        return float(c[0, 0] * c[1, 1] + c[0, 1] * c[1, 0])

    @property
    def consistency_std(self) -> float:
        c = self.c
        g = np.array([c[1, 1], c[1, 0], c[0, 1], c[0, 0]])
        return float(np.sqrt(max(g @ self.cov @ g, 0.0)))

    @property
    def consistency_relative(self) -> float:
        """The residual as a fraction of either product (so 0.01 means the rows disagree by 1 %)."""
        c = self.c
        scale = abs(c[0, 0] * c[1, 1])
        return self.consistency / scale if scale > 0 else math.inf

    def implied(self) -> tuple[Params, Params]:
        return Params.from_c_rows(self.c)

    def to_json(self) -> dict[str, Any]:
        c = self.c
        row1, row2 = self.implied()
        std = np.sqrt(np.clip(np.diag(self.cov), 0.0, None))
        cs = self.consistency_std
        return jsonable(
            {
                "c11": c[0, 0],
                "c12": c[0, 1],
                "c21": c[1, 0],
                "c22": c[1, 1],
                "consistency": self.consistency,
                "consistency_std": cs,
                "consistency_z": self.consistency / cs if cs > 0 else None,
                "consistency_relative": self.consistency_relative,
                "cov": self.cov.tolist(),
                "std": dict(zip(("c11", "c12", "c21", "c22"), std.tolist(), strict=True)),
                "implied": {"row1": row1.as_dict(), "row2": row2.as_dict()},
                "diagnostics": self.diagnostics,
            }
        )


def correlation(cov: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = cov / np.outer(d, d)
    return np.nan_to_num(out)
