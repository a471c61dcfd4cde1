"""How long `labtool simulate` takes to write a default session (100 s identification + 60 s validation).

    .venv/bin/python bench/simulate.py

The whole command as a user runs it (Python start-up, imports, the simulated world at 1 kHz,
the writer), best of 3; the target is under 5 s.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LABTOOL = ROOT / ".venv" / "bin" / "labtool"
TARGET = 5.0


def main() -> int:
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(3):
            started = time.perf_counter()
            subprocess.run([str(LABTOOL), "simulate", "--out", str(Path(tmp) / f"s{k}")], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
            times.append(time.perf_counter() - started)
    best = min(times)
    print(f"labtool simulate (100 s + 60 s): best of 3 {best:.2f} s wall (target < {TARGET:g} s)")
    return 0 if best < TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
