"""How long `labtool estimate` takes, and how the cost grows with the number of samples.

    .venv/bin/python bench/speed.py [--quick]

1. The target case: a one-hour session (72 000 camera poses, 60 000 encoder
   rows, no validation phase, so cross-validation runs too), `labtool
   estimate SESSION --json` as a user runs it: wall time including Python
   start-up, imports and loading the CSV files (target < 3 s). Best of 3.
2. Scaling: sessions of 10 k, 100 k and 1 M camera samples, in-process times
   of loading, estimate_session and per method, and the cost per sample.

Sessions are simulated once and kept in bench/out/speed/ (1 M samples takes a
few minutes to simulate). --quick skips the 1 M session.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from labtool.estimation import estimate_session  # noqa: E402
from labtool.estimation.methods import four_param, ml, paper, rls  # noqa: E402
from labtool.estimation.pipeline import _plan  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

OUT = ROOT / "bench" / "out" / "speed"
LABTOOL = ROOT / ".venv" / "bin" / "labtool"


def session(name: str, seconds: float) -> Path:
    folder = OUT / name
    if not (folder / "session.json").exists():
        OUT.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        simulate_session(folder, SimulationConfig(duration=seconds, validation=0, seed=1))
        print(
            f"  (simulated {name}: {seconds:.0f} s in {time.perf_counter() - started:.0f} s)", file=sys.stderr
        )
    return folder


def cli_wall(folder: Path, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter()
        subprocess.run([str(LABTOOL), "estimate", str(folder), "--json"], check=True, capture_output=True)
        best = min(best, time.perf_counter() - started)
    return best


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    started = time.perf_counter()
    value = fn(*args, **kwargs)
    return time.perf_counter() - started, value


def breakdown(folder: Path) -> dict[str, float]:
    t_load, data = timed(load, folder)
    t_all, _ = timed(estimate_session, data)
    plan = _plan(data)
    ts = plan.counts
    t_paper, p = timed(paper.estimate, ts)
    t_ml, _ = timed(ml.estimate, ts, p)
    t_rls, _ = timed(rls.estimate, ts)
    t_four, _ = timed(four_param.estimate, ts)
    return {
        "poses": len(data.poses),
        "encoders": len(data.encoders),
        "load": t_load,
        "estimate_session": t_all,
        "paper": t_paper,
        "ml": t_ml,
        "rls": t_rls,
        "four_param": t_four,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip the 1 M sample session")
    args = ap.parse_args()
    hour = session("hour", 3600)
    wall = cli_wall(hour)
    print("# labtool estimate speed\n")
    print(
        f"One-hour session (72 000 poses, 60 000 encoder rows), `labtool estimate --json`, wall, best of 3: "
        f"**{wall:.2f} s** (target < 3 s: {'PASS' if wall < 3 else 'FAIL'})\n"
    )
    sizes = [("10k", 500.0), ("100k", 5000.0)] + ([] if args.quick else [("1M", 50000.0)])
    print(
        "| camera samples | load s | estimate_session s | paper s | ml s | rls s | four_param s "
        "| µs per sample |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, seconds in sizes:
        b = breakdown(session(name, seconds))
        per = (b["load"] + b["estimate_session"]) / b["poses"] * 1e6
        print(
            f"| {b['poses']:,} | {b['load']:.2f} | {b['estimate_session']:.2f} | {b['paper']:.3f} "
            f"| {b['ml']:.3f} | {b['rls']:.3f} | {b['four_param']:.3f} | {per:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
