"""Board views of the simulated camera: what holding a printed board in front of it would give.

The simulated lab's camera (`labtool.capture.rig.sim_pinhole`) renders a checkerboard in
tilted poses for the intrinsic calibration and lying on the floor for the floor pose, so
that the whole calibration procedure -- the app's Camera step, `labtool camera capture
--camera sim`, then `camera calibrate` and `camera floor` -- can be tried and tested
without a camera. The renderer is the simulator's (drivers/sim/boards.py), not labtool's.
"""

from __future__ import annotations

import numpy as np

from drivers.sim.boards import CheckerBoard, calibration_poses, render_plane
from drivers.sim.geometry import PinholeCamera, PlanePose
from labtool.capture.rig import sim_pinhole
from labtool.errors import BadInput
from labtool.vision.calibration import Chessboard


class SimBoards:
    """Tilted views of `board` (a new pose each call, `n` of them in turn) and its view on the floor."""

    def __init__(self, image_size: tuple[int, int], board: Chessboard, *, seed: int = 0, n: int = 12) -> None:
        self.pinhole: PinholeCamera = sim_pinhole(image_size)
        self.board = CheckerBoard(board.cols, board.rows, board.square)
        self._n, self._seed = n, seed
        self._poses: list[tuple[np.ndarray, np.ndarray]] | None = None  # when a tilted view is asked for
        self._rng = np.random.default_rng(seed)
        self._next = 0

    def next_view(self) -> tuple[str, np.ndarray]:
        if self._poses is None:
            try:
                self._poses = list(calibration_poses(self.pinhole, self.board, self._n, seed=self._seed))
            except ValueError:
                b = self.board
                raise BadInput(
                    f"a {b.cols}x{b.rows} board of {b.square * 1000:g} mm squares held in front of the "
                    "simulated camera does not fit in its view: use a smaller board or smaller squares"
                ) from None
        R, t = self._poses[self._next % len(self._poses)]
        self._next += 1
        image = render_plane(self.pinhole, PlanePose.from_rt(R, t), self.board, rng=self._rng)
        return f"sim view {self._next:02d}", image

    def floor_view(self, floor_board: Chessboard) -> np.ndarray:
        """The board lying flat on the floor under the camera (the floor frame's origin)."""
        board = CheckerBoard(floor_board.cols, floor_board.rows, floor_board.square)
        return render_plane(self.pinhole, PlanePose.world_plane(self.pinhole, 0.0), board, rng=self._rng)
