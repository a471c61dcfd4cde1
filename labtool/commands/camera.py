"""`labtool camera capture`, `calibrate`, `floor` and `track`: the camera without the app.

`capture` saves frames of a camera (or board views of the simulated one) as the images
the other two read; `calibrate` finds the intrinsics from board images; `floor` adds the
floor pose from a board lying on the floor or from surveyed floor points (or, with
`--fit paper`, fits all of the paper's 11 parameters to that one view). Each prints a
report on stdout (the images written; RMS, floor error in mm, standard deviations,
coverage) and `calibrate`/`floor` write camera.json; progress goes to stderr. `track`
(labtool/commands/camera_track.py) tracks a recorded video into poses.csv.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.camera import open_source
from labtool.capture.sim_boards import SimBoards
from labtool.commands import camera_track
from labtool.commands.numbers import image_size, number, seed, whole
from labtool.errors import BadInput, CameraFailure, Interrupted, WriteFailed, device_errors
from labtool.files.writing import write_atomic
from labtool.vision.calibration import (
    Board,
    BoardView,
    CharucoBoard,
    Chessboard,
    calibrate_intrinsics,
    detect_board,
    detect_views,
    fit_paper_single_view,
    floor_from_points,
    floor_from_view,
    image_files,
    load_floor_points,
    parse_board_size,
    read_image,
)
from labtool.vision.camera_model import CameraModel
from labtool.vision.floor_scale import UNMEASURED_PRINT, board_floor_scale


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("camera", help="calibrate the overhead camera (capture, intrinsics, then the floor)")
    steps = p.add_subparsers(dest="camera_command", metavar="STEP")
    steps.required = True

    cap = steps.add_parser(
        "capture",
        help="save frames of the camera as images: board views, the floor view",
        description="Save frames of a camera into a folder, as the images 'camera calibrate' and "
        "'camera floor' read. With --camera sim, the simulated camera renders a board held in "
        "front of it (a new tilted view each frame), or lying on the floor with --floor.",
    )
    cap.add_argument(
        "--camera",
        required=True,
        metavar="SOURCE",
        help="device number, /dev/video path, video file, image folder, or sim",
    )
    cap.add_argument("--out", type=Path, required=True, help="folder to save the images in (created)")
    cap.add_argument(
        "--count",
        type=whole("--count", minimum=1, maximum=10_000, what="the number of images"),
        help="how many images (default 1; with --interval, until Ctrl-C)",
    )
    cap.add_argument(
        "--interval",
        type=number("--interval", unit="s", minimum=0.0, maximum=3600.0, example="3"),
        help="seconds between images, to move the board meanwhile",
    )
    cap.add_argument("--name", default=None, help="file name prefix (default view, or floor with --floor)")
    sim = cap.add_argument_group("the simulated camera (--camera sim)")
    sim.add_argument("--board", default="9x6", metavar="COLSxROWS", help="inner corners (default 9x6)")
    sim.add_argument(
        "--square",
        type=float,
        default=None,
        metavar="METRES",
        help="square side (default 0.025; 0.06 on the floor)",
    )
    sim.add_argument("--floor", action="store_true", help="the board lying on the floor, for 'camera floor'")
    sim.add_argument("--image-size", type=image_size, default="1024x768", help="default 1024x768, as 'run'")
    sim.add_argument("--seed", type=seed, default=0, help="which board poses (default 0)")
    cap.set_defaults(func=run_capture)

    cal = steps.add_parser("calibrate", help="intrinsics from 10-20 tilted board images")
    cal.add_argument("images", nargs="+", type=Path, help="board images, or folders of them")
    _board_options(cal, required=True)
    cal.add_argument(
        "--model", choices=("paper", "full"), default="full",
        help="full: k1, k2, p1, p2 and the principal point (default); paper: k1 only, principal point "
        "fixed at the image centre, as in the paper",
    )
    cal.add_argument("--out", type=Path, required=True, help="camera.json to write")
    cal.add_argument("--json", action="store_true", help="print the report as JSON")
    cal.set_defaults(func=run_calibrate)

    fl = steps.add_parser("floor", help="floor pose from a board on the floor or surveyed points")
    fl.add_argument("image", type=Path, help="one image from the camera in its final position")
    fl.add_argument("--camera", type=Path, required=True, help="camera.json with the intrinsics")
    _board_options(fl, required=False)
    fl.add_argument(
        "--points", type=Path, help="CSV of surveyed floor points: x,y (metres), u,v (pixels), optional z"
    )
    fl.add_argument("--marker-height", type=float, help="height of the LEDs above the floor, metres")
    fl.add_argument(
        "--square-std", type=float, metavar="METRES",
        help="how well the floor board's square was measured (default: 0.1 %% of it, a print's usual error)",
    )
    fl.add_argument(
        "--board-thickness", type=float, default=0.0, help="thickness of the floor board, metres (default 0)"
    )
    fl.add_argument(
        "--fit", choices=("extrinsics", "paper"), default="extrinsics",
        help="extrinsics: floor pose with the intrinsics fixed (default); paper: all 11 parameters "
        "from this one view, as in the paper",
    )
    fl.add_argument("--out", type=Path, required=True, help="camera.json to write")
    fl.add_argument("--json", action="store_true", help="print the report as JSON")
    fl.set_defaults(func=run_floor)

    camera_track.register(steps)


def _board_options(p: argparse.ArgumentParser, *, required: bool) -> None:
    p.add_argument("--board", required=required, metavar="COLSxROWS", help="inner corners, e.g. 9x6")
    p.add_argument("--square", type=float, metavar="METRES", help="side of a square, metres")
    p.add_argument("--charuco", metavar="DICT", help="a ChArUco board with this ArUco dictionary")
    p.add_argument("--marker", type=float, metavar="METRES", help="ChArUco marker side, metres")


def _board(args: argparse.Namespace) -> Board:
    cols, rows = parse_board_size(args.board)
    if args.square is None:
        raise BadInput("--square is required with --board: the side of one square in metres.")
    _check_length("--square", args.square)
    if args.charuco:
        if args.marker is None:
            raise BadInput("--marker is required with --charuco: the side of one marker in metres.")
        _check_length("--marker", args.marker)
        if args.marker >= args.square:
            raise BadInput("--marker must be smaller than --square.")
        return CharucoBoard(cols, rows, args.square, args.marker, args.charuco)
    return Chessboard(cols, rows, args.square)


def _check_length(option: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0 or value >= 1:
        raise BadInput(f"{option} {value:g}: give the length in metres, e.g. 0.03 for 30 mm.")


def _progress(message: str) -> None:
    print(message, file=sys.stderr)


def _emit(report: str, data: dict[str, Any], as_json: bool) -> None:
    print(json.dumps(data, indent=2) if as_json else report)


def run_calibrate(args: argparse.Namespace) -> int:
    board = _board(args)
    paths = image_files(args.images)
    views, skipped = detect_views(paths, board, progress=_progress)
    result = calibrate_intrinsics(views, args.model, skipped=skipped)
    result.camera.save(args.out)
    report = "\n".join([*skipped, result.report(), f"wrote {args.out}"])
    data = {
        "out": str(args.out),
        "model": args.model,
        "rms_px": result.rms_px,
        "K": result.camera.K.tolist(),
        "dist": result.camera.dist.tolist(),
        "std": result.std,
        "views": result.view_rms,
        "dropped": result.dropped,
        "skipped": skipped,
        "coverage": result.coverage,
        "sparse_regions": result.sparse_regions,
    }
    _emit(report, data, args.json)
    return 0


def run_floor(args: argparse.Namespace) -> int:
    if (args.board is None) == (args.points is None):
        raise BadInput(
            "give either --board COLSxROWS --square M (a board on the floor) or --points FILE.csv."
        )
    if args.marker_height is not None and not (0 <= args.marker_height < 1):
        raise BadInput(f"--marker-height {args.marker_height:g}: give the height in metres, e.g. 0.03.")
    if args.square_std is not None and not (0 <= args.square_std < 0.01):
        raise BadInput(f"--square-std {args.square_std:g}: give the square's standard deviation in metres.")
    if not (0 <= args.board_thickness < 0.1):
        raise BadInput(f"--board-thickness {args.board_thickness:g}: give it in metres, e.g. 0.003.")
    camera = CameraModel.load(args.camera)
    image = read_image(args.image)
    size = (image.shape[1], image.shape[0])
    if size != camera.image_size:
        raise BadInput(
            f"{args.image} is {size[0]}x{size[1]} but {args.camera} was calibrated at "
            f"{camera.image_size[0]}x{camera.image_size[1]}: use the same camera mode."
        )
    view: BoardView | None = None
    if args.board is not None:
        view = detect_board(image, _board(args), str(args.image))
        _progress(f"{args.image}: {len(view.image_points)} corners")
        pixels, points = view.image_points, view.object_points.copy()
        points[:, 2] = args.board_thickness
        source = f"the board in {args.image}"
    else:
        pixels, points = load_floor_points(args.points)
        source = f"{len(points)} points of {args.points}"
    if args.fit == "paper":
        fit = fit_paper_single_view(
            pixels, points, size, initial=camera, marker_height=args.marker_height, source=source
        )
        out, report = fit.camera, fit.report()
        data: dict[str, Any] = {
            "fit": "paper",
            "rms_px": fit.rms_px,
            "floor_error_m": fit.floor_error_m,
            "floor_error_max_m": fit.floor_error_max_m,
            "params": dict(zip(fit.params.NAMES, fit.params.as_vector().tolist(), strict=True)),
            "std": fit.std,
            "warnings": [fit.warning],
        }
        _progress(f"warning: {fit.warning}")
    else:
        if view is not None:
            floor = floor_from_view(
                camera, view, board_thickness=args.board_thickness, marker_height=args.marker_height
            )
        else:
            floor = floor_from_points(camera, pixels, points, marker_height=args.marker_height, source=source)
        out, report = floor.camera, floor.report()
        data = {
            "fit": "extrinsics",
            "rms_px": floor.rms_px,
            "floor_error_m": floor.floor_error_m,
            "floor_error_max_m": floor.floor_error_max_m,
            "points": floor.n_points,
            "camera_centre_std": floor.centre_std.tolist(),
            "coverage": floor.coverage,
            "warnings": floor.warnings,
        }
    out.scale_std = _scale_std(args, out, data)
    data["scale_std"] = out.scale_std
    report += f"\nmetric scale: ± {100 * out.scale_std:.2g} % ({_scale_words(args)})"
    out.save(args.out)
    data.update({"out": str(args.out), "R": out.R.tolist() if out.R is not None else None,
                 "t": out.t.tolist() if out.t is not None else None,
                 "camera_centre": out.camera_centre().tolist(), "marker_height": out.marker_height})
    if args.marker_height is None:
        warnings_line = (
            "note: no --marker-height given: the tracker needs the LEDs' height above the floor."
        )
        report += "\n" + warnings_line
    _emit(report + f"\nwrote {args.out}", data, args.json)
    return 0


def _scale_std(args: argparse.Namespace, camera: CameraModel, data: dict[str, Any]) -> float:
    """The floor frame's relative scale uncertainty (vision/floor_scale.py), from whichever fit ran."""
    if data["fit"] == "paper":
        height_std = float(data["std"].get("z", 0.0))
    else:
        height_std = float(data["camera_centre_std"][2])
    square = args.square if args.board is not None else None
    return board_floor_scale(camera, height_std, square, args.square_std)


def _scale_words(args: argparse.Namespace) -> str:
    if args.board is None:
        return "the pose fit only: add the survey's own scale error"
    if args.square_std is None:
        return f"a printed square taken as {100 * UNMEASURED_PRINT:.1f} % off: measure it, give --square-std"
    return f"the square measured to {args.square_std * 1000:.3f} mm"


# --------------------------------------------------------------------------- capture

SIM_SQUARE = {False: 0.025, True: 0.06}  # the app's default boards: held in front, on the floor


def run_capture(args: argparse.Namespace) -> int:
    """Save `--count` frames, `--interval` s apart; Ctrl-C keeps what was saved and exits 130."""
    name = args.name or ("floor" if args.floor else "view")
    if not name or "/" in name or name.startswith("."):
        raise BadInput(f"--name {name!r}: give a plain file name prefix, e.g. view")
    count = args.count if args.count is not None else (None if args.interval is not None else 1)
    frames = _frames(args)
    out = _out_folder(args.out)
    written: list[Path] = []
    index = _next_index(out, name)
    try:
        while count is None or len(written) < count:
            if written and args.interval:
                time.sleep(args.interval)
            image = next(frames, None)
            if image is None:
                _progress(f"labtool: {args.camera} has no more frames")
                break
            path = out / f"{name}-{index:03d}.png"
            ok, encoded = cv2.imencode(".png", image)
            if not ok:
                raise CameraFailure(f"{args.camera}: a frame could not be encoded as PNG")
            write_atomic(path, encoded.tobytes())
            written.append(path)
            index += 1
            print(path, flush=True)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: {len(written)} image(s) saved in {out}") from None
    finally:
        close = getattr(frames, "close", None)
        if close is not None:
            close()
    if not written:
        raise CameraFailure(f"{args.camera} gave no frame: check the cable, the device number or the file")
    _progress(f"labtool: saved {len(written)} image(s) in {out}")
    return 0


def _frames(args: argparse.Namespace) -> Iterator[np.ndarray]:
    """The camera's frames: the simulated camera's board views, or what `open_source` delivers."""
    if args.camera.strip() == "sim":
        square = args.square if args.square is not None else SIM_SQUARE[args.floor]
        _check_length("--square", square)
        board = Chessboard(*parse_board_size(args.board), square)
        return _sim_frames(SimBoards(args.image_size, board, seed=args.seed), board, args.floor)
    if args.floor or args.square is not None:
        raise BadInput("--floor and --square shape the simulated camera's board: use them with --camera sim")
    return _source_frames(args.camera)


def _sim_frames(boards: SimBoards, board: Chessboard, floor: bool) -> Iterator[np.ndarray]:
    while True:
        yield boards.floor_view(board) if floor else boards.next_view()[1]


def _source_frames(spec: str) -> Iterator[np.ndarray]:
    with device_errors():
        source = open_source(spec)
    try:
        while True:
            with device_errors():
                item = source.read()
            if item is None:
                return
            yield item[1]
    finally:
        source.close()


def _out_folder(folder: Path) -> Path:
    if folder.exists() and not folder.is_dir():
        raise BadInput(f"--out {folder}: is not a folder; give the folder to save the images in")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WriteFailed(f"cannot create {folder}: {exc.strerror or exc}") from None
    return folder


def _next_index(folder: Path, name: str) -> int:
    """The number after the highest `name-NNN.png` already there: a second capture never overwrites."""
    taken = [p.stem.removeprefix(f"{name}-") for p in folder.glob(f"{name}-*.png")]
    numbers = [int(k) for k in taken if k.isdigit()]
    return max(numbers, default=-1) + 1
