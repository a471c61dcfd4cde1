"""The camera calibration's scale uncertainty, carried into every estimate's covariance.

A pose stream off by a common factor (1 + e) in metres — a board printed slightly large, a camera
height a little wrong — makes every method's wheel radii and wheelbase (1 + e) times the truth and
leaves their ratios alone (headings are angles). Driving longer shrinks the statistical error as
1/sqrt(T) but not this one, so an hour's interval that ignores it is a claim the data cannot back
(issue 20: 6 of its own std off, with the std right for the noise and blind to the scale).

With s the relative std of the scale (camera.json `scale_std`, labtool/vision/floor_scale.py, or
`labtool estimate --scale-std` for a motion-capture system's own figure), the covariance of
p = (r_right, r_left, wheelbase) gains s^2 p p^T, exactly the first-order effect of e, and so
does the bound (any estimator sees the same scaled data). `noise.scale` in results.json says
where s came from and which parameters it dominates (docs/cli.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.kinematics.params import PARAM_NAMES

MAX_SCALE_STD = 0.1  # a 10 % scale error is no calibration at all: refuse it as input


@dataclass(frozen=True)
class CalibrationScale:
    """The relative std of the pose stream's metric scale, and where the figure came from."""

    std: float
    source: str  # "camera.json", "--scale-std", or "none"

    def added_cov(self, values: np.ndarray) -> np.ndarray:
        p = np.asarray(values, dtype=np.float64)[:3]
        return self.std**2 * np.outer(p, p)

    def dominated(self, values: np.ndarray, cov: np.ndarray) -> list[str]:
        """The parameters whose variance is more than half the scale's (after it was added)."""
        added = np.diag(self.added_cov(values))
        total = np.diag(np.asarray(cov, dtype=np.float64))[:3]
        return [n for n, a, t in zip(PARAM_NAMES, added, total, strict=True) if t > 0 and a > 0.5 * t]


NO_SCALE = CalibrationScale(0.0, "none")


def check_scale_std(value: float, option: str = "--scale-std") -> float:
    if not (math.isfinite(value) and 0 <= value < MAX_SCALE_STD):
        raise BadInput(
            f"{option} {value:g}: give the scale's relative standard deviation, a fraction such as 0.001 "
            "(0.1 %)."
        )
    return float(value)


def session_scale(camera: dict[str, Any] | None, override: float | None = None) -> CalibrationScale:
    """The scale uncertainty of a session: the override, else its camera.json's, else none."""
    if override is not None:
        return CalibrationScale(check_scale_std(override), "--scale-std")
    value = (camera or {}).get("scale_std")
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0:
        return CalibrationScale(min(float(value), MAX_SCALE_STD), "camera.json")
    return NO_SCALE


def summary(scale: CalibrationScale, values: np.ndarray | None, cov: np.ndarray | None) -> dict[str, Any]:
    """`noise.scale` of results.json: the figure, its source, and what it dominates at `values`."""
    out: dict[str, Any] = {"relative_std": scale.std, "source": scale.source}
    if values is not None and cov is not None and scale.std > 0:
        out["dominates"] = scale.dominated(values, cov)
    return out
