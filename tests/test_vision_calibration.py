"""Calibration on synthetic renders with known truth (drivers/sim/boards.py), and the CLI around it."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.sim.boards import CheckerBoard, TextureBoard, calibration_poses, render_plane
from drivers.sim.geometry import PinholeCamera, PlanePose
from labtool.cli import main
from labtool.errors import BadInput
from labtool.vision.calibration import (
    BoardNotFound,
    BoardView,
    CharucoBoard,
    Chessboard,
    calibrate_intrinsics,
    detect_board,
    detect_views,
    fit_paper_single_view,
    floor_from_points,
    floor_from_view,
    image_coverage,
    load_floor_points,
    parse_board_size,
    read_image,
)
from labtool.vision.calibration.boards import _touches_more_squares
from labtool.vision.camera_model import CameraModel

TRUE_F, TRUE_K1 = 1100.0, -0.2
VIEWS = 10  # the fewest of the 10-20 the recipe asks for (docs/background/vision.md)
BOARD = CheckerBoard(9, 6, 0.025)
SPEC = Chessboard(9, 6, 0.025)


@pytest.fixture(scope="module")
def lens() -> PinholeCamera:
    return PinholeCamera.overhead(f=TRUE_F, k1=TRUE_K1)


@pytest.fixture(scope="module")
def board_poses(lens) -> list[tuple[np.ndarray, np.ndarray]]:
    """Where the board was for each of the views: (R, t) of the board in the camera frame."""
    return calibration_poses(lens, BOARD, VIEWS, seed=5)


@pytest.fixture(scope="module")
def board_images(lens, board_poses, tmp_path_factory) -> list[Path]:
    """Tilted views of a 9x6 board spread over a 1024x768 image, saved as PNG."""
    folder = tmp_path_factory.mktemp("views")
    rng = np.random.default_rng(11)
    paths = []
    for k, (R, t) in enumerate(board_poses):
        image = render_plane(lens, PlanePose.from_rt(R, t), BOARD, rng=rng)
        path = folder / f"view{k:02d}.png"
        cv2.imwrite(str(path), image)
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def views(board_images) -> list[BoardView]:
    found, skipped = detect_views(board_images, SPEC)
    assert skipped == []
    return found


@pytest.fixture(scope="module")
def paper_calibration(views):
    return calibrate_intrinsics(views, "paper")


# ------------------------------------------------------------------------------ intrinsics


def test_paper_model_recovers_focal_length_and_k1(paper_calibration):
    cam = paper_calibration.camera
    assert abs(cam.K[0, 0] - TRUE_F) < 5 and abs(cam.K[1, 1] - TRUE_F) < 5
    assert abs(cam.dist[0] - TRUE_K1) < 0.005
    assert np.all(cam.dist[1:] == 0) and cam.model == "paper"
    assert (cam.K[0, 2], cam.K[1, 2]) == (511.5, 383.5)  # fixed at the centre, OpenCV's pixel centres
    assert paper_calibration.rms_px < 0.2
    assert 0 < paper_calibration.std["fx"] < 2 and 0 < paper_calibration.std["k1"] < 0.002
    assert len(paper_calibration.view_rms) == VIEWS and paper_calibration.dropped == []
    assert 0.3 < paper_calibration.coverage <= 1


def test_full_model_recovers_intrinsics(views):
    cal = calibrate_intrinsics(views, "full")
    K, d = cal.camera.K, cal.camera.dist
    assert abs(K[0, 0] - TRUE_F) < 5 and abs(K[1, 1] - TRUE_F) < 5
    assert abs(K[0, 2] - 511.5) < 3 and abs(K[1, 2] - 383.5) < 3
    assert abs(d[0] - TRUE_K1) < 0.005 and abs(d[1]) < 0.02 and d[4] == 0
    assert cal.rms_px < 0.2 and cal.std["cx"] > 0


def test_outlier_view_is_dropped_with_a_message(views):
    bad = views[3]
    rng = np.random.default_rng(2)
    noisy = bad.image_points + rng.normal(0, 2.0, bad.image_points.shape)
    spoiled = BoardView("blurred.png", bad.image_size, noisy, bad.object_points)
    cal = calibrate_intrinsics([*views[:8], spoiled], "paper")
    assert len(cal.dropped) == 1 and "blurred.png" in cal.dropped[0] and "RMS" in cal.dropped[0]
    assert "blurred.png" not in cal.view_rms
    assert abs(cal.camera.K[0, 0] - TRUE_F) < 5
    assert "dropped blurred.png" in cal.report()


def test_too_few_views_is_a_clear_error(views):
    with pytest.raises(BadInput, match="need at least 3 images") as info:
        calibrate_intrinsics(views[:2], "paper", skipped=["no 9x6 checkerboard found in empty.png: ..."])
    assert "view00.png" in str(info.value) and "empty.png" in str(info.value)


def test_coverage_names_the_empty_regions(views):
    left = [v for v in views if v.image_points[:, 0].max() < 700]
    coverage, sparse = image_coverage(left, (1024, 768))
    assert coverage < 0.6
    assert {"top-right", "right", "bottom-right"} <= set(sparse)


def test_canonical_corner_order_matches_the_board_frame(lens, views, board_poses):
    """The first corner is the one next to the dark outer square, whatever OpenCV returns.

    On the VIEWS views the calibration uses, each corner against its true projection."""
    assert len(views) == len(board_poses) == VIEWS
    for view, (R, t) in zip(views, board_poses, strict=True):
        truth = lens.project((BOARD.corners() @ R.T + t) @ lens.R + (-lens.R.T @ lens.t))
        assert np.max(np.linalg.norm(view.image_points - truth, axis=1)) < 0.3
        assert not view.ambiguous_origin


def test_charuco_board_calibrates(lens):
    board = CharucoBoard(9, 6, 0.025, 0.018)
    picture = board.opencv_board().generateImage((1000, 700), marginSize=0)
    texture = TextureBoard(
        cv2.copyMakeBorder(picture, 50, 50, 50, 50, cv2.BORDER_CONSTANT, value=255), 0.025 / 100
    )
    rng = np.random.default_rng(5)
    views = []
    for R, t in calibration_poses(lens, texture, 5, seed=3):
        views.append(detect_board(render_plane(lens, PlanePose.from_rt(R, t), texture, rng=rng), board, "c"))
    cal = calibrate_intrinsics(views, "paper")
    assert abs(cal.camera.K[0, 0] - TRUE_F) < 5 and abs(cal.camera.dist[0] - TRUE_K1) < 0.005


# ------------------------------------------------------------------------------ bad input


def test_no_board_in_an_image_names_the_file(tmp_path, board_images):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((768, 1024), 120, np.uint8))
    views, skipped = detect_views([board_images[0], blank], SPEC)
    assert len(views) == 1 and len(skipped) == 1
    assert "blank.png" in skipped[0] and "inner corners" in skipped[0]
    with pytest.raises(BoardNotFound, match=r"blank\.png"):
        detect_board(read_image(blank), SPEC, str(blank))


def test_wrong_board_size_is_not_found(board_images):
    image = read_image(board_images[0])
    for cols, rows in ((8, 6), (10, 6)):
        with pytest.raises(BoardNotFound, match=f"no {cols}x{rows} checkerboard found in"):
            detect_board(image, Chessboard(cols, rows, 0.025), str(board_images[0]))


def test_a_sub_grid_of_a_larger_board_is_recognised(lens):
    """The safety net behind detection: a grid that stops short of the margin is too small."""
    rng = np.random.default_rng(4)
    R, t = calibration_poses(lens, BOARD, 1, seed=2)[0]
    image = render_plane(lens, PlanePose.from_rt(R, t), BOARD, rng=rng)
    corners_w = (BOARD.corners() @ R.T + t) @ lens.R + (-lens.R.T @ lens.t)
    grid = lens.project(corners_w).reshape(6, 9, 2)
    assert not _touches_more_squares(image, grid)
    assert _touches_more_squares(image, grid[1:5, 1:8])
    assert _touches_more_squares(image, grid[:, :7])


def test_unreadable_and_missing_images_name_the_file(tmp_path, board_images):
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"this is not a png")
    with pytest.raises(BadInput, match=r"garbage\.png: not an image OpenCV can decode"):
        detect_views([board_images[0], garbage], SPEC)
    with pytest.raises(BadInput, match=r"nothere\.png: no such image"):
        read_image(tmp_path / "nothere.png")


def test_images_of_different_sizes_are_refused(tmp_path, board_images):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((480, 640), 120, np.uint8))
    with pytest.raises(BadInput, match=r"small\.png is 640x480"):
        detect_views([board_images[0], small], SPEC)


def test_charuco_needs_a_recent_opencv(monkeypatch):
    monkeypatch.setattr(cv2, "__version__", "4.13.0")
    with pytest.raises(BadInput, match=r"OpenCV 4\.14 or newer"):
        detect_board(np.zeros((100, 100), np.uint8), CharucoBoard(5, 4, 0.04, 0.03), "x.png")


@pytest.mark.parametrize("text", ["9", "9x", "axb", "1x6", "9x6x2"])
def test_board_size_must_be_cols_x_rows(text):
    with pytest.raises(BadInput, match="--board"):
        parse_board_size(text)


# ------------------------------------------------------------------------------ floor


@pytest.fixture(scope="module")
def overhead() -> PinholeCamera:
    """The lab camera: 2 m up, slightly tilted, the same lens as the board views."""
    return PinholeCamera.overhead(
        f=TRUE_F, k1=TRUE_K1, height=2.0, centre=(0.3, 0.2), roll=-0.04, pitch=0.06, yaw=0.25
    )


@pytest.fixture(scope="module")
def floor_view(overhead) -> BoardView:
    image = render_plane(
        overhead, PlanePose.world_plane(overhead, 0.0), CheckerBoard(9, 6, 0.06), rng=np.random.default_rng(8)
    )
    return detect_board(image, Chessboard(9, 6, 0.06), "floor.png")


def _points_in_view(camera: PinholeCamera, height: float, n: int = 400, seed: int = 1):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-0.6, 1.2, n), rng.uniform(-0.5, 0.9, n), np.full(n, height)])
    uv = camera.project(pts)
    w, h = camera.image_size
    inside = (uv[:, 0] > 2) & (uv[:, 0] < w - 3) & (uv[:, 1] > 2) & (uv[:, 1] < h - 3)
    return pts[inside], uv[inside]


def test_floor_from_a_board_maps_held_out_points_within_a_third_of_a_millimetre(
    paper_calibration, overhead, floor_view
):
    floor = floor_from_view(paper_calibration.camera, floor_view, marker_height=0.035)
    assert floor.floor_error_m is not None and floor.floor_error_m < 0.0003
    assert floor.camera.floor_error_m == floor.floor_error_m and floor.camera.marker_height == 0.035
    # The board defines the floor frame, which here is the simulator's world frame.
    assert np.linalg.norm(floor.camera.camera_centre() - overhead.centre) < 0.01
    # Truth over the whole field of view, on points the fit never saw, on the floor and at LED height.
    for h in (0.0, 0.035):
        pts, uv = _points_in_view(overhead, h)
        err = np.linalg.norm(floor.camera.pixels_to_plane(uv, h) - pts[:, :2], axis=1)
        assert len(pts) > 200 and np.sqrt(np.mean(err**2)) < 0.0003
    assert "floor error on held-out points" in floor.report()
    # The pose is well determined, and the true centre lies within the reported uncertainty.
    assert np.all(floor.centre_std > 0) and np.all(floor.centre_std < 0.005)
    assert np.all(np.abs(floor.camera.camera_centre() - overhead.centre) < 5 * floor.centre_std + 0.002)
    assert 0.03 < floor.coverage < 0.5 and floor.warnings == []


def test_floor_from_surveyed_points(paper_calibration, overhead, tmp_path):
    pts, uv = _points_in_view(overhead, 0.0, n=40, seed=6)
    rng = np.random.default_rng(2)
    csv = tmp_path / "points.csv"
    noisy = uv[:12] + rng.normal(0, 0.05, (12, 2))
    lines = ["x,y,u,v"] + [
        f"{p[0]:.5f},{p[1]:.5f},{q[0]:.4f},{q[1]:.4f}" for p, q in zip(pts[:12], noisy, strict=True)
    ]
    csv.write_text("\n".join(lines) + "\n")
    pixels, floor_pts = load_floor_points(csv)
    assert pixels.shape == (12, 2) and np.all(floor_pts[:, 2] == 0)
    floor = floor_from_points(paper_calibration.camera, pixels, floor_pts, source=str(csv))
    assert floor.floor_error_m < 0.001 and floor.folds == 8
    err = np.linalg.norm(floor.camera.pixels_to_plane(uv[12:], 0.0) - pts[12:, :2], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.001


def test_four_points_give_a_pose_but_no_floor_error(paper_calibration, overhead):
    pts, uv = _points_in_view(overhead, 0.0, n=40, seed=7)
    floor = floor_from_points(paper_calibration.camera, uv[:4], pts[:4])
    assert floor.floor_error_m is None and "survey at least 6" in floor.warnings[0]
    with pytest.raises(BadInput, match="at least 4 floor points"):
        floor_from_points(paper_calibration.camera, uv[:3], pts[:3])


def test_points_in_a_corner_of_the_image_are_warned_about(paper_calibration, overhead):
    g = np.mgrid[0:0.1:0.02, 0:0.08:0.02].reshape(2, -1).T
    pts = np.column_stack([g, np.zeros(len(g))])
    floor = floor_from_points(paper_calibration.camera, overhead.project(pts), pts)
    assert floor.coverage < 0.03 and "span only" in floor.warnings[0]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file"),
        ("x,y,u\n1,2,3\n", "line 1: missing column"),
        ("x,y,u,v\n0.1,0.2,30,40\n0.1,oops,30,40\n", "line 3: expected numbers"),
        ("x,y,u,v\n", "no floor points"),
    ],
)
def test_bad_points_files_name_file_and_line(tmp_path, text, message):
    path = tmp_path / "p.csv"
    path.write_text(text)
    with pytest.raises(BadInput, match=message) as info:
        load_floor_points(path)
    assert "p.csv" in str(info.value)


def test_paper_single_view_fit_maps_the_floor_but_warns(overhead):
    g = np.mgrid[-0.5:1.2:0.15, -0.4:0.8:0.15].reshape(2, -1).T
    pts = np.column_stack([g, np.zeros(len(g))])
    uv = overhead.project(pts)
    inside = (uv[:, 0] > 5) & (uv[:, 0] < 1018) & (uv[:, 1] > 5) & (uv[:, 1] < 762)
    pixels = uv[inside] + np.random.default_rng(0).normal(0, 0.05, (inside.sum(), 2))
    K = [[1000, 0, 511.5], [0, 1000, 383.5], [0, 0, 1]]
    guess = CameraModel((1024, 768), K, [-0.15, 0, 0, 0, 0], "paper")
    fit = fit_paper_single_view(pixels, pts[inside], (1024, 768), initial=guess)
    assert fit.floor_error_m is not None and fit.floor_error_m < 0.0005
    assert "cannot separate focal length from camera height" in fit.warning
    assert abs(fit.correlation_f_height) > 0.9
    # Height and focal length move together: the fit is far less sure of f than board views are.
    assert fit.std["fx"] > 3
    assert fit.params.position[2] / overhead.centre[2] == pytest.approx(fit.params.f[0] / TRUE_F, rel=2e-3)
    assert fit.camera.model == "paper" and fit.camera.has_floor


# ------------------------------------------------------------------------------ CLI


def test_cli_calibrate_then_floor_writes_a_camera_file(board_images, overhead, tmp_path, capsys):
    intrinsics = tmp_path / "intrinsics.json"
    code = main(
        [
            "camera",
            "calibrate",
            *map(str, board_images[:5]),  # five pin f to a pixel here, four to 3 px
            "--board",
            "9x6",
            "--square",
            "0.025",
            "--out",
            str(intrinsics),
        ]
    )
    out = capsys.readouterr()
    assert code == 0
    assert "RMS reprojection error" in out.out and "coverage" in out.out and "view00.png" in out.err
    cam = CameraModel.load(intrinsics)
    assert abs(cam.K[0, 0] - TRUE_F) < 5 and not cam.has_floor and cam.rms_px < 0.2

    floor_png = tmp_path / "floor.png"
    image = render_plane(overhead, PlanePose.world_plane(overhead, 0.0), CheckerBoard(9, 6, 0.06))
    cv2.imwrite(str(floor_png), image)
    final = tmp_path / "camera.json"
    code = main(
        [
            "camera",
            "floor",
            str(floor_png),
            "--camera",
            str(intrinsics),
            "--board",
            "9x6",
            "--square",
            "0.06",
            "--marker-height",
            "0.035",
            "--out",
            str(final),
        ]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "floor error on held-out points" in out.out and " mm RMS" in out.out
    cam = CameraModel.load(final)
    assert cam.has_floor and cam.marker_height == 0.035 and cam.floor_error_m < 0.0003
    # An unmeasured print is taken as 0.1 % off, seen on a marker plane 35 mm below a 2 m camera.
    assert cam.scale_std == pytest.approx(0.001 * 2.0 / 1.965, rel=0.02)
    assert "metric scale: ± 0.1 % (a printed square taken as 0.1 % off" in out.out
    assert cam.rms_px == pytest.approx(CameraModel.load(intrinsics).rms_px)

    code = main(
        [
            "camera",
            "floor",
            str(floor_png),
            "--camera",
            str(intrinsics),
            "--board",
            "9x6",
            "--square",
            "0.06",
            "--fit",
            "paper",
            "--out",
            str(tmp_path / "paper.json"),
        ]
    )
    out = capsys.readouterr()
    assert code == 0 and "cannot separate focal length" in out.err
    assert CameraModel.load(tmp_path / "paper.json").to_paper().k_r < 0


def test_cli_errors_name_the_file_and_exit_2(board_images, tmp_path, capsys):
    out = str(tmp_path / "c.json")
    code = main(
        [
            "camera",
            "calibrate",
            str(board_images[0]),  # one image: its board is not found, and one is too few anyway
            "--board",
            "8x6",
            "--square",
            "0.025",
            "--out",
            out,
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "need at least 3 images" in err and "no 8x6 checkerboard found in" in err
    assert "view00.png" in err

    garbage = tmp_path / "garbage.jpg"
    garbage.write_bytes(b"\xff\xd8 nope")
    code = main(["camera", "calibrate", str(garbage), "--board", "9x6", "--square", "0.025", "--out", out])
    assert code == 2 and "garbage.jpg" in capsys.readouterr().err

    code = main(
        ["camera", "calibrate", str(board_images[0]), "--board", "9x6", "--square", "25", "--out", out]
    )
    assert code == 2 and "metres" in capsys.readouterr().err

    code = main(
        [
            "camera",
            "floor",
            str(board_images[0]),
            "--camera",
            str(tmp_path / "none.json"),
            "--board",
            "9x6",
            "--square",
            "0.025",
            "--out",
            out,
        ]
    )
    assert code == 2 and "none.json" in capsys.readouterr().err
    assert not Path(out).exists()


def test_floor_report_reads_sensibly(paper_calibration, floor_view):
    floor = floor_from_view(paper_calibration.camera, floor_view, marker_height=0.035)
    text = floor.report()
    assert "m above the floor" in text and "marker height 35.0 mm" in text
    height = float(text.split("camera centre: ")[1].split(" m above")[0])
    assert height == pytest.approx(2.0, abs=0.005)
    assert math.isfinite(floor.rms_px) and floor.rms_px < 0.2
