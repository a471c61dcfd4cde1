"""Step 1, Setup: which robot (a port and baud rate, or the simulated one), its marker, which camera.

The port is typed, not only picked: a device (/dev/ttyUSB0), its stable name under
/dev/serial/by-id/, a `socket://HOST:PORT` or `rfc2217://HOST:PORT` URL, or the
pseudo-terminal `labtool mock-robot --pty` prints; the ports found are offered as the
field's completion (→ takes it) and listed under it. Focus starts on the robot choice,
where the arrows move between the two kinds, so that Down-Enter cannot press Connect by
accident. Enter in a field does what the field is for: the port connects, the camera
source is checked. The marker's fields (LED separation, the LED midpoint's offset from the
axle midpoint, its yaw; or a printed tag, DICT:ID:SIZE, whose centre the offset places) start
from the robot profile; the run's tracker uses what they say, and "Save robot profile" writes
the profile with them (docs/profiles.md).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, VerticalScroll
from textual.suggester import SuggestFromList
from textual.widgets import Button, Input, Label, RadioSet, Select, Static

from labtool.errors import BadInput
from labtool.kinematics.marker import MarkerMount, TagSpec
from labtool.tui.choices import RobotChoice
from labtool.tui.messages import CameraChecked, PortsListed, RobotChecked, WorkFailed, failure_text
from labtool.tui.screens.base import StepScreen
from labtool.tui.widgets.toggles import Check, Radio
from protocols.khepera import BAUD_RATES

PORT_HINT = "/dev/ttyUSB0, /dev/serial/by-id/..., socket://host:port"


class SetupScreen(StepScreen):
    STEP = "setup"
    AUTO_FOCUS = "#robot-kind"
    BINDINGS: ClassVar[list[BindingType]] = [
        *StepScreen.BINDINGS,
        Binding("c", "connect", "Connect"),
        Binding("r", "refresh_ports", "Ports"),
    ]

    def compose_body(self) -> ComposeResult:
        robot, camera = self.state.robot, self.state.camera
        with Horizontal(id="setup-columns"):
            with VerticalScroll(classes="panel", id="robot-panel") as panel:
                panel.border_title = "Robot"
                with RadioSet(id="robot-kind", compact=True):
                    yield Radio("Simulated Khepera II", value=robot.simulated, id="robot-sim")
                    yield Radio("Khepera II on a port", value=not robot.simulated, id="robot-serial")
                with Horizontal(classes="row"):
                    yield Label("port", classes="label")
                    yield Input(robot.port, placeholder=PORT_HINT, id="port", compact=True)
                yield Static("looking for serial ports...", id="ports-found", classes="hint", markup=False)
                with Horizontal(classes="row"):
                    yield Label("baud", classes="label")
                    yield Select[int](
                        [(str(b), b) for b in BAUD_RATES],
                        value=robot.baud,
                        allow_blank=False,
                        id="baud",
                        compact=True,
                    )
                yield Check("RTS/CTS (radio base)", robot.rtscts, id="rtscts", compact=True)
                yield Check("simulated robot in real time", robot.realtime, id="realtime", compact=True)
                yield Button("Connect (c)", id="connect", variant="primary", compact=True)
                yield Static("not connected", id="robot-status", classes="status", markup=False)
                yield from self.compose_marker()
            with VerticalScroll(classes="panel", id="camera-panel") as panel:
                panel.border_title = "Camera"
                with RadioSet(id="camera-kind", compact=True):
                    yield Radio("Simulated camera", value=camera.simulated, id="camera-sim")
                    yield Radio(
                        "Device, video file or folder", value=not camera.simulated, id="camera-device"
                    )
                yield Input(
                    camera.source,
                    placeholder="0, /dev/video0, run.mp4 or a folder",
                    id="camera-source",
                    compact=True,
                )
                yield Check(
                    "record video (raw frames beside the session)",
                    camera.record_video,
                    id="record-video",
                    compact=True,
                )
                yield Button("Check camera", id="check-camera", compact=True)
                yield Static(
                    self.state.camera_status or "not checked",
                    id="camera-status",
                    classes="status",
                    markup=False,
                )
        yield Static(
            "The simulated robot and camera run the real driver and tracker against a simulated lab.",
            id="setup-hint",
            classes="hint",
        )
        with Horizontal(classes="nav"):
            yield Button("Next: camera ›", id="next", compact=True)

    def compose_marker(self) -> ComposeResult:
        """The marker on the robot as the run's tracker will use it, measured the way one measures it."""
        mount = self.state.robot.marker or self.lab.profile.marker
        # Ahead and left: the LED midpoint from the wheel-axle midpoint; yaw: the LED line against the
        # heading (docs/camera.md).
        yield Static("marker (robot profile), mm and °", id="marker-info", classes="hint", markup=False)
        for key, label, value in (
            ("sep", "LEDs mm", mount.separation * 1000),
            ("forward", "ahead mm", mount.forward * 1000),
            ("left", "left mm", mount.left * 1000),
            ("yaw", "yaw °", math.degrees(mount.yaw)),
        ):
            with Horizontal(classes="row"):
                yield Label(label, classes="label")
                yield Input(f"{value:g}", id=f"marker-{key}", compact=True)
        with Horizontal(classes="row"):
            yield Label("tag", classes="label")
            tag = mount.tag.text if mount.tag is not None else ""
            yield Input(tag, placeholder="LEDs, or DICT_4X4_50:7:0.05", id="marker-tag", compact=True)
        with Horizontal(classes="row"):
            yield Input(f"{self.lab.profile.model}.toml", id="robot-profile-path", compact=True)
            yield Button("Save robot profile", id="save-robot-profile", compact=True)
        yield Static(self._marker_text(mount), id="marker-status", classes="status", markup=False)

    @staticmethod
    def _marker_text(mount: MarkerMount) -> str:
        if mount.tag is not None:
            return f"the tracker uses: {mount.tag.describe()}, its centre {mount.describe()}"
        return f"the tracker uses: LEDs {mount.separation * 1000:g} mm apart, {mount.describe()}"

    def on_mount(self) -> None:
        super().on_mount()
        self._sync_enabled()
        self.action_refresh_ports()

    # -- choices
    @on(RadioSet.Changed, "#robot-kind")
    def _robot_kind(self, event: RadioSet.Changed) -> None:
        self.state.robot.simulated = event.pressed.id == "robot-sim"
        if self.state.robot.simulated != self.state.camera.simulated:
            # The simulated camera only sees the simulated robot (and a real camera the real one).
            # Pressed from a timer: this handler runs with the radio buttons' Changed messages held
            # back (the robot's RadioSet prevents them), so the camera's RadioSet would never hear.
            camera = self.query_one("#camera-sim" if self.state.robot.simulated else "#camera-device", Radio)
            self.set_timer(0.01, lambda: setattr(camera, "value", True))
        self.state.firmware = None
        self.state.robot.position_targets = None
        self._robot_status("not connected")
        self._sync_enabled()

    @on(RadioSet.Changed, "#camera-kind")
    def _camera_kind(self, event: RadioSet.Changed) -> None:
        self.state.camera.simulated = event.pressed.id == "camera-sim"
        self.state.camera_status = None
        self._status("#camera-status", "not checked")
        self._sync_enabled()

    @on(Input.Changed, "#port")
    def _port(self, event: Input.Changed) -> None:
        self._take_port(event.value)

    def _take_port(self, text: str) -> None:
        if text.strip() != self.state.robot.port:
            self.state.robot.port = text.strip()
            self.state.firmware = None
            self.state.robot.position_targets = None

    @on(Select.Changed, "#baud")
    def _baud(self, event: Select.Changed) -> None:
        if event.value is not Select.BLANK:
            self.state.robot.baud = int(event.value)  # type: ignore[arg-type]

    @on(Check.Changed, "#rtscts")
    def _rtscts(self, event: Check.Changed) -> None:
        if event.value != self.state.robot.rtscts:
            self.state.robot.rtscts = event.value
            self.state.firmware = None  # connected with the other setting: connect again
            self.state.robot.position_targets = None

    @on(Check.Changed, "#record-video")
    def _record_video(self, event: Check.Changed) -> None:
        self.state.camera.record_video = event.value

    @on(Check.Changed, "#realtime")
    def _realtime(self, event: Check.Changed) -> None:
        self.state.robot.realtime = event.value

    @on(Input.Changed, "#camera-source")
    def _source(self, event: Input.Changed) -> None:
        self.state.camera.source = event.value.strip()

    @on(Input.Changed, "#marker-sep")
    @on(Input.Changed, "#marker-forward")
    @on(Input.Changed, "#marker-left")
    @on(Input.Changed, "#marker-yaw")
    @on(Input.Changed, "#marker-tag")
    def _marker(self) -> None:
        try:
            mount = self._read_marker()
        except BadInput as exc:
            self._status("#marker-status", str(exc), error=True)
            return
        self.state.robot.marker = mount
        self._status("#marker-status", self._marker_text(mount))

    def _read_marker(self) -> MarkerMount:
        """The fields as a mount (a tag, when its field names one: then the LEDs' separation is not
        used); a field that is not a number, or a mount that is not one, is one sentence."""
        values = []
        for key in ("sep", "forward", "left", "yaw"):
            text = self.query_one(f"#marker-{key}", Input).value.strip()
            try:
                values.append(float(text))
            except ValueError:
                raise BadInput(
                    f"marker {key}: '{text}' is not a number (millimetres, the yaw in degrees)"
                ) from None
        sep, forward, left, yaw = values
        text = self.query_one("#marker-tag", Input).value.strip()
        tag = TagSpec.parse(text) if text else None
        return MarkerMount(sep / 1000, forward / 1000, left / 1000, math.radians(yaw), tag)

    @on(Input.Submitted, "#robot-profile-path")
    @on(Button.Pressed, "#save-robot-profile")
    def action_save_robot_profile(self) -> None:
        from labtool.tui.lab import save_robot_profile

        text = self.query_one("#robot-profile-path", Input).value.strip()
        path = Path(text or f"{self.lab.profile.model}.toml").expanduser()
        try:
            mount = self._read_marker()
            save_robot_profile(self.lab.profile, mount, path)
        except Exception as exc:  # a file the operator named: a sentence, never the end of the app
            self._status("#marker-status", failure_text(exc), error=True)
            self.lab.report_failure(WorkFailed.of("robot profile", exc))
            return
        self.state.robot.marker = mount
        self._status("#marker-status", f"saved {path}: labtool run --profile {path} uses this marker")

    def _sync_enabled(self) -> None:
        serial = not self.state.robot.simulated
        self.query_one("#port").disabled = not serial
        self.query_one("#baud").disabled = not serial
        self.query_one("#rtscts").disabled = not serial
        self.query_one("#realtime").disabled = serial
        self.query_one("#camera-source").disabled = self.state.camera.simulated

    # -- actions
    @on(Input.Submitted, "#port")
    @on(Button.Pressed, "#connect")
    def action_connect(self) -> None:
        # The port as the field shows it now (an Enter may come before the field's last change is
        # taken in), and a copy of the choice for the worker thread, which must not read the
        # state the screen goes on changing.
        self._take_port(self.query_one("#port", Input).value)
        self._robot_status(f"connecting to the {self.state.robot.describe()}...")
        self._connect(replace(self.state.robot))

    @on(Input.Submitted, "#camera-source")
    @on(Button.Pressed, "#check-camera")
    def action_check_camera(self) -> None:
        self._status("#camera-status", "checking...")
        self._check_camera()

    @on(Button.Pressed, "#next")
    def _next(self) -> None:
        self.lab.action_next_step()

    def action_refresh_ports(self) -> None:
        self._list_ports()

    @work(thread=True, exclusive=True, group="setup-ports")
    def _list_ports(self) -> None:
        from labtool.tui.lab import list_serial_ports  # devices and OpenCV: after the first screen

        try:
            self.post_message(PortsListed(list_serial_ports()))
        except Exception as exc:  # pyserial's listing can fail on odd systems; it must not take the app
            self.post_message(WorkFailed("ports", f"could not list the serial ports: {exc}"))

    @work(thread=True, exclusive=True, group="setup-robot")
    def _connect(self, robot: RobotChoice) -> None:
        from labtool.tui.lab import check_robot

        try:
            probe = check_robot(robot, self.lab.profile)
        except Exception as exc:
            self.post_message(WorkFailed.of("connect", exc))
            return
        self.post_message(RobotChecked(probe.firmware, None if robot.simulated else probe.position_targets))

    @work(thread=True, exclusive=True, group="setup-camera")
    def _check_camera(self) -> None:
        from labtool.tui.lab import check_camera

        try:
            self.post_message(CameraChecked(check_camera(self.state.camera)))
        except Exception as exc:
            self.post_message(WorkFailed.of("camera", exc))

    # -- results
    def on_ports_listed(self, message: PortsListed) -> None:
        devices = [device for device, _ in message.ports]
        self.query_one("#port", Input).suggester = SuggestFromList(devices, case_sensitive=True)
        found = self.query_one("#ports-found", Static)
        if message.ports:
            listed = ", ".join(f"{device} ({desc})" if desc and desc != "n/a" else device
                               for device, desc in message.ports)
            found.update(f"found: {listed} (→ completes; r: look again)")
        else:
            found.update("no serial port found (r: look again); a URL or a pty works too")

    def on_robot_checked(self, message: RobotChecked) -> None:
        self.state.firmware = message.firmware
        self.state.robot.position_targets = message.position_targets
        self.refresh_view()
        if self.state.camera.simulated and self.state.camera_status is None:
            self.action_check_camera()
        self.lab.mark_done("setup")
        self.update_steps()

    def on_camera_checked(self, message: CameraChecked) -> None:
        self.state.camera_status = message.description
        self._status("#camera-status", message.description)

    def on_work_failed(self, message: WorkFailed) -> None:
        if message.what == "connect":
            self._robot_status(f"not connected: {message.message}", error=True)
        elif message.what == "camera":
            self._status("#camera-status", message.message, error=True)
        elif message.what == "ports":
            self.query_one("#ports-found", Static).update(message.message)
        # ... and the message goes on to the app, which raises the one notification

    def _robot_status(self, text: str, *, error: bool = False) -> None:
        self._status("#robot-status", text, error=error)

    def _status(self, selector: str, text: str, *, error: bool = False) -> None:
        widget = self.query_one(selector, Static)
        widget.update(text)
        widget.set_class(error, "-error")

    def refresh_view(self) -> None:
        if self.state.firmware:
            robot = self.state.robot
            drive = {
                "horizon": "drives with position targets: the robot stops by itself if this computer dies",
                "speed": "drives with wheel speeds"
                + ("" if robot.simulated else ": its firmware refuses position targets (C)"),
            }[robot.drive]
            self._robot_status(f"connected: firmware {self.state.firmware}; {drive}")
