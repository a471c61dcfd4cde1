"""Benchmark of the camera chain: tracker speed, pose error on a simulated run, calibration vs views.

1. Tracker frames per second on 1024x768 rendered frames, locked on (window
   search) and searching the whole frame every time (lock reset per frame).
2. Pose error against the truth on a simulated run: the World drives a varying
   path, the simulated camera renders it at 20 Hz with a 19.7 ms stamp latency,
   the tracker follows it through (a) a perfect calibration and (b) one
   estimated from 14 rendered board views and a floor board; the same pixels
   mapped to z = 0 show the parallax error; the time offset is then recovered
   from the encoders.
3. Calibration accuracy against the number of board views (paper and full
   models), averaged over seeds.

    .venv/bin/python bench/vision.py            # full figures
    .venv/bin/python bench/vision.py --quick    # a smaller run for CI
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from drivers.sim.boards import CheckerBoard, calibration_poses, render_plane
from drivers.sim.camera import LedMarker, SimCamera
from drivers.sim.geometry import PinholeCamera, PlanePose
from drivers.sim.world import World
from labtool.estimation.sync import estimate_time_offset
from labtool.vision.calibration import Chessboard, calibrate_intrinsics, detect_board, floor_from_view
from labtool.vision.camera_model import CameraModel
from labtool.vision.tracker import MarkerGeometry, Tracker, poses_from_pixels

HEIGHT, SEPARATION, OFFSET = 0.035, 0.04, (-0.005, 0.0)
MARKER = LedMarker(led_height=HEIGHT, separation=SEPARATION, axle_offset=OFFSET)
GEOMETRY = MarkerGeometry(SEPARATION, height=HEIGHT, axle_offset=OFFSET)
BOARD = CheckerBoard(9, 6, 0.025)


def lab_lens() -> PinholeCamera:
    return PinholeCamera.overhead(f=1100.0, k1=-0.2, height=2.0, roll=0.01, pitch=-0.03, yaw=0.2)


def perfect(lens: PinholeCamera) -> CameraModel:
    return CameraModel(lens.image_size, lens.K, lens.dist, "paper", R=lens.R, t=lens.t, marker_height=HEIGHT)


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))


def bench_tracker_speed(n_frames: int) -> None:
    lens = lab_lens()

    def path(t: float) -> tuple[float, float, float]:
        return 0.5 * math.cos(0.3 * t), 0.35 * math.sin(0.6 * t), 0.3 * t

    sim = SimCamera(lens, path, MARKER, fps=20.0, duration=(n_frames - 1) / 20.0, seed=1)
    frames = list(sim)
    render_ms = []
    for k in range(10):
        start = time.perf_counter()
        sim.render(path(0.1 * k))
        render_ms.append(1000 * (time.perf_counter() - start))
    rows = []
    for mode in ("locked (window)", "full frame"):
        tracker = Tracker(perfect(lens), GEOMETRY)
        tracker.update(*frames[0])
        times = []
        for t, frame in frames[1:]:
            if mode == "full frame":
                tracker.reset()
            start = time.perf_counter()
            r = tracker.update(t, frame)
            times.append(time.perf_counter() - start)
            assert r.ok, r.reason
        ms = 1000 * np.array(times)
        rows.append(
            [mode, f"{1000 / np.median(ms):.0f}", f"{np.median(ms):.2f}", f"{np.percentile(ms, 99):.2f}"]
        )
    table(
        f"Tracker speed, 1024x768 BGR frames, one core ({len(frames) - 1} frames; "
        f"simulated render {np.median(render_ms):.0f} ms per frame)",
        ["mode", "frames/s", "median ms", "p99 ms"],
        rows,
    )


def estimated_camera(lens: PinholeCamera, n_views: int = 14, seed: int = 0) -> tuple[CameraModel, float]:
    """Intrinsics from n rendered board views, floor pose from a floor board: as in the lab."""
    intr_lens = PinholeCamera(lens.K, lens.dist, np.eye(3), np.zeros(3), lens.image_size)
    rng = np.random.default_rng(seed)
    spec = Chessboard(9, 6, 0.025)
    views = [
        detect_board(render_plane(intr_lens, PlanePose.from_rt(R, t), BOARD, rng=rng), spec, f"v{k}")
        for k, (R, t) in enumerate(calibration_poses(intr_lens, BOARD, n_views, seed=seed))
    ]
    intrinsics = calibrate_intrinsics(views, "paper").camera
    floor_img = render_plane(lens, PlanePose.world_plane(lens, 0.0), CheckerBoard(9, 6, 0.06), rng=rng)
    floor = floor_from_view(intrinsics, detect_board(floor_img, Chessboard(9, 6, 0.06), "floor"),
                            marker_height=HEIGHT)
    return floor.camera, float(floor.floor_error_m or math.nan)


def bench_simulated_run(duration: float) -> None:
    lens = lab_lens()
    latency = 0.0197
    world = World(seed=3, pose0=(-0.18, 0.01, 0.0))
    cam = SimCamera(lens, world, MARKER, fps=20.0, latency=latency, seed=4)
    est_camera, floor_err = estimated_camera(lens)
    trackers = {"perfect calibration": Tracker(perfect(lens), GEOMETRY),
                "estimated calibration": Tracker(est_camera, GEOMETRY)}
    enc = []
    frames: dict[str, list] = {name: [] for name in trackers}
    truth = []
    for k in range(int(duration / 0.01)):
        now = 0.01 * k
        # Equal frequencies keep the loops bounded: a 0.75 m x 0.65 m patch centred under the camera.
        world.set_wheel_speeds(10 - 5 * math.sin(0.5 * now + 0.4), 12.5 + 5 * math.sin(0.5 * now))
        world.advance_to(now)
        if k % 2 == 0:
            enc.append((now, *world.counts()))
        while (due := cam.next_capture()) is not None and due <= now:
            t, frame = cam.read()
            truth.append(cam.last_capture[1])
            for name, tracker in trackers.items():
                frames[name].append(tracker.update(t, frame))
    true = np.array(truth)
    rows = []
    for name, results in frames.items():
        ok = np.array([r.ok for r in results])
        x = np.array([r.x for r in results])
        y = np.array([r.y for r in results])
        th = np.array([r.theta for r in results])
        pos = np.hypot(x - true[:, 0], y - true[:, 1])[ok]
        head = np.degrees(np.abs(np.angle(np.exp(1j * (th - true[:, 2])))))[ok]
        rows.append([name, f"{100 * ok.mean():.1f}", f"{1000 * np.sqrt(np.mean(pos**2)):.3f}",
                     f"{1000 * pos.max():.3f}", f"{np.sqrt(np.mean(head**2)):.3f}", f"{head.max():.3f}"])
    results = frames["perfect calibration"]
    pix = np.array([[r.u_front, r.v_front, r.u_back, r.v_back] for r in results]).T
    flat = poses_from_pixels(perfect(lens), MarkerGeometry(SEPARATION, height=0.0, axle_offset=OFFSET,
                                                           separation_tolerance=1.0), *pix)
    pos0 = np.hypot(flat.x - true[:, 0], flat.y - true[:, 1])
    good = np.isfinite(pos0)
    rms0, max0 = np.sqrt(np.mean(pos0[good] ** 2)), pos0[good].max()
    rows.append(["same pixels mapped to z = 0", f"{100 * good.mean():.1f}", f"{1000 * rms0:.3f}",
                 f"{1000 * max0:.3f}", "-", "-"])
    table(
        f"Pose error against the truth, simulated run of {duration:.0f} s at 20 Hz "
        f"(LEDs {1000 * HEIGHT:.0f} mm high, camera 2 m up; estimated floor error {1000 * floor_err:.3f} mm)",
        ["tracker", "ok %", "pos RMS mm", "pos max mm", "heading RMS deg", "heading max deg"],
        rows,
    )
    e = np.array(enc)
    ok = np.array([r.ok for r in results])
    start = time.perf_counter()
    off = estimate_time_offset(e[:, 0], e[:, 1], e[:, 2], np.array([r.t for r in results]),
                               np.array([r.theta for r in results]), ok=ok)
    took = time.perf_counter() - start
    table(
        "Camera time offset recovered from the motion",
        ["true ms", "cross-correlation ms", "refined ms", "error ms", "time s"],
        [[f"{1000 * latency:.1f}", f"{1000 * off.coarse:.2f}", f"{1000 * off.offset:.2f}",
          f"{1000 * (off.offset - latency):+.2f}", f"{took:.2f}"]],
    )


def bench_calibration(view_counts: list[int], seeds: list[int]) -> None:
    lens = PinholeCamera.overhead(f=1100.0, k1=-0.2)
    rows = []
    for n in view_counts:
        for model in ("paper", "full"):
            fx_err, k1_err, rms, took = [], [], [], []
            for seed in seeds:
                rng = np.random.default_rng(seed)
                views = []
                for k, (R, t) in enumerate(calibration_poses(lens, BOARD, n, seed=100 + seed)):
                    image = render_plane(lens, PlanePose.from_rt(R, t), BOARD, rng=rng)
                    views.append(detect_board(image, Chessboard(9, 6, 0.025), f"v{k}"))
                start = time.perf_counter()
                cal = calibrate_intrinsics(views, model, min_views=3)
                took.append(time.perf_counter() - start)
                fx_err.append(abs(cal.camera.K[0, 0] - 1100.0))
                k1_err.append(abs(cal.camera.dist[0] + 0.2))
                rms.append(cal.rms_px)
            rows.append([str(n), model, f"{np.mean(fx_err):.2f}", f"{np.max(fx_err):.2f}",
                         f"{np.mean(k1_err):.5f}", f"{np.max(k1_err):.5f}", f"{np.mean(rms):.3f}",
                         f"{1000 * np.mean(took):.0f}"])
    table(
        f"Calibration accuracy against the number of views (1024x768, f = 1100 px, k1 = -0.2; "
        f"{len(seeds)} seed{'s' if len(seeds) > 1 else ''})",
        ["views", "model", "|fx err| mean px", "max px", "|k1 err| mean", "max", "RMS px", "solve ms"],
        rows,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames, a shorter run, fewer seeds")
    args = parser.parse_args()
    bench_tracker_speed(60 if args.quick else 300)
    bench_simulated_run(15.0 if args.quick else 60.0)
    bench_calibration([4, 8, 14] if args.quick else [4, 6, 10, 14, 20], [0] if args.quick else [0, 1, 2])


if __name__ == "__main__":
    main()
