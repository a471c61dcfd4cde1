"""CameraModel against the simulator's independent camera: projection, pixel -> plane, camera.json."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.sim.geometry import PinholeCamera
from labtool.errors import BadInput
from labtool.vision.camera_model import CameraModel, PaperCamera, rotation_from_angles


def _sim_camera(**kw) -> PinholeCamera:
    args = {"height": 2.0, "centre": (0.2, -0.1), "roll": 0.03, "pitch": -0.05, "yaw": 0.4, "k1": -0.2}
    args.update(kw)
    return PinholeCamera.overhead(**args)


def _model(sim: PinholeCamera, **kw) -> CameraModel:
    return CameraModel(sim.image_size, sim.K, sim.dist, model="paper", R=sim.R, t=sim.t, **kw)


@pytest.fixture(scope="module")
def floor_points() -> np.ndarray:
    rng = np.random.default_rng(4)
    return np.column_stack([rng.uniform(-0.6, 1.0, 300), rng.uniform(-0.7, 0.5, 300)])


def test_pixels_map_back_to_the_plane_at_their_height(floor_points):
    sim = _sim_camera()
    cam = _model(sim)
    for h in (0.0, 0.035, 0.06):
        pts = np.column_stack([floor_points, np.full(len(floor_points), h)])
        uv = sim.project(pts)  # the simulator's projection, not CameraModel's
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= 1023) & (uv[:, 1] >= 0) & (uv[:, 1] <= 767)
        assert inside.sum() > 100
        back = cam.pixels_to_plane(uv[inside], h)
        assert np.max(np.linalg.norm(back - pts[inside, :2], axis=1)) < 1e-6
        assert np.max(np.abs(cam.project(pts[inside]) - uv[inside])) < 1e-6


def test_undistortion_converges_in_the_image_corners():
    """OpenCV's default 5 iterations leave an error in the corners; ours must not."""
    sim = _sim_camera(k1=-0.3, dist=[-0.3, 0.08, 0.001, -0.001, 0.0])
    cam = CameraModel(sim.image_size, sim.K, sim.dist, model="full", R=sim.R, t=sim.t)
    corners = np.array([[0.0, 0.0], [1023.0, 0.0], [0.0, 767.0], [1023.0, 767.0]])
    x, y = sim.pixel_rays(corners[:, 0], corners[:, 1])
    assert np.max(np.abs(cam.normalised(corners) - np.column_stack([x, y]))) < 1e-9


def test_raised_points_mapped_to_z0_are_off_by_parallax(floor_points):
    sim = _sim_camera()
    cam = _model(sim)
    pts = np.column_stack([floor_points, np.full(len(floor_points), 0.06)])
    uv = sim.project(pts)
    wrong = cam.pixels_to_plane(uv, 0.0)
    err = np.linalg.norm(wrong - pts[:, :2], axis=1)
    # r * h / (Z - h): radial distance from the nadir scaled by the height ratio.
    nadir = sim.centre[:2]
    expected = np.linalg.norm(pts[:, :2] - nadir, axis=1) * 0.06 / (sim.centre[2] - 0.06)
    assert np.allclose(err, expected, rtol=0.02, atol=2e-4)


def test_camera_json_round_trip_keeps_everything(tmp_path):
    sim = _sim_camera()
    cam = _model(sim, marker_height=0.03, rms_px=0.12, floor_error_m=0.0008)
    cam.extra["operator"] = "ada"
    path = tmp_path / "camera.json"
    cam.save(path)
    data = json.loads(path.read_text())
    assert data["format"] == "labtool-camera" and data["version"] == 1
    assert data["image_size"] == [1024, 768] and data["model"] == "paper"
    assert len(data["dist"]) == 5 and np.array(data["K"]).shape == (3, 3)
    assert np.array(data["R"]).shape == (3, 3) and len(data["t"]) == 3
    assert data["operator"] == "ada"
    back = CameraModel.load(path)
    assert np.array_equal(back.K, cam.K) and np.array_equal(back.R, cam.R)
    assert np.array_equal(back.t, cam.t) and np.array_equal(back.dist, cam.dist)
    assert (back.marker_height, back.rms_px, back.floor_error_m) == (0.03, 0.12, 0.0008)
    assert back.extra == {"operator": "ada"}


def test_camera_json_without_floor_has_no_pose(tmp_path):
    cam = CameraModel((640, 480), [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]], [-0.1, 0, 0, 0, 0], "paper")
    path = tmp_path / "intrinsics.json"
    cam.save(path)
    data = json.loads(path.read_text())
    assert "R" not in data and "t" not in data
    back = CameraModel.load(path)
    assert not back.has_floor
    with pytest.raises(BadInput, match="camera floor"):
        back.pixels_to_plane(np.array([[100.0, 100.0]]))


def test_reads_the_spec_example(tmp_path):
    text = """{
      "format": "labtool-camera", "version": 1,
      "image_size": [1024, 768],
      "K": [[871.33, 0, 512], [0, 871.55, 384], [0, 0, 1]],
      "dist": [-0.190, 0, 0, 0, 0],
      "model": "paper",
      "R": [[1, 0, 0], [0, -1, 0], [0, 0, -1]],
      "t": [-0.702, 0.626, 1.654],
      "marker_height": 0.03, "rms_px": 0.12, "floor_error_m": 0.0008
    }"""
    path = tmp_path / "camera.json"
    path.write_text(text)
    cam = CameraModel.load(path)
    # The principal point looks straight down onto the nadir.
    c = cam.camera_centre()
    assert np.allclose(cam.pixels_to_plane(np.array([[512.0, 384.0]]), 0.0), [c[:2]])
    assert c[2] == pytest.approx(1.654)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"format": "something"}, "not a camera file"),
        ({"version": 2}, "version 2"),
        ({"K": [[1, 0], [0, 1]]}, "'K' must have shape"),
        ({"dist": [0.1, 0.2]}, "'dist' must have 5"),
        ({"dist": [0.1, 0, 0, 0, 0, 0, 0, 0]}, "'dist' must have 5"),
        ({"model": "fisheye"}, "'model'"),
        ({"dist": [-0.2, 0.01, 0, 0, 0]}, "k1 as its only"),
        ({"R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "not a rotation"),
        ({"t": None}, "'t'"),
        ({"marker_height": "high"}, "'marker_height' must be a number"),
    ],
)
def test_bad_camera_files_name_the_file_and_the_key(tmp_path, change, message):
    data = _model(_sim_camera()).to_dict()
    data.update(change)
    if change.get("t", 0) is None:
        del data["t"]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(BadInput, match=message) as info:
        CameraModel.load(path)
    assert str(path) in str(info.value)


def _not_a_camera_file(kind: str, folder: Path) -> Path:
    """A path named like a camera profile that holds something else (or nothing)."""
    path = folder / ("fig0.png" if kind == "image" else "camera.json")
    if kind == "image":
        cv2.imwrite(str(path), np.full((48, 64), 200, np.uint8))
    elif kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)  # nobody writes to it: a read would wait for ever
    elif kind == "huge":
        with open(path, "wb") as fh:
            fh.truncate(8 << 20)  # sparse: 8 MiB of zeros that cost no disk
    elif kind == "not json":
        path.write_text("{not json")
    elif kind == "deep":
        path.write_text("[" * 100_000)
    elif kind == "array":
        path.write_text("[1, 2, 3]")
    return path


@pytest.mark.parametrize(
    ("kind", "said"),
    [
        ("missing", "no such camera file"),
        ("image", "not UTF-8 text; is this really a camera file"),
        ("folder", "is a folder, not a camera file"),
        ("fifo", "is a named pipe, not a camera file"),
        ("huge", "more than the 1 MiB a camera file"),
        ("not json", "not valid JSON"),
        ("deep", "not a camera file"),
        ("array", "not a camera file"),
    ],
)
@pytest.mark.timeout(10)
def test_anything_but_a_camera_file_is_one_sentence_naming_it(tmp_path, kind, said):
    path = _not_a_camera_file(kind, tmp_path)
    with pytest.raises(BadInput, match=said) as info:
        CameraModel.load(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message


def test_paper_parameters_round_trip_and_mean_what_they_say():
    sim = _sim_camera()
    cam = _model(sim)
    p = cam.to_paper()
    assert p.k_r == pytest.approx(-0.2)
    assert p.position == pytest.approx((0.2, -0.1, 2.0))
    assert (p.roll, p.pitch, p.yaw) == pytest.approx((0.03, -0.05, 0.4))
    back = CameraModel.from_paper(p, cam.image_size)
    assert np.allclose(back.R, cam.R, atol=1e-12) and np.allclose(back.t, cam.t, atol=1e-12)
    assert np.allclose(back.K, cam.K) and np.allclose(back.dist, cam.dist)
    v = p.as_vector()
    assert v.shape == (11,) and PaperCamera.from_vector(v) == p


def test_level_camera_has_zero_angles():
    R = rotation_from_angles(0.0, 0.0, 0.0)
    assert np.allclose(R, np.diag([1.0, -1.0, -1.0]))
    cam = CameraModel(
        (640, 480), np.diag([500.0, 500.0, 1.0]), np.zeros(5), "paper", R=R, t=-R @ np.array([0.0, 0.0, 1.5])
    )
    p = cam.to_paper()
    assert max(abs(p.roll), abs(p.pitch), abs(p.yaw)) < 1e-12
    assert math.isclose(p.position[2], 1.5)


def test_full_model_cannot_become_paper():
    sim = _sim_camera(dist=[-0.2, 0.05, 0, 0, 0])
    cam = CameraModel(sim.image_size, sim.K, sim.dist, model="full", R=sim.R, t=sim.t)
    with pytest.raises(BadInput, match="full model"):
        cam.to_paper()
