"""Re-tracking a saved session through a (new) camera calibration.

The raw measurement of a camera is where the LEDs appeared in the image; the
floor poses in poses.csv are derived from it through the calibration in use at
the time. When the camera is recalibrated later (a better board, a measured
marker height), the stored LED pixels -- or the stored video -- give the
poses that calibration would have produced, and the session can be
re-estimated without driving the robot again. The folder is never modified:
the re-tracked poses live in memory; only the derived results.json is
rewritten.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from drivers.camera import VideoFileSource
from labtool.errors import BadInput, CameraFailure, device_errors
from labtool.files.reading import open_regular
from labtool.kinematics.marker import MarkerMount
from labtool.session.data import PoseData, SessionData
from labtool.session.format import CAMERA, FRAMES, VIDEO_LIMIT
from labtool.vision.camera_model import CameraModel
from labtool.vision.tag_tracker import TagGeometry
from labtool.vision.tracker import MarkerGeometry, poses_from_pixels
from labtool.vision.trackers import geometry_of, marker_record, tracker_for


def marker_geometry(
    data: SessionData, camera: CameraModel, height: float | None = None
) -> MarkerGeometry | TagGeometry:
    """The marker as the session recorded it (labtool run writes camera.marker into the manifest): its
    LEDs or its tag, at `height` when given, else the recorded one, else the camera file's."""
    info = (data.manifest.get("camera") or {}).get("marker")
    if not isinstance(info, dict) or ("separation" not in info and "tag" not in info):
        raise BadInput(
            f"session {data.id} does not record its marker geometry (camera.marker in session.json); "
            "it cannot be re-tracked"
        )
    try:
        if height is None:
            height = float(info["height"]) if info.get("height") is not None else camera.marker_height
        if "tag" in info:
            mount = MarkerMount.from_record(info)
            if mount is None or mount.tag is None:
                raise ValueError
            return TagGeometry.of(mount, height)
        return MarkerGeometry(
            separation=float(info["separation"]),
            height=height,
            axle_offset=tuple(float(v) for v in info.get("axle_offset", (0.0, 0.0))),  # type: ignore[arg-type]
            heading_offset=float(info.get("heading_offset", 0.0)),
        )
    except (TypeError, ValueError):
        raise BadInput(f"session {data.id}: camera.marker in session.json is not readable") from None


def load_calibration(data: SessionData, calibration: Path | None) -> tuple[CameraModel, str]:
    if calibration is not None:
        return CameraModel.load(calibration), str(calibration)
    if data.camera is None or data.folder is None:
        raise BadInput(
            f"session {data.id} has no camera.json: give the new calibration with --calibration FILE"
        )
    return CameraModel.from_dict(data.camera, source=str(data.folder / CAMERA)), str(data.folder / CAMERA)


SOURCES = ("auto", "pixels", "video")


def retrack(
    data: SessionData,
    camera: CameraModel,
    marker: MarkerMount | None = None,
    *,
    marker_height: float | None = None,
    source: str = "auto",
) -> tuple[SessionData, dict[str, Any]]:
    """The session with its poses re-derived through `camera` -- and `marker`, when given, instead of
    the marker it recorded; on the plane at `marker_height`, when given -- and a note of what was
    done. The session in memory then records the marker its new poses assume (camera.marker), which
    is what the estimation reads.

    `source` says from what: `pixels` re-maps the pixels poses.csv kept (exact and fast: the same
    detections, a new calibration or mount); `video` tracks the frames the session kept (`labtool
    run --record-video`) again, which a new tracker needs; `auto` takes the pixels when there are
    any and the marker keeps its kind (a tag's are the midpoints of its back and front edges), else
    the video: an LED session re-tracked as a tag, or the reverse, needs its video."""
    if source not in SOURCES:
        raise BadInput(f"--source {source}: choose {', '.join(SOURCES)}")
    recorded = marker_geometry(data, camera, marker_height)
    geometry: MarkerGeometry | TagGeometry = recorded
    if marker is not None:
        geometry = geometry_of(marker, recorded.height)
        if isinstance(geometry, MarkerGeometry) and isinstance(recorded, MarkerGeometry):
            geometry = replace(geometry, front=recorded.front, back=recorded.back)
    same_kind = isinstance(geometry, TagGeometry) == isinstance(recorded, TagGeometry)
    poses = data.poses
    has_pixels = poses.pixels is not None and np.isfinite(poses.pixels).any()
    if source == "pixels" and not (has_pixels and same_kind):
        raise BadInput(
            f"session {data.id} keeps no pixel columns of this kind of marker in poses.csv: "
            "re-track its video with --source video"
        )
    if same_kind and has_pixels and source != "video":
        assert poses.pixels is not None
        px = poses.pixels
        pair = geometry.pixel_pair() if isinstance(geometry, TagGeometry) else geometry
        remapped = poses_from_pixels(camera, pair, px[:, 0], px[:, 1], px[:, 2], px[:, 3])
        status = np.asarray(remapped.status, dtype="<U8")
        new = PoseData(poses.t, remapped.x, remapped.y, remapped.theta, status, poses.pixels, poses.extra)
        source = "pixels"
    else:
        why = "" if same_kind else (
            f"its pixels are of {'a tag' if isinstance(recorded, TagGeometry) else 'LEDs'} and cannot be "
            "re-mapped as another kind of marker; "
        )
        new = _retrack_video(data, camera, geometry, why)
        source = "video"
    ok_before, ok_after = int(poses.is_ok.sum()), int(new.is_ok.sum())
    note: dict[str, Any] = {"source": source, "poses_ok_before": ok_before, "poses_ok_after": ok_after}
    manifest = data.manifest
    if marker is not None or marker_height is not None:
        if marker is not None:
            note["marker"] = marker.as_dict()
        if marker_height is not None:
            note["marker_height"] = marker_height
        height = geometry.height if geometry.height is not None else camera.marker_height
        info = marker_record(geometry, height)
        manifest = {**manifest, "camera": {**(manifest.get("camera") or {}), "marker": info}}
    return replace(data, poses=new, camera=camera.to_dict(), manifest=manifest), note


def _retrack_video(
    data: SessionData, camera: CameraModel, geometry: MarkerGeometry | TagGeometry, why: str = ""
) -> PoseData:
    folder = data.folder
    videos = sorted(folder.glob("video.*")) if folder is not None else []
    if not videos or folder is None or not (folder / FRAMES).exists():
        raise BadInput(
            f"session {data.id}: {why or 'it keeps no LED pixel columns in poses.csv and '}"
            "there is no video with frames.csv; it cannot be re-tracked ('labtool run --record-video' "
            "keeps the frames)"
        )
    # OpenCV opens by name and would wait on a FIFO or follow a link: the file is checked first.
    open_regular(videos[0], limit=VIDEO_LIMIT, what="video", inside=folder).close()
    with device_errors():
        source = VideoFileSource(videos[0], frames_csv=folder / FRAMES)
    tracker = tracker_for(camera, geometry)
    rows = []
    try:
        with device_errors():
            while (item := source.read()) is not None:
                rows.append(tracker.update(*item))
    finally:
        source.close()
    if not rows:
        raise CameraFailure(f"{videos[0]} holds no frames")
    t = np.array([r.t for r in rows])
    pixels = np.array([[r.u_front, r.v_front, r.u_back, r.v_back] for r in rows])
    return PoseData(
        t,
        np.array([r.x for r in rows]),
        np.array([r.y for r in rows]),
        np.array([r.theta for r in rows]),
        np.array([r.status for r in rows], dtype="<U8"),
        pixels,
    )
