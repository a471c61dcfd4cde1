"""Benchmark: poll the Khepera II counters every 60 ms over a pseudo-terminal, as an experiment does.

The real `KheperaII` driver talks to the simulated robot through a real
pseudo-terminal at 38400 baud (8N2, 2 ms processing latency + up to 1 ms jitter,
the wire time of every byte). Two runs: without faults, then with 5 % of the
robot's commands hit by a fault (dropped reply, garbled reply, garbled command,
0.3 s stall). Each reading is checked against the reply the simulator actually
sent for the last H it answered, so a reply taken for another would be counted.

Then the same driver over the in-process `sim://` URL on a simulated clock, as
fast mode and the tests use it: 100 simulated seconds at 5 % faults, whose wall
time must stay under 10 s (a unit test cannot assert that on a shared machine).

    .venv/bin/python bench/robot_link.py            # 2 x 60 s, then the sim:// run
    .venv/bin/python bench/robot_link.py --quick    # 2 x 10 s, then the sim:// run
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from drivers.clock import MonotonicClock, SimulatedClock
from drivers.khepera import KheperaII
from drivers.robot import RobotLinkError
from drivers.sim.khepera import RECOVERABLE_FAULTS, Fault, LinkModel, SimulatedKhepera
from drivers.sim.khepera_servers import PtyServer
from drivers.sim.protocol_sim import attach, detach
from drivers.sim.world import World, WorldParams
from protocols.khepera import Counters, ProtocolError, ReadCounters, parse_reply

PERIOD = 0.060
SIM_SECONDS = 100.0
SIM_WALL_TARGET = 10.0  # s of wall time for SIM_SECONDS: fast mode must stay well ahead of real time


def _wrap(v: int) -> int:
    return (v + 2**31) % 2**32 - 2**31


def last_h_reply(robot: SimulatedKhepera) -> tuple[int, int] | None:
    for record in reversed(robot.log):
        if record.line == "H" and record.reply is not None:
            try:
                reply = parse_reply(record.reply.decode("latin-1").rstrip("\r\n"), ReadCounters())
            except ProtocolError:
                continue  # a garbled reply the driver rejected
            assert isinstance(reply, Counters)
            return reply.left, reply.right
    return None


def run(
    duration: float, fault_rate: float, baud: int, seed: int, kinds: tuple[Fault, ...] = RECOVERABLE_FAULTS
) -> dict[str, object]:
    robot = SimulatedKhepera(
        seed=seed,
        link=LinkModel(baud=baud, latency=0.002, jitter=0.001),
        fault_rate=fault_rate,
        fault_kinds=kinds,
        stall_duration=0.3,
        disconnect_duration=0.3,
        boot_time=0.3,
    )
    with tempfile.TemporaryDirectory() as tmp, PtyServer(robot, link_path=Path(tmp) / "khepera") as server:
        clock = MonotonicClock()
        errors: Counter[str] = Counter()
        times: list[float] = []
        rtts: list[float] = []
        mixups = 0
        skipped = 0
        with KheperaII(server.path, baud=baud, clock=clock) as k:
            k.reset_counters()
            faults_before = len(robot.faults)  # open/reset are not part of the measurement
            t0 = clock.now()
            slot = 0
            while (now := clock.now()) - t0 < duration:
                try:
                    r = k.read_encoders()
                    times.append(r.t)
                    rtts.append(r.rtt)
                    if (_wrap(r.left), _wrap(r.right)) != last_h_reply(robot):
                        mixups += 1
                except RobotLinkError as exc:
                    errors[type(exc).__name__] += 1
                if slot % 80 == 0:  # a new wheel-speed command every 4.8 s, after the H of its slot
                    try:
                        k.set_speed(10 + slot % 7, 12 - slot % 5)
                    except RobotLinkError as exc:
                        errors[type(exc).__name__] += 1
                slot += 1
                target = t0 + slot * PERIOD
                now = clock.now()
                if now > target:  # a recovery overran its slot: skip to the next free one
                    late = int((now - target) // PERIOD) + 1
                    skipped += late
                    slot += late
                    target = t0 + slot * PERIOD
                clock.sleep(target - clock.now())
            faults = Counter(f.kind.value for f in list(robot.faults)[faults_before:])
        stats = k.stats
    periods = np.diff(times)
    jitter = np.abs(periods - PERIOD)
    # Only periods between consecutive slots measure the loop's regularity; a skipped slot
    # shows as a period of two or more slots and is counted separately.
    regular = periods[periods < 1.5 * PERIOD]
    return {
        "readings": len(times),
        "period_p50_ms": 1e3 * float(np.median(regular)),
        "jitter_p50_ms": 1e3 * float(np.median(np.abs(regular - PERIOD))),
        "jitter_p99_ms": 1e3 * float(np.percentile(np.abs(regular - PERIOD), 99)),
        "period_max_ms": 1e3 * float(periods.max()),
        "jitter_p99_all_ms": 1e3 * float(np.percentile(jitter, 99)),
        "rtt_p50_ms": 1e3 * float(np.median(rtts)),
        "rtt_p99_ms": 1e3 * float(np.percentile(rtts, 99)),
        "rtt_max_ms": 1e3 * float(np.max(rtts)),
        "skipped_slots": skipped,
        "failed": sum(errors.values()),
        "errors": dict(errors),
        "mixups": mixups,
        "faults": dict(faults),
        "retries": stats.retries,
        "resyncs": stats.resyncs,
        "timeouts": stats.timeouts,
        "garbled": stats.garbled,
        "rejected": stats.rejected,
        "out_of_step": stats.out_of_step,
        "reconnects": stats.reconnects,
        "resets": stats.resets,
    }


def run_sim_url(duration: float, fault_rate: float, seed: int) -> dict[str, object]:
    """The driver on `sim://` and a simulated clock: the cost is all CPU, so wall time is the figure."""
    clock = SimulatedClock()
    robot = SimulatedKhepera(World(WorldParams(), seed=seed), clock=clock, seed=seed, fault_rate=fault_rate)
    url = attach(robot)
    errors: Counter[str] = Counter()
    readings = mixups = 0
    wall = time.perf_counter()
    try:
        with KheperaII(url, clock=clock) as k:
            k.reset_counters()
            faults_before = len(robot.faults)
            next_t = clock.now()
            while clock.now() < duration:
                try:  # a new wheel-speed command every 10 slots, alternating turns every 10 s
                    k.set_speed(*((15, 5) if int(clock.now() // 10) % 2 else (-8, 12)))
                except RobotLinkError as exc:
                    errors[type(exc).__name__] += 1
                for _ in range(10):
                    try:
                        r = k.read_encoders()
                        readings += 1
                        mixups += (_wrap(r.left), _wrap(r.right)) != last_h_reply(robot)
                    except RobotLinkError as exc:
                        errors[type(exc).__name__] += 1
                    next_t += PERIOD
                    clock.advance_to(next_t)
            k.stop()
            faults = len(robot.faults) - faults_before
        stats = k.stats
    finally:
        detach(url)
    return {
        "wall_s": time.perf_counter() - wall,
        "readings": readings,
        "faults": faults,
        "retries": stats.retries,
        "failed": sum(errors.values()),
        "errors": dict(errors),
        "mixups": mixups,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s per run instead of 60 s")
    ap.add_argument("--duration", type=float, help="seconds per run")
    ap.add_argument("--baud", type=int, default=38400)
    ap.add_argument("--fault-rate", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--all-faults",
        action="store_true",
        help="a third run whose faults also include disconnects and resets (reported, not hidden)",
    )
    args = ap.parse_args()
    duration = args.duration or (10.0 if args.quick else 60.0)
    runs = [("no faults", 0.0, RECOVERABLE_FAULTS), (f"{args.fault_rate:.0%} faults", args.fault_rate,
                                                      RECOVERABLE_FAULTS)]
    if args.all_faults:
        runs.append((f"{args.fault_rate:.0%} faults incl. unplug/reset", args.fault_rate, tuple(Fault)))
    rows = []
    for label, rate, kinds in runs:
        print(f"running {label} for {duration:g} s ...", file=sys.stderr, flush=True)
        wall = time.perf_counter()
        result = run(duration, rate, args.baud, args.seed, kinds)
        result["wall_s"] = time.perf_counter() - wall
        rows.append((label, result))

    print(f"\nH polled every {PERIOD * 1e3:.0f} ms over a pseudo-terminal at {args.baud} baud, "
          f"{duration:g} s per run\n")
    print("| run | readings | period p50 | jitter p50 / p99 | longest gap | RTT p50 / p99 / max "
          "| skipped slots | failed | mixed-up |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, r in rows:
        print(
            f"| {label} | {r['readings']} | {r['period_p50_ms']:.2f} ms | "
            f"{r['jitter_p50_ms']:.2f} / {r['jitter_p99_ms']:.2f} ms | {r['period_max_ms']:.0f} ms | "
            f"{r['rtt_p50_ms']:.2f} / {r['rtt_p99_ms']:.2f} / {r['rtt_max_ms']:.2f} ms | "
            f"{r['skipped_slots']} | {r['failed']} | {r['mixups']} |"
        )
    print()
    for label, r in rows:
        faults = r["faults"]
        total = sum(faults.values()) if isinstance(faults, dict) else 0
        print(
            f"{label}: faults injected {total} {faults or ''}; driver saw timeouts {r['timeouts']}, "
            f"garbled {r['garbled']}, rejected {r['rejected']}, out of step {r['out_of_step']}, "
            f"reconnects {r['reconnects']}, resets {r['resets']}; "
            f"retries {r['retries']}, barriers {r['resyncs']}; "
            f"reported errors {r['failed']} {r['errors'] or ''}; "
            f"wall {r['wall_s']:.1f} s"
        )

    print(f"running sim:// for {SIM_SECONDS:g} simulated s ...", file=sys.stderr, flush=True)
    sim = run_sim_url(SIM_SECONDS, args.fault_rate, args.seed)
    print(
        f"\nsim:// on a simulated clock, {args.fault_rate:.0%} faults: {SIM_SECONDS:g} simulated s in "
        f"{sim['wall_s']:.1f} s of wall time (target < {SIM_WALL_TARGET:g} s); {sim['readings']} readings, "
        f"faults {sim['faults']}, retries {sim['retries']}, failed {sim['failed']}{sim['errors'] or ''}, "
        f"mixed up {sim['mixups']}"
    )
    ok = all(r["mixups"] == 0 for _, r in rows) and rows[0][1]["failed"] == 0
    ok = ok and sim["mixups"] == 0 and float(sim["wall_s"]) < SIM_WALL_TARGET  # type: ignore[arg-type]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
