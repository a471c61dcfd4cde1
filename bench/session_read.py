"""How long reading a big session takes, and how much memory: a 200 MB encoders.csv through `load()`.

    .venv/bin/python bench/session_read.py [--mb 200] [--messy]

A session of one short phase whose encoders.csv is padded to `--mb` megabytes of rows as
`labtool run` writes them (t with 6 decimals, counts, rtt), about 5.5 million rows at 200 MB.
Each read runs in a fresh interpreter (`labtool info --json`, the whole of `load()`: the
manifest, the tables, the checks), so that its peak resident memory (ru_maxrss of the child,
the interpreter and numpy included) is the read's alone. Best of 3; the targets are under 10 s
and under 3x the file's size. `--messy` writes every row with spaces after the commas, which
the line-by-line parser takes instead of the vectorised one.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LABTOOL = ROOT / ".venv" / "bin" / "labtool"
TARGET_S = 10.0
TARGET_MEMORY = 3.0


def write_session(folder: Path, megabytes: float, messy: bool) -> tuple[int, int]:
    """A valid session with an encoders.csv of about `megabytes` MB; (rows, bytes)."""
    folder.mkdir()
    rows = int(megabytes * 1e6 / 41)
    rng = np.random.default_rng(0)
    sep = ", " if messy else ","
    with open(folder / "encoders.csv", "w", encoding="utf-8", newline="\n") as fh:
        fh.write("t,left,right,rtt\n")
        for start in range(0, rows, 200_000):
            n = min(200_000, rows - start)
            t = (start + np.arange(n)) * 0.01
            left = 12_000_000 + np.cumsum(rng.integers(0, 30, n)) + start * 15
            right = -left
            rtt = rng.uniform(0.005, 0.02, n)
            rows_text = zip(t, left, right, rtt, strict=True)
            fh.write("".join(f"{a:.6f}{sep}{b}{sep}{c}{sep}{d:.6f}\n" for a, b, c, d in rows_text))
    (folder / "poses.csv").write_text("t,x,y,theta,status\n0.0,0,0,0,ok\n")
    manifest = {
        "format": "labtool-session",
        "version": 1,
        "id": folder.name,
        "status": "complete",
        "robot": {"ticks_per_rev": 600, "nominal": {"r_right": 0.008, "r_left": 0.008, "wheelbase": 0.053}},
        "phases": [{"name": "identification", "t0": 0.0, "t1": rows * 0.01, "path": {"kind": "generic"}}],
    }
    (folder / "session.json").write_text(json.dumps(manifest))
    return rows, (folder / "encoders.csv").stat().st_size


def read_once(folder: Path) -> tuple[float, int]:
    """(seconds, peak resident bytes) of `labtool info --json` on the folder, in a fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    started = time.perf_counter()
    proc = subprocess.run([str(LABTOOL), "info", str(folder), "--json"], capture_output=True, text=True)
    elapsed = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if peak < before:  # ru_maxrss of the children is the largest so far
        raise SystemExit("could not measure the child's memory")
    return elapsed, peak * 1024


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mb", type=float, default=200.0, help="size of encoders.csv in MB (default 200)")
    parser.add_argument("--messy", action="store_true", help="spaces after the commas: the line parser")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "big"
        rows, size = write_session(folder, args.mb, args.messy)
        runs = [read_once(folder) for _ in range(3)]
    seconds = min(r[0] for r in runs)
    memory = max(r[1] for r in runs)  # the same read each time: the largest is the honest one
    ratio = memory / size
    print(
        f"encoders.csv {size / 1e6:.0f} MB, {rows / 1e6:.2f} M rows{' (messy)' if args.messy else ''}: "
        f"best of 3 {seconds:.2f} s wall (target < {TARGET_S:g} s), peak memory {memory / 1e6:.0f} MB = "
        f"{ratio:.2f}x the file (target < {TARGET_MEMORY:g}x)"
    )
    return 0 if seconds < TARGET_S and ratio < TARGET_MEMORY else 1


if __name__ == "__main__":
    sys.exit(main())
