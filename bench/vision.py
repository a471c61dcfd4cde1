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
4. Printed tags (4x4 ArUco and AprilTag 36h11 of 50 mm, 35 mm above the floor, a
   1024x768 camera 1.6 m up, MJPG-compressed frames, a still tag of the same family
   on the floor): frames tracked, position and heading RMS against the truth under
   blur, noise and compression the tracker does not assume, each corner refinement,
   frames/s locked on and on the full frame, and `labtool camera track` of a
   400-frame video as a whole process.

    .venv/bin/python bench/vision.py            # full figures
    .venv/bin/python bench/vision.py --quick    # a smaller run for CI
    .venv/bin/python bench/vision.py --only tags  # the tag tables alone
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from drivers.sim.boards import CheckerBoard, calibration_poses, render_plane
from drivers.sim.camera import LedMarker, SimCamera
from drivers.sim.geometry import PinholeCamera, PlanePose
from drivers.sim.tags import PrintedTag, TagMarker
from drivers.sim.world import World
from labtool.estimation.sync import estimate_time_offset
from labtool.kinematics.marker import MarkerMount, TagSpec
from labtool.vision.calibration import Chessboard, calibrate_intrinsics, detect_board, floor_from_view
from labtool.vision.camera_model import CameraModel
from labtool.vision.tag_tracker import REFINEMENTS, TagGeometry, TagTracker, TagTrackerConfig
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


TAG_HEIGHT, TAG_SIZE, TAG_OFFSET, TAG_YAW = 0.035, 0.05, (-0.006, 0.002), 0.05
# (name, blur sigma px, noise sigma, JPEG quality): the tracker assumes none of them.
TAG_CONDITIONS = [
    ("sharp, q95", 0.5, 1.0, 95),
    ("webcam, q85", 0.7, 1.5, 85),
    ("soft, noisy, q70", 1.1, 3.0, 70),
    ("very soft, q50", 1.5, 4.0, 50),
]
TAG_FAMILIES = [("DICT_4X4_50", "4x4 50 mm", 0.3, 0.3), ("DICT_APRILTAG_36h11", "36h11 50 mm", 0.5, 1.0)]


def tag_lens() -> PinholeCamera:
    return PinholeCamera.overhead(f=1100.0, k1=-0.2, height=1.6, roll=0.01, pitch=-0.03, yaw=0.2)


def tag_path(t: float) -> tuple[float, float, float]:
    """A loop over most of the view that turns through +-pi, at up to 0.2 m/s."""
    return 0.45 * math.cos(0.3 * t), 0.3 * math.sin(0.6 * t), 0.3 * t + 0.5 * math.sin(t)


def tag_camera(dictionary: str, blur: float, noise: float, quality: int | None, n: int) -> SimCamera:
    marker = TagMarker(dictionary, 7, TAG_SIZE, height=TAG_HEIGHT, axle_offset=TAG_OFFSET, yaw=TAG_YAW)
    distractor = PrintedTag(dictionary, 3, TAG_SIZE, x=-0.62, y=0.33, heading=0.4)  # still, in view
    return SimCamera(
        tag_lens(), tag_path, marker, floor_tags=[distractor], jpeg_quality=quality, blur_sigma=blur,
        noise_sigma=noise, fps=20.0, duration=(n - 1) / 20.0, seed=1,
    )


def tag_geometry(dictionary: str) -> TagGeometry:
    tag = TagSpec(dictionary, 7, TAG_SIZE)
    mount = MarkerMount(forward=-TAG_OFFSET[0], left=-TAG_OFFSET[1], yaw=TAG_YAW, tag=tag)
    return TagGeometry.of(mount, TAG_HEIGHT)


def track_tags(
    frames: list[tuple[float, np.ndarray]], dictionary: str, refinement: str, *, full_frame: bool = False
) -> tuple[list[str], float]:
    """[tracked %, position RMS mm, heading RMS deg, frames far off (the distractor?)] and frames/s."""
    lens = tag_lens()
    config = TagTrackerConfig(refinement=refinement)
    tracker = TagTracker(perfect_at(lens, TAG_HEIGHT), tag_geometry(dictionary), config)
    results, elapsed = [], 0.0
    for t, frame in frames:
        if full_frame:
            tracker.reset()
        start = time.perf_counter()
        results.append(tracker.update(t, frame))
        elapsed += time.perf_counter() - start
    truth = np.array([tag_path(t) for t, _ in frames])
    ok = np.array([r.ok for r in results])
    xy = np.array([[r.x, r.y] for r in results])[ok]
    d = np.hypot(*(xy - truth[ok, :2]).T)
    dth = np.array(
        [math.remainder(r.theta - th, 2 * math.pi) for r, th in zip(results, truth[:, 2], strict=True)]
    )
    dth = dth[ok]
    far = int(np.sum(d > 0.02))  # more than 2 cm off: another tag reported as the robot
    return [
        f"{100 * ok.mean():.1f}",
        f"{1000 * math.sqrt(np.mean(d**2)):.3f}",
        f"{math.degrees(math.sqrt(np.mean(dth**2))):.3f}",
        f"{1000 * d.max():.2f}",
        str(far),
    ], len(frames) / elapsed


def perfect_at(lens: PinholeCamera, height: float) -> CameraModel:
    return CameraModel(lens.image_size, lens.K, lens.dist, "full", R=lens.R, t=lens.t, marker_height=height)


def bench_tags(n_frames: int) -> None:
    cv2.setNumThreads(1)  # one core, as the target says
    rows, speed_rows, refine_rows = [], [], []
    for dictionary, name, pos_target, head_target in TAG_FAMILIES:
        for cond, blur, noise, quality in TAG_CONDITIONS:
            frames = list(tag_camera(dictionary, blur, noise, quality, n_frames))
            cells, fps = track_tags(frames, dictionary, "cornersubpix")
            rows.append([name, cond, *cells, f"{fps:.0f}"])
            if cond == "webcam, q85":
                for refinement in REFINEMENTS:
                    cells, _ = track_tags(frames, dictionary, refinement)
                    refine_rows.append([name, refinement, *cells[:3]])
                _, locked = track_tags(frames, dictionary, "cornersubpix")
                _, full = track_tags(frames, dictionary, "cornersubpix", full_frame=True)
                speed_rows.append([name, f"{locked:.0f}", f"{full:.0f}"])
        print(f"  {name}: targets >= 99 % tracked, <= {pos_target} mm, <= {head_target} deg", flush=True)
    header = ["tag", "frames", "tracked %", "pos RMS mm", "heading RMS deg", "pos max mm", "far off"]
    header.append("frames/s")
    table(
        f"Tags: {n_frames} frames at 20 Hz, tag {TAG_HEIGHT * 1000:g} mm up, camera 1.6 m, 1024x768, "
        "a distractor of the family on the floor (cornerSubPix, window 0.4 cell)",
        header,
        rows,
    )
    table(
        "Tags: corner refinements on the webcam frames",
        ["tag", "refinement", "tracked %", "pos RMS mm", "heading RMS deg"],
        refine_rows,
    )
    table(
        "Tags: frames/s on one core, locked on (window) and on the full frame",
        ["tag", "locked", "full frame"],
        speed_rows,
    )
    bench_camera_track(400)


def bench_camera_track(n_frames: int) -> None:
    """`labtool camera track` of an MJPG AVI as a whole process: start-up, decoding, tracking, writing."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        lens = tag_lens()
        perfect_at(lens, TAG_HEIGHT).save(folder / "camera.json")
        fourcc = cv2.VideoWriter_fourcc(*"MJPG")
        writer = cv2.VideoWriter(str(folder / "run.avi"), fourcc, 20.0, lens.image_size)
        for _, frame in tag_camera("DICT_4X4_50", 0.7, 1.5, None, n_frames):
            writer.write(frame)
        writer.release()
        cmd = [
            sys.executable, "-m", "labtool", "camera", "track", str(folder / "run.avi"),
            "--calibration", str(folder / "camera.json"), "--tag", f"DICT_4X4_50:7:{TAG_SIZE}",
            "--out", str(folder / "poses.csv"),
        ]
        start = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - start
        megabytes = (folder / "run.avi").stat().st_size / 1e6
    table(
        f"camera track of a {n_frames}-frame 1024x768 MJPG AVI ({megabytes:.0f} MB) as a whole process",
        ["seconds", "exit", "summary"],
        [[f"{wall:.2f}", str(done.returncode), done.stdout.strip().split(": ", 1)[-1]]],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames, a shorter run, fewer seeds")
    parser.add_argument("--only", choices=("tags",), help="only the tag tables")
    args = parser.parse_args()
    if args.only == "tags":
        bench_tags(80 if args.quick else 200)
        return
    bench_tracker_speed(60 if args.quick else 300)
    bench_simulated_run(15.0 if args.quick else 60.0)
    bench_calibration([4, 8, 14] if args.quick else [4, 6, 10, 14, 20], [0] if args.quick else [0, 1, 2])
    bench_tags(80 if args.quick else 200)


if __name__ == "__main__":
    main()
