"""Helpers for the estimation tests: sessions made wrong on purpose, the way real ones go wrong.

Each edit rewrites a CSV of a simulated session the way a faulty driver,
tracker or wiring would have written it, so the tests exercise the same
reader and checks as a real folder (`labtool.simulation.spoil` holds the
tracker's and link's faults, and the CSV rewriting both use).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from labtool.kinematics.params import Params
from labtool.planning.paths import SpeedSchedule
from labtool.simulation.core import LabConfig, Segment, simulate_segments
from labtool.simulation.spoil import rewrite_csv

Rows = list[list[str]]


def swap_wheel_columns(folder: Path) -> None:
    def edit(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        i, j = h.index("left"), h.index("right")
        for r in rows:
            r[i], r[j] = r[j], r[i]
        return h, rows

    rewrite_csv(folder, "encoders.csv", edit)


def negate_counts(folder: Path, *columns: str) -> None:
    def edit(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        for c in columns:
            i = h.index(c)
            for r in rows:
                r[i] = str(-int(r[i]))
        return h, rows

    rewrite_csv(folder, "encoders.csv", edit)


def mark_missing(folder: Path, t0: float, t1: float) -> int:
    """Poses in [t0, t1] become 'missing' (the tracker lost the marker); returns how many."""
    count = 0

    def edit(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        nonlocal count
        it, ist = h.index("t"), h.index("status")
        for r in rows:
            if t0 <= float(r[it]) <= t1:
                r[h.index("x")] = r[h.index("y")] = r[h.index("theta")] = ""
                r[ist] = "missing"
                count += 1
        return h, rows

    rewrite_csv(folder, "poses.csv", edit)
    return count


def edit_headings(folder: Path, fn: Callable[[np.ndarray], np.ndarray]) -> None:
    def edit(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        i, ist = h.index("theta"), h.index("status")
        ok = [r for r in rows if r[ist] == "ok"]
        new = fn(np.array([float(r[i]) for r in ok]))
        for r, v in zip(ok, new, strict=True):
            r[i] = f"{v:.7f}"
        return h, rows

    rewrite_csv(folder, "poses.csv", edit)


def hold(kind: str, knots: list[tuple[float, float, float]], duration: float) -> SpeedSchedule:
    """A schedule of held (left, right) commands from (t, left, right) knots."""
    t, left, right = (np.array(v, dtype=float) for v in zip(*knots, strict=True))
    return SpeedSchedule(kind, t, left, right, duration, hold=True, description={"kind": kind})


def single_phase(out: Path, schedule: SpeedSchedule, **config: object) -> Path:
    """An identification phase driving `schedule`, no validation."""
    return simulate_segments(
        out, [Segment("identification", schedule.duration, schedule)], LabConfig(**config)
    )


def noise_free(**config: object) -> dict[str, object]:
    return {"sigma_xy": 0.0, "sigma_theta": 0.0, **config}


KHEPERA_TABLE1 = Params(0.00798, 0.00799, 0.05507)  # the parameters the paper's Table 1 estimates imply
TRUE = Params(0.00795, 0.00803, 0.0542)
DEG = math.pi / 180.0
