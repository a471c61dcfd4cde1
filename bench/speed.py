"""How long `labtool estimate` takes, and how the cost grows with the number of samples.

    .venv/bin/python bench/speed.py [--quick]

1. The target case: a one-hour session (72 000 camera poses, 60 000 encoder
   rows, no validation phase, so cross-validation runs too), `labtool
   estimate SESSION --json` as a user runs it: wall time including Python
   start-up, imports and loading the CSV files, every method and the
   cross-validation (target < 1 s). Best and median of 5 after one warm-up
   run (compiled modules cached, as in a user's shell), with the CPU time and
   the machine's load average, since the machine is shared.
   Then where the time goes: each stage of the pipeline, in-process, CPU time.
2. An hour of 120 Hz motion capture (`labtool simulate --duration 3600
   --validation 60 --camera-period 0.008333 --encoder-period 0.02`: 440 000
   poses, 183 000 encoder rows, a 29 MB folder), the same command: wall, CPU
   and the process's peak resident memory against the folder's size (targets
   < 3 s and < 10x the folder), best of 3.
3. Scaling: sessions of 10 k, 100 k (20 Hz) and 1 M camera samples (two hours,
   the simulator's longest session, at 139 Hz), in-process times of loading,
   estimate_session and per method, and the cost per sample.

Sessions are simulated once and kept in bench/out/speed/ (the 120 Hz hour and
1 M samples take a few minutes each to simulate). --quick skips the 1 M session.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# As labtool.cli does before numpy is imported: the in-process figures must be of the same code path.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from labtool.estimation import estimate_session  # noqa: E402
from labtool.estimation.methods import four_param, ml, paper, rls  # noqa: E402
from labtool.estimation.pipeline import _plan  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

OUT = ROOT / "bench" / "out" / "speed"
LABTOOL = ROOT / ".venv" / "bin" / "labtool"


def session(name: str, seconds: float, **config: object) -> Path:
    folder = OUT / name
    if not (folder / "session.json").exists():
        OUT.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        settings: dict = {"duration": seconds, "validation": 0, "seed": 1, **config}
        simulate_session(folder, SimulationConfig(**settings))
        print(
            f"  (simulated {name}: {seconds:.0f} s in {time.perf_counter() - started:.0f} s)", file=sys.stderr
        )
    return folder


def cli_runs(folder: Path, repeat: int = 5) -> tuple[list[float], list[float]]:
    """Wall and CPU (user + sys of the child) seconds of `labtool estimate --json`, each run."""
    runs = [_cli_run(folder) for _ in range(repeat + 1)][1:]  # after one warm-up run
    return [r[0] for r in runs], [r[1] for r in runs]


def _cli_run(folder: Path) -> tuple[float, float, float]:
    """One `labtool estimate FOLDER --json`: wall s, CPU s (user + sys) and peak resident memory (MB)."""
    # As a user's shell runs it: Python keeps its compiled modules (some harnesses turn that off).
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    started = time.perf_counter()
    child = subprocess.Popen(
        [str(LABTOOL), "estimate", str(folder), "--json"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - started
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise SystemExit(f"labtool estimate {folder} ended with exit {child.returncode}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0


def folder_mb(folder: Path) -> float:
    return sum(f.stat().st_size for f in folder.iterdir() if f.is_file()) / 1e6


def stages(folder: Path) -> list[tuple[str, float]]:
    """CPU seconds of each stage of estimate_session on one session (what the wall time is made of)."""
    from labtool.estimation import pipeline
    from labtool.estimation.validation import cross_validation

    def cpu(fn, *args, **kwargs):
        started = time.process_time()
        value = fn(*args, **kwargs)
        return time.process_time() - started, value

    out = []
    t, data = cpu(load, folder)
    out.append(("load the CSV files", t))
    t, plan = cpu(pipeline._plan, data)
    out.append(("tracks and screening (flips, wild poses, glitches)", t))
    ts = plan.counts
    t, _ = cpu(four_param.estimate, ts)
    out.append(("four_param (the wiring check)", t))
    t, p = cpu(paper.estimate, ts)
    out.append(("paper", t))
    t, m = cpu(ml.estimate, ts, p, ml.MLOptions(starts=(("nominal", data.nominal),)))
    out.append(("ml (two starts, time-offset test, covariance)", t))
    t, _ = cpu(rls.estimate, ts)
    out.append(("rls (the whole series; in labtool estimate it runs beside ml, on a second thread)", t))
    fitters = {"paper": lambda s: paper.estimate(s).params, "ml": lambda s: m.refit.on(_times(s))}
    t, _ = cpu(cross_validation, ts, fitters)
    out.append(("cross-validation (4 folds of paper and ml, validated)", t))
    t, res = cpu(pipeline.estimate_session, data)
    out.append(("estimate_session, all of it", t))
    t, _ = cpu(lambda: json.dumps(res.to_json(), indent=2))
    out.append(("the JSON object", t))
    return out


def _times(ts) -> object:
    import numpy as np

    return np.concatenate([t.t for t in ts.tracks])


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
    load_before = os.getloadavg()[0]
    walls, cpus = cli_runs(hour)
    load_after = os.getloadavg()[0]
    wall = min(walls)
    print("# labtool estimate speed\n")
    print(
        f"One-hour session (72 000 poses, 60 000 encoder rows), `labtool estimate --json`, wall, best of "
        f"{len(walls)}: **{wall:.2f} s** (median {statistics.median(walls):.2f} s; CPU "
        f"{min(cpus):.2f}-{max(cpus):.2f} s; load average {load_before:.1f} before, {load_after:.1f} after) "
        f"(target < 1 s: {'PASS' if wall < 1 else 'FAIL'})\n"
    )
    print("| stage (in-process, CPU) | s |\n|---|---|")
    for name, seconds in stages(hour):
        print(f"| {name} | {seconds:.3f} |")
    print()
    # As `labtool simulate --duration 3600 --validation 60 --camera-period 0.008333 --encoder-period 0.02`.
    mocap = session("hour120", 3600, validation=60, camera_period=0.008333, encoder_period=0.02, seed=0)
    size = folder_mb(mocap)
    runs = [_cli_run(mocap) for _ in range(4)][1:]
    best = min(runs)
    peak = max(r[2] for r in runs)
    print(
        f"An hour of 120 Hz motion capture (440 000 poses, a {size:.0f} MB folder), `labtool estimate "
        f"--json`, best of {len(runs)}: **{best[0]:.2f} s** wall (CPU {min(r[1] for r in runs):.2f}-"
        f"{max(r[1] for r in runs):.2f} s), peak resident memory {peak:.0f} MB = {peak / size:.1f}x the "
        f"folder (targets < 3 s: {'PASS' if best[0] < 3 else 'FAIL'}; < 10x: "
        f"{'PASS' if peak < 10 * size else 'FAIL'}; load average {os.getloadavg()[0]:.1f})\n"
    )
    # 1 M samples: two hours (the simulator's longest session) at 139 Hz with 1 ms jitter (a motion
    # capture system's), encoders at 50 Hz.
    million = ("1M", 7200.0, {"camera_period": 0.0072, "camera_jitter": 0.001, "encoder_period": 0.02})
    sizes = [("10k", 500.0, {}), ("100k", 5000.0, {})] + ([] if args.quick else [million])
    print(
        "| camera samples | load s | estimate_session s | paper s | ml s | rls s | four_param s "
        "| µs per sample |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, seconds, config in sizes:
        b = breakdown(session(name, seconds, **config))
        per = (b["load"] + b["estimate_session"]) / b["poses"] * 1e6
        print(
            f"| {b['poses']:,} | {b['load']:.2f} | {b['estimate_session']:.2f} | {b['paper']:.3f} "
            f"| {b['ml']:.3f} | {b['rls']:.3f} | {b['four_param']:.3f} | {per:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
