"""Step 2, Camera: intrinsics from board views, the floor pose, the camera profile, a live tracker check.

Enter in a field does what it is for: in the board's fields it captures a view, in the folder
field it loads the folder's images, in the floor board's and the LEDs' fields it solves the
floor pose, in the profile's it loads the profile named (or saves under that name when there is
none). With the simulated camera the calibration is a rehearsal: runs track with the simulated
camera's exact model unless "simulated runs track with this profile" is ticked.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Button, DataTable, Input, Label, Select, Static
from textual.worker import get_current_worker

from labtool.capture.sim_boards import SimBoards
from labtool.errors import BadInput, LabtoolError
from labtool.tui.lab import (
    add_view,
    arena_for,
    calibrate,
    describe_pose,
    grab_frame,
    load_profile_file,
    load_views,
    marker_height,
    open_lab_rig,
    preview_poses,
    save_profile,
    sim_calibration_note,
    solve_floor,
)
from labtool.tui.messages import (
    FloorSolved,
    ProfileChanged,
    TrackerPreview,
    ViewsChanged,
    WorkFailed,
    failure_text,
)
from labtool.tui.screens.base import StepScreen
from labtool.tui.widgets.plots import FloorPlot
from labtool.tui.widgets.toggles import Check
from labtool.vision.calibration import MIN_VIEWS, parse_board_size
from labtool.vision.tracker import TrackResult

PREVIEW_PERIOD = 0.25  # s between preview updates (wall)


class CalibrationScreen(StepScreen):
    STEP = "camera"
    AUTO_FOCUS = "#capture"
    BINDINGS: ClassVar[list[BindingType]] = [
        *StepScreen.BINDINGS,
        Binding("c", "capture", "Capture"),
        Binding("f", "floor", "Floor"),
        Binding("p", "preview", "Preview"),
    ]

    def __init__(self) -> None:
        super().__init__()
        self._boards: SimBoards | None = None
        self._boards_key: tuple[object, ...] | None = None
        self._busy = False
        self._previewing = False

    def compose_body(self) -> ComposeResult:
        work_ = self.state.calibration
        with Horizontal(id="camera-columns"):
            with VerticalScroll(classes="panel", id="intrinsics-panel") as panel:
                panel.border_title = "Camera calibration"
                with Horizontal(classes="row"):
                    yield Label("board", classes="label")
                    yield Input(f"{work_.board[0]}x{work_.board[1]}", id="board-size", compact=True)
                    yield Label(" square m", classes="label")
                    yield Input(f"{work_.board[2]:g}", id="board-square", compact=True)
                    yield Select(
                        [("paper model (k1)", "paper"), ("full model", "full")],
                        value=work_.model,
                        allow_blank=False,
                        id="model",
                        compact=True,
                    )
                with Horizontal(classes="row"):
                    yield Button("Capture (c)", id="capture", compact=True)
                    yield Input(placeholder="or a folder of board images", id="views-folder", compact=True)
                    yield Button("Load", id="load-views", compact=True)
                yield DataTable(id="views", cursor_type="row", zebra_stripes=True)
                yield Static("no views yet", id="intrinsics-status", classes="status", markup=False)
                with Horizontal(classes="row"):
                    yield Label("floor board", classes="label")
                    yield Input(
                        f"{work_.floor_board[0]}x{work_.floor_board[1]}", id="floor-size", compact=True
                    )
                    yield Input(f"{work_.floor_board[2]:g}", id="floor-square", compact=True)
                    yield Label(" LEDs mm", classes="label")
                    yield Input(f"{marker_height(work_) * 1000:g}", id="marker-height", compact=True)
                with Horizontal(classes="row"):
                    yield Button("Floor pose (f)", id="floor", compact=True)
                yield Static("no floor pose yet", id="floor-status", classes="status", markup=False)
                with Horizontal(classes="row"):
                    yield Label("profile", classes="label")
                    yield Input("camera.json", id="profile-path", compact=True)
                    yield Button("Save", id="save-profile", compact=True)
                    yield Button("Load", id="load-profile", compact=True)
                yield Check(
                    "simulated runs track with this profile",
                    work_.use_on_sim,
                    id="use-on-sim",
                    compact=True,
                )
            with VerticalScroll(classes="panel", id="preview-panel") as panel:
                panel.border_title = "Tracker preview"
                yield FloorPlot(id="preview-plot")
                yield Static("press p to see the marker on the floor map", id="preview-status", markup=False)
                yield Button("Start preview (p)", id="preview", compact=True)
        with Horizontal(classes="nav"):
            yield Button("Next: path ›", id="next", compact=True)

    def on_mount(self) -> None:
        super().on_mount()
        table = self.query_one("#views", DataTable)
        table.add_columns("view", "corners", "RMS px")
        self._draw_preview(None)

    def on_screen_suspend(self) -> None:
        self.action_stop_preview()

    # -- inputs
    def _board(self, size_id: str, square_id: str, what: str) -> tuple[int, int, float]:
        cols, rows = parse_board_size(self.query_one(size_id, Input).value, what=f"the {what} size")
        text = self.query_one(square_id, Input).value.strip()
        try:
            square = float(text)
        except ValueError:
            square = math.nan
        if not 0 < square < 1:  # NaN and inf too
            raise BadInput(f"the {what}'s square {text!r}: give its side in metres, e.g. 0.025")
        return (cols, rows, square)

    def _read_inputs(self) -> None:
        work_ = self.state.calibration
        board = self._board("#board-size", "#board-square", "board")
        if board != work_.board:
            work_.board = board
            work_.reset_views()
        work_.floor_board = self._board("#floor-size", "#floor-square", "floor board")
        text = self.query_one("#marker-height", Input).value.strip()
        try:
            height = float(text) / 1000.0
        except ValueError:
            height = math.nan
        if not 0 <= height < 1:  # NaN and inf too
            raise BadInput(f"the LEDs' height {text!r}: give it in millimetres above the floor, e.g. 35")
        work_.marker_height = height
        model = self.query_one("#model", Select).value
        if model in ("paper", "full") and model != work_.model:
            work_.model = str(model)
            work_.intrinsics = None

    def _sim_boards(self) -> SimBoards:
        camera = self.state.camera
        key = (camera.image_size, self.state.calibration.board, self.state.robot.seed)
        if self._boards is None or self._boards_key != key:
            self._boards = SimBoards(
                camera.image_size, self.state.calibration.chessboard(), seed=self.state.robot.seed
            )
            self._boards_key = key
        return self._boards

    def _start(self, what: str) -> bool:
        """Read the inputs and claim the calibration worker; False (with a notification) if not possible."""
        if self._busy:
            self.notify("still working on the last step; wait a moment", severity="warning")
            return False
        try:
            self._read_inputs()
        except LabtoolError as exc:
            self.lab.report_failure(WorkFailed(what, str(exc)))
            return False
        self._busy = True
        return True

    # -- actions
    @on(Input.Submitted, "#board-size")
    @on(Input.Submitted, "#board-square")
    @on(Button.Pressed, "#capture")
    def action_capture(self) -> None:
        if self._start("calibration"):
            self.query_one("#intrinsics-status", Static).update("capturing a view...")
            self._capture(
                self._sim_boards() if self.state.camera.simulated else None, self.state.camera.source
            )

    @on(Input.Submitted, "#views-folder")
    @on(Button.Pressed, "#load-views")
    def action_load_views(self) -> None:
        folder = self.query_one("#views-folder", Input).value.strip()
        if not folder:
            self.notify("type the folder of board images first (beside Capture)", severity="warning")
            return
        if self._start("calibration"):
            self.query_one("#intrinsics-status", Static).update(f"finding the board in {folder}...")
            self._load(Path(folder).expanduser())

    @on(Input.Submitted, "#floor-size")
    @on(Input.Submitted, "#floor-square")
    @on(Input.Submitted, "#marker-height")
    @on(Button.Pressed, "#floor")
    def action_floor(self) -> None:
        if self._start("floor"):
            self.query_one("#floor-status", Static).update("solving the floor pose...")
            self._floor(self._sim_boards() if self.state.camera.simulated else None, self.state.camera.source)

    def _profile_path(self) -> Path:
        return Path(self.query_one("#profile-path", Input).value.strip() or "camera.json").expanduser()

    @on(Button.Pressed, "#save-profile")
    def action_save_profile(self) -> None:
        path = self._profile_path()
        try:
            save_profile(self.state.calibration, path)
        except Exception as exc:  # a file the operator named: a sentence, never the end of the app
            self._profile_failed(exc)
            return
        self.post_message(ProfileChanged(path, loaded=False))

    @on(Button.Pressed, "#load-profile")
    def action_load_profile(self) -> None:
        path = self._profile_path()
        try:
            load_profile_file(self.state.calibration, path)
        except Exception as exc:
            self._profile_failed(exc)
            return
        self.post_message(ProfileChanged(path, loaded=True))

    @on(Input.Submitted, "#profile-path")
    def _profile_entered(self) -> None:
        """Enter: load the profile named if there is one, else save the calibration under that name."""
        if self._profile_path().exists():
            self.action_load_profile()
        else:
            self.action_save_profile()

    def _profile_failed(self, exc: Exception) -> None:
        self.query_one("#floor-status", Static).update(failure_text(exc))
        self.query_one("#floor-status", Static).set_class(True, "-error")
        self.lab.report_failure(WorkFailed.of("profile", exc))

    @on(Check.Changed, "#use-on-sim")
    def _use_on_sim(self, event: Check.Changed) -> None:
        self.state.calibration.use_on_sim = event.value
        self._show_floor()
        self.lab.camera_changed()

    @on(Button.Pressed, "#preview")
    def action_preview(self) -> None:
        if self._previewing:
            self.action_stop_preview()
            return
        if self.state.run.active:
            self.notify("a run is using the robot and the camera", severity="warning")
            return
        self._previewing = True
        self.query_one("#preview", Button).label = "Stop preview (p)"
        self.query_one("#preview-status", Static).update("opening the camera...")
        self._preview()

    @on(Button.Pressed, "#next")
    def _next(self) -> None:
        self.lab.action_next_step()

    def action_stop_preview(self) -> None:
        if self._previewing:
            self._previewing = False
            self.workers.cancel_group(self, "preview")
            self.query_one("#preview", Button).label = "Start preview (p)"

    # -- workers
    @work(thread=True, group="calibration")
    def _capture(self, boards: SimBoards | None, source: str) -> None:
        work_ = self.state.calibration
        try:
            name, image = (
                boards.next_view() if boards else (f"view {len(work_.views) + 1:02d}", grab_frame(source))
            )
            add_view(work_, name, image)
            intrinsics = calibrate(work_) if len(work_.views) >= MIN_VIEWS else None
            self.post_message(ViewsChanged([name], intrinsics))
        except Exception as exc:
            self.post_message(ViewsChanged([], work_.intrinsics, note=failure_text(exc)))

    @work(thread=True, group="calibration")
    def _load(self, folder: Path) -> None:
        work_ = self.state.calibration
        try:
            views = load_views(work_, folder)
            intrinsics = calibrate(work_) if len(work_.views) >= MIN_VIEWS else None
            self.post_message(ViewsChanged([v.name for v in views], intrinsics))
        except Exception as exc:
            self.post_message(ViewsChanged([], work_.intrinsics, note=failure_text(exc)))

    @work(thread=True, group="calibration")
    def _floor(self, boards: SimBoards | None, source: str) -> None:
        work_ = self.state.calibration
        try:
            image = boards.floor_view(work_.chessboard(floor=True)) if boards else grab_frame(source)
            self.post_message(FloorSolved(solve_floor(work_, image)))
        except Exception as exc:
            self.post_message(WorkFailed.of("floor", exc))

    @work(thread=True, group="preview")
    def _preview(self) -> None:
        worker = get_current_worker()
        state = self.state
        try:
            rig = open_lab_rig(state.robot, state.camera, state.calibration, self.lab.profile)
        except Exception as exc:
            self.post_message(WorkFailed.of("preview", exc))
            self.post_message(TrackerPreview(None, running=False))
            return
        try:
            while not worker.is_cancelled:
                results = preview_poses(rig, PREVIEW_PERIOD)
                if results:
                    self.post_message(TrackerPreview(results[-1]))
                if rig.fast:
                    time.sleep(PREVIEW_PERIOD)  # a simulated clock would race ahead of the operator
        except Exception as exc:  # a camera that fails mid-preview
            self.post_message(WorkFailed.of("preview", exc))
        finally:
            rig.close()
            self.post_message(TrackerPreview(None, running=False))

    # -- results
    def on_views_changed(self, message: ViewsChanged) -> None:
        self._busy = False
        if message.note:
            self.lab.report_failure(WorkFailed("calibration", message.note))
        self._show_intrinsics(message.note)

    def on_floor_solved(self, message: FloorSolved) -> None:
        self._busy = False
        self._show_floor()
        self.lab.mark_done("camera")
        self.update_steps()
        self.lab.camera_changed()

    def on_profile_changed(self, message: ProfileChanged) -> None:
        verb = "loaded" if message.loaded else "saved"
        self.notify(f"camera profile {verb}: {message.path}")
        self._show_floor()
        if message.loaded:
            self.lab.mark_done("camera")
            self.update_steps()
            self.lab.camera_changed()

    def on_tracker_preview(self, message: TrackerPreview) -> None:
        if not message.running:
            self._previewing = False
            self.query_one("#preview", Button).label = "Start preview (p)"
            return
        self.query_one("#preview-status", Static).update(describe_pose(message.result))
        self._draw_preview(message.result)

    def on_work_failed(self, message: WorkFailed) -> None:
        if message.what == "floor":
            self._busy = False
            self.query_one("#floor-status", Static).update(message.message)
        elif message.what == "preview":
            self.query_one("#preview-status", Static).update(message.message)
        # ... and the message goes on to the app, which raises the one notification

    # -- drawing
    def _show_intrinsics(self, note: str = "") -> None:
        work_ = self.state.calibration
        table = self.query_one("#views", DataTable)
        table.clear()
        rms = work_.intrinsics.view_rms if work_.intrinsics else {}
        for view in work_.views:
            value = rms.get(view.name)
            table.add_row(
                Path(view.name).name, str(len(view.image_points)), "-" if value is None else f"{value:.3f}"
            )
        if work_.views:
            table.move_cursor(row=len(work_.views) - 1)
        status = self.query_one("#intrinsics-status", Static)
        if work_.intrinsics is None:
            more = MIN_VIEWS - len(work_.views)
            text = f"{len(work_.views)} view(s); " + (
                f"{more} more to calibrate" if more > 0 else "not calibrated"
            )
        else:
            cal = work_.intrinsics
            text = (
                f"RMS {cal.rms_px:.3f} px, fx {cal.camera.K[0, 0]:.1f} px, k1 {cal.camera.dist[0]:.4f}; "
                f"coverage {cal.coverage * 100:.0f} %"
            )
            if cal.sparse_regions:
                text += "; add views at the " + ", ".join(cal.sparse_regions)
            if cal.dropped:
                text += f"; {len(cal.dropped)} view(s) dropped"
        status.update(text + (f" ({note})" if note else ""))
        status.set_class(bool(note), "-error")

    def _show_floor(self) -> None:
        work_ = self.state.calibration
        status = self.query_one("#floor-status", Static)
        if work_.floor is not None:
            f = work_.floor
            error = "-" if f.floor_error_m is None else f"{f.floor_error_m * 1000:.2f} mm"
            text = f"floor error {error} (held out), reprojection {f.rms_px:.3f} px"
            if f.warnings:
                text += f"; {f.warnings[0]}"
        elif work_.camera is not None:
            cam = work_.camera
            error = "-" if cam.floor_error_m is None else f"{cam.floor_error_m * 1000:.2f} mm"
            text = f"profile {work_.profile_path}: RMS {cam.rms_px or 0:.3f} px, floor error {error}"
        else:
            text = "no floor pose yet"
        if work_.profile_path is not None and work_.floor is not None:
            text += f"; saved as {work_.profile_path}"
        if self.state.camera.simulated:
            text += "\n" + sim_calibration_note(work_)
        status.update(text)
        status.set_class(False, "-error")

    def _draw_preview(self, result: TrackResult | None) -> None:
        arena = arena_for(self.state.camera, self.state.calibration)
        marker = (result.x, result.y) if result is not None and result.ok else None
        self.query_one("#preview-plot", FloorPlot).draw(
            title="floor seen by the camera", arena=arena, marker=marker
        )

    def refresh_view(self) -> None:
        self._show_intrinsics()
        self._show_floor()
