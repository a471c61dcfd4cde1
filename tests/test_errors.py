"""The one place that turns the drivers' exceptions into labtool's (labtool.errors.device_error)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from drivers.camera import CameraError
from drivers.robot import RobotDisconnected, RobotLinkError, RobotTimeout
from labtool.errors import (
    BadInput,
    CameraFailure,
    Interrupted,
    RobotFailure,
    Terminated,
    camera_failure,
    device_error,
    device_errors,
)


@pytest.mark.parametrize("exc", [RobotLinkError("link"), RobotTimeout("no reply"), RobotDisconnected("gone")])
def test_robot_link_errors_become_robot_failures_with_the_drivers_sentence(exc):
    mapped = device_error(exc)
    assert isinstance(mapped, RobotFailure) and mapped.exit_code == 3 and str(mapped) == str(exc)


def test_camera_errors_become_camera_failures_and_the_rest_is_left_alone():
    mapped = device_error(CameraError("cannot open camera /dev/video9"))
    assert isinstance(mapped, CameraFailure) and mapped.exit_code == 4
    assert str(mapped) == "cannot open camera /dev/video9"
    already = BadInput("bad")
    assert device_error(already) is already
    assert device_error(ValueError("a bug")) is None


def test_the_context_manager_maps_and_keeps_the_cause():
    with pytest.raises(RobotFailure, match="no reply") as info, device_errors():
        raise RobotTimeout("no reply to 'B'")
    assert isinstance(info.value.__cause__, RobotTimeout)
    with pytest.raises(KeyError), device_errors():
        raise KeyError("a bug stays a bug")


def test_anything_a_camera_read_raises_is_a_camera_failure():
    unknown = camera_failure(OSError())
    assert isinstance(unknown, CameraFailure) and "OSError" in str(unknown)
    assert str(camera_failure(CameraError("unplugged"))) == "unplugged"


def test_interrupted_and_terminated_exit_codes():
    assert Interrupted("x").exit_code == 130
    assert Terminated("x").exit_code == 143 and isinstance(Terminated("x"), Interrupted)


def test_the_mapping_does_not_import_opencv_for_a_robot_only_command():
    code = (
        "import sys\n"
        "from labtool.errors import device_error\n"
        "from drivers.robot import RobotTimeout\n"
        "assert device_error(RobotTimeout('t')) is not None and device_error(ValueError()) is None\n"
        "print('drivers.camera' in sys.modules, 'cv2' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["False", "False"]
