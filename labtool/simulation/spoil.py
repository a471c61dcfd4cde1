"""Sessions spoilt the way a real tracker and a real robot link spoil them, for tests and benchmarks.

A simulated session is clean: every heading points the right way, every
position is the marker's and every encoder reading is a count. Real
recordings are not. An overhead tracker loses the LEDs for a second or two
(an arm over the arena, glare), sometimes catching them for a few frames in
between; one that confuses the marker's front and back LEDs reports the
heading 180 degrees off for a few frames (or a whole stretch), most often
right after it has found the LEDs again; one that locks on a reflection
reports a position centimetres or metres away; a garbled reply on the serial
link gives a count of 9.2e18, or a counter that jumps by thousands of ticks.
This module edits a session folder's CSV files the way such a tracker or
link would have written them, row by row, and says exactly what it did
(`Spoilage`), so that a test or a benchmark can check what the estimator
found against what was done.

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
    after_gap: list[bool] = field(default_factory=list)  # per flip run: it starts right after a camera gap
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (first, last) time of the missing frames
    glimpses: list[tuple[float, float]] = field(default_factory=list)  # (first, last) time seen between two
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
            "after_gap": list(self.after_gap),
            "gaps": [list(v) for v in self.gaps],
            "glimpses": [list(v) for v in self.glimpses],
            "thrown": [list(v) for v in self.thrown],
            "glitches": [list(v) for v in self.glitches],
        }


def blind_camera(folder: Path | str, rows: Sequence[int]) -> list[float]:
    """Make these poses.csv rows missing (the tracker lost the LEDs): status missing, x, y, theta blank."""
    times: list[float] = []

    def edit(h: list[str], data: Rows) -> tuple[list[str], Rows]:
        it, ist = h.index("t"), h.index("status")
        for i in sorted(set(rows)):
            r = data[i]
            if r[ist] != "ok":
                continue
            r[h.index("x")] = r[h.index("y")] = r[h.index("theta")] = ""
            r[ist] = "missing"
            times.append(float(r[it]))
        return h, data

    rewrite_csv(folder, POSES, edit)
    return times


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
    rng: np.random.Generator, taken: np.ndarray, fraction: float, run_lengths: tuple[int, int]
) -> list[tuple[int, int]]:
    """Non-overlapping [start, stop) runs over the frames not `taken`, covering about `fraction` of all."""
    n = taken.size
    target = round(fraction * n)
    taken = taken.copy()
    runs: list[tuple[int, int]] = []
    covered = 0
    for _ in range(10_000):
        if covered >= target:
            break
        length = min(int(rng.integers(run_lengths[0], run_lengths[1] + 1)), max(target - covered, 1))
        start = int(rng.integers(1, max(2, n - length - 1)))
        stop = start + length
        # A clean frame either side, so that two runs never merge into one (nor touch a camera gap).
        if stop >= n or taken[start - 1 : stop + 1].any():
            continue
        taken[start:stop] = True
        runs.append((start, stop))
        covered += length
    return sorted(runs)


@dataclass
class _Blind:
    """Camera gaps over the ok frames (indices among them) and the flip runs placed right after them."""

    missing: np.ndarray  # per ok frame: made missing
    gaps: list[tuple[int, int]]  # [start, stop) of each gap
    glimpses: list[tuple[int, int]]  # [start, stop) of the frames seen between the two parts of a gap
    runs: list[tuple[int, int]]  # [start, stop) of the flip runs that begin on a gap's first frame after


def _camera_gaps(
    rng: np.random.Generator,
    t: np.ndarray,
    count: int,
    seconds: tuple[float, float],
    glimpse: tuple[int, int] | None,
    run_lengths: tuple[int, int],
) -> _Blind:
    """`count` gaps of `seconds` at random positions; with `glimpse` the first two are one gap cut in two
    by that many frames the tracker saw. Half the gaps (and half the glimpses, whole) are followed by a
    flip run, as a tracker that has just found the LEDs again takes the front one for the back one."""
    n = t.size
    missing = np.zeros(n, dtype=bool)
    blocked = np.zeros(n, dtype=bool)  # gaps and the frames that must stay clear of a new one
    gaps: list[tuple[int, int]] = []
    pieces: list[list[tuple[int, int]]] = []
    margin = 2 * run_lengths[1] + 2
    pair = glimpse is not None and count >= 2
    wanted = [2] * pair + [1] * (count - 2 * pair)
    for parts in wanted:
        for _ in range(1000):
            durations = rng.uniform(*seconds, size=parts)
            seen = int(rng.integers(glimpse[0], glimpse[1] + 1)) if parts == 2 and glimpse else 0
            a = int(rng.integers(n // 20, n - n // 20))
            bounds = []
            for d in durations:
                b = int(np.searchsorted(t, t[a] + d))
                bounds.append((a, b))
                a = b + seen
            lo, hi = bounds[0][0], bounds[-1][1]
            if hi + margin >= n or blocked[max(lo - margin, 0) : hi + margin].any():
                continue
            blocked[max(lo - margin, 0) : hi + margin] = True
            for a, b in bounds:
                missing[a:b] = True
            gaps.extend(bounds)
            pieces.append(bounds)
            break
    runs: list[tuple[int, int]] = []
    for bounds in pieces:
        for k, (_, b) in enumerate(bounds):
            if rng.random() >= 0.5:
                continue
            if k + 1 < len(bounds):  # the glimpse between the two parts, flipped whole
                runs.append((b, bounds[k + 1][0]))
            else:
                runs.append((b, b + int(rng.integers(run_lengths[0], run_lengths[1] + 1))))
    glimpses = [(p[0][1], p[1][0]) for p in pieces if len(p) == 2]
    return _Blind(missing, sorted(gaps), glimpses, sorted(runs))


def _ok_times(folder: Path | str) -> np.ndarray:
    h, rows = _read(folder, POSES)
    it, ist = h.index("t"), h.index("status")
    return np.array([float(r[it]) for r in rows if r[ist] == "ok"])


def spoil_session(
    folder: Path | str,
    seed: int,
    *,
    flip_fraction: float = 0.01,
    flip_run: tuple[int, int] = (1, 30),
    throw_fraction: float = 0.005,
    throw_range: tuple[float, float] = (0.005, 0.5),
    glitch: str | None = None,
    gaps: int = 4,
    gap_seconds: tuple[float, float] = (0.5, 2.0),
    glimpse: tuple[int, int] | None = (3, 15),
) -> Spoilage:
    """Spoil a session at random, as a bad tracker and link would: gaps, flips, thrown poses, a glitch.

    `gaps` camera gaps of `gap_seconds` each at random positions make their
    frames missing; with `glimpse` the first two are one gap cut in two by
    that many frames the tracker saw (too few for any position check). Half
    the gaps are followed by a flip run of `flip_run` frames starting on the
    first frame after them (a glimpse: flipped whole). Besides these,
    `flip_fraction` of the ok frames get their heading turned by pi, in runs
    of `flip_run` frames at random positions; `throw_fraction` of them are
    moved by a distance drawn log-uniformly from `throw_range` (metres) in a
    random direction; `glitch` ("value", "spike" or "step", or None) spoils one
    encoder reading: a 9.2e18 count, a one-reading jump, or a counter that
    skips thousands of ticks for good.
    """
    rng = np.random.default_rng(seed)
    ok = ok_rows(folder)
    out = Spoilage()
    t = _ok_times(folder)
    blind = _camera_gaps(rng, t, gaps, gap_seconds, glimpse, flip_run)
    blind_camera(folder, [ok[i] for i in np.flatnonzero(blind.missing)])
    out.gaps = [(float(t[a]), float(t[b - 1])) for a, b in blind.gaps]
    out.glimpses = [(float(t[a]), float(t[b - 1])) for a, b in blind.glimpses]
    taken = blind.missing.copy()
    for a, b in blind.runs:
        taken[max(a - 1, 0) : b + 1] = True
    random_runs = _flip_runs(rng, taken, flip_fraction, flip_run)
    runs = sorted([(a, b, True) for a, b in blind.runs] + [(a, b, False) for a, b in random_runs])
    times = flip_headings(folder, [ok[i] for a, b, _ in runs for i in range(a, b)])
    k = 0
    for a, b, after in runs:
        out.flip_runs.append(times[k : k + b - a])
        out.after_gap.append(after)
        k += b - a
    n_throw = round(throw_fraction * len(ok))
    if n_throw:
        seen = np.flatnonzero(~blind.missing)
        rows = sorted(int(i) for i in rng.choice(seen, size=n_throw, replace=False))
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
