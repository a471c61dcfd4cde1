"""Sessions spoilt the way a real tracker and a real robot link spoil them, for tests and benchmarks.

A simulated session is clean: every heading points the right way, every
position is the marker's and every encoder reading is a count. Real
recordings are not. An overhead tracker that confuses the marker's front and
back LEDs reports the heading 180 degrees off for a few frames (or a whole
stretch); one that locks on a reflection reports a position centimetres or
metres away; a garbled reply on the serial link gives a count of 9.2e18, or a
counter that jumps by thousands of ticks. This module edits a session
folder's CSV files the way such a tracker or link would have written them,
row by row, and says exactly what it did (`Spoilage`), so that a test or a
benchmark can check what the estimator found against what was done.

It knows nothing of how labtool checks its input (it never imports
`labtool.estimation`): the spoilt folder is read back by the same reader as
any recording.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from labtool.session.format import ENCODERS, POSES

Rows = list[list[str]]
Edit = Callable[[list[str], Rows], tuple[list[str], Rows]]

# A count a garbled reply can decode to: close to the largest signed 64-bit integer.
HUGE_COUNT = 9_200_000_000_000_000_000


def rewrite_csv(folder: Path | str, name: str, edit: Edit) -> None:
    """Apply `edit(header, rows)` to one CSV file of a session folder, in place."""
    path = Path(folder) / name
    lines = path.read_text(encoding="utf-8").splitlines()
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    header, rows = edit(header, rows)
    path.write_text("\n".join([",".join(header), *(",".join(r) for r in rows)]) + "\n", encoding="utf-8")


def _read(folder: Path | str, name: str) -> tuple[list[str], Rows]:
    out: dict[str, tuple[list[str], Rows]] = {}

    def keep(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        out["v"] = (h, rows)
        return h, rows

    rewrite_csv(folder, name, keep)
    return out["v"]


def ok_rows(folder: Path | str) -> list[int]:
    """Indices (among the data rows of poses.csv) of the poses the tracker reported as ok."""
    h, rows = _read(folder, POSES)
    ist = h.index("status")
    return [i for i, r in enumerate(rows) if r[ist] == "ok"]


@dataclass
class Spoilage:
    """What was done to a session, by camera or encoder time."""

    flip_runs: list[list[float]] = field(default_factory=list)  # times of the frames of each flipped run
    thrown: list[tuple[float, float]] = field(default_factory=list)  # (t, distance m) of moved poses
    glitches: list[tuple[float, str, str]] = field(default_factory=list)  # (t, wheel, kind) of bad readings

    @property
    def flipped_times(self) -> np.ndarray:
        return np.array([t for run in self.flip_runs for t in run])

    @property
    def thrown_times(self) -> np.ndarray:
        return np.array([t for t, _ in self.thrown])

    def to_json(self) -> dict[str, object]:
        return {
            "flip_runs": [[run[0], run[-1], len(run)] for run in self.flip_runs],
            "thrown": [list(v) for v in self.thrown],
            "glitches": [list(v) for v in self.glitches],
        }


def flip_headings(folder: Path | str, rows: Sequence[int]) -> list[float]:
    """Add pi to the heading of these poses.csv rows (front and back LEDs swapped); returns their times."""
    times: list[float] = []
    wanted = set(rows)

    def edit(h: list[str], data: Rows) -> tuple[list[str], Rows]:
        it, ith, ist = h.index("t"), h.index("theta"), h.index("status")
        for i in sorted(wanted):
            r = data[i]
            if r[ist] != "ok":
                continue
            r[ith] = f"{float(r[ith]) + math.pi:.7f}"
            times.append(float(r[it]))
        return h, data

    rewrite_csv(folder, POSES, edit)
    return times


def throw_poses(
    folder: Path | str, rows: Sequence[int], distances: Sequence[float], rng: np.random.Generator
) -> list[tuple[float, float]]:
    """Move each pose by its distance in a random direction (a reflection, the other robot's marker)."""
    out: list[tuple[float, float]] = []

    def edit(h: list[str], data: Rows) -> tuple[list[str], Rows]:
        it, ix, iy, ist = h.index("t"), h.index("x"), h.index("y"), h.index("status")
        for i, d in zip(rows, distances, strict=True):
            r = data[i]
            if r[ist] != "ok":
                continue
            a = rng.uniform(-math.pi, math.pi)
            r[ix] = f"{float(r[ix]) + d * math.cos(a):.7f}"
            r[iy] = f"{float(r[iy]) + d * math.sin(a):.7f}"
            out.append((float(r[it]), float(d)))
        return h, data

    rewrite_csv(folder, POSES, edit)
    return out


def place_poses(
    folder: Path | str, rows: Sequence[int], *, x: float | None = None, y: float | None = None
) -> None:
    """Set x and/or y of these poses (a tracker that jumps to a fixed wrong spot, e.g. x = 10 m)."""

    def edit(h: list[str], data: Rows) -> tuple[list[str], Rows]:
        ix, iy, ist = h.index("x"), h.index("y"), h.index("status")
        for i in rows:
            r = data[i]
            if r[ist] != "ok":
                continue
            if x is not None:
                r[ix] = f"{x:.7f}"
            if y is not None:
                r[iy] = f"{y:.7f}"
        return h, data

    rewrite_csv(folder, POSES, edit)


def encoder_glitch(
    folder: Path | str,
    row: int,
    wheel: str = "left",
    *,
    value: int | None = None,
    jump: int | None = None,
    persist: bool = False,
) -> tuple[float, str, str]:
    """One bad encoder reading: the count replaced by `value`, or moved by `jump` ticks.

    With `persist` the jump stays in every later reading (a counter that skips),
    otherwise only this reading is wrong (a garbled reply). Returns (t, wheel, kind).
    """
    if (value is None) == (jump is None):
        raise ValueError("give either value or jump")
    out: dict[str, float] = {}

    def edit(h: list[str], data: Rows) -> tuple[list[str], Rows]:
        it, iw = h.index("t"), h.index(wheel)
        out["t"] = float(data[row][it])
        if value is not None:
            data[row][iw] = str(int(value))
        else:
            for r in data[row:] if persist else [data[row]]:
                r[iw] = str(int(r[iw]) + int(jump or 0))
        return h, data

    rewrite_csv(folder, ENCODERS, edit)
    kind = "value" if value is not None else ("step" if persist else "spike")
    return out["t"], wheel, kind


def _flip_runs(
    rng: np.random.Generator, n: int, fraction: float, run_lengths: tuple[int, int]
) -> list[tuple[int, int]]:
    """Non-overlapping [start, stop) runs over n frames covering about `fraction` of them."""
    target = round(fraction * n)
    taken = np.zeros(n, dtype=bool)
    runs: list[tuple[int, int]] = []
    covered = 0
    for _ in range(10_000):
        if covered >= target:
            break
        length = min(int(rng.integers(run_lengths[0], run_lengths[1] + 1)), max(target - covered, 1))
        start = int(rng.integers(1, max(2, n - length - 1)))
        stop = start + length
        # A clean frame either side, so that two runs never merge into one.
        if stop >= n or taken[start - 1 : stop + 1].any():
            continue
        taken[start:stop] = True
        runs.append((start, stop))
        covered += length
    return sorted(runs)


def spoil_session(
    folder: Path | str,
    seed: int,
    *,
    flip_fraction: float = 0.01,
    flip_run: tuple[int, int] = (1, 30),
    throw_fraction: float = 0.005,
    throw_range: tuple[float, float] = (0.005, 0.5),
    glitch: str | None = None,
) -> Spoilage:
    """Spoil a session at random, as a bad tracker and link would: flips, thrown poses, a glitch.

    `flip_fraction` of the ok frames get their heading turned by pi, in runs of
    `flip_run` frames at random positions; `throw_fraction` of them are moved
    by a distance drawn log-uniformly from `throw_range` (metres) in a random
    direction; `glitch` ("value", "spike" or "step", or None) spoils one encoder
    reading: a 9.2e18 count, a one-reading jump, or a counter that skips
    thousands of ticks for good.
    """
    rng = np.random.default_rng(seed)
    ok = ok_rows(folder)
    out = Spoilage()
    runs = _flip_runs(rng, len(ok), flip_fraction, flip_run)
    times = flip_headings(folder, [ok[i] for a, b in runs for i in range(a, b)])
    k = 0
    for a, b in runs:
        out.flip_runs.append(times[k : k + b - a])
        k += b - a
    n_throw = round(throw_fraction * len(ok))
    if n_throw:
        rows = sorted(int(i) for i in rng.choice(len(ok), size=n_throw, replace=False))
        lo, hi = (math.log(v) for v in throw_range)
        distances = np.exp(rng.uniform(lo, hi, size=n_throw))
        out.thrown = throw_poses(folder, [ok[i] for i in rows], distances.tolist(), rng)
    if glitch is not None:
        _, rows_e = _read(folder, ENCODERS)
        row = int(rng.integers(len(rows_e) // 10, len(rows_e) - len(rows_e) // 10))
        wheel = str(rng.choice(["left", "right"]))
        if glitch == "value":
            out.glitches.append(encoder_glitch(folder, row, wheel, value=HUGE_COUNT))
        else:
            size = int(rng.integers(500, 5000)) * int(rng.choice([-1, 1]))
            out.glitches.append(encoder_glitch(folder, row, wheel, jump=size, persist=glitch == "step"))
    return out
