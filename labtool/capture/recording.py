"""Where a capture run's session comes from: one folder, one manifest, for `labtool run` and the TUI alike.

Both front ends drive the same engine on the same rig, so they must describe
the run the same way in session.json (the robot and its nominal parameters,
the camera, the simulator's truth when there is one, which program wrote it)
and keep the camera calibration in use beside the data; a replay then needs
nothing but the folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from labtool.kinematics.profiles import RobotProfile
from labtool.session.writer import Writer

if TYPE_CHECKING:
    from labtool.capture.rig import Rig

DEFAULT_ROOT = Path("sessions")


def open_session(
    rig: Rig,
    profile: RobotProfile,
    *,
    path_kind: str,
    component: str,
    out: Path | None = None,
    root: Path = DEFAULT_ROOT,
) -> Writer:
    """A new session `Writer` for a run on `rig`: `out` exactly, or `root/<UTC time>-<path_kind>`.

    poses.csv keeps the LED pixels, so that a replay can re-map them through a new calibration.

    `component` names the front end ("run", "tui") in the manifest's software block.
    """
    robot = {
        "model": profile.model,
        "ticks_per_rev": profile.ticks_per_rev,
        "nominal": profile.nominal.as_dict(),
        **rig.robot_info,
    }
    manifest: dict[str, Any] = {
        "camera": rig.camera_info,
        "software": {"name": "labtool", "component": component},
    }
    if (simulation := rig.simulation_manifest()) is not None:
        manifest["simulation"] = simulation
    if out is not None:
        writer = Writer(out, session_id=out.name, robot=robot, manifest=manifest, pose_pixels=True)
    else:
        writer = Writer.create(root, path_kind, robot=robot, manifest=manifest, pose_pixels=True)
    writer.write_camera(rig.camera.to_dict())
    return writer
