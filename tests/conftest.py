"""Shared fixtures: simulated sessions are cheap (a fraction of a second), so tests make their own."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# One thread per BLAS and OpenCV call. `make test` runs pytest workers on two cores, and each
# library's own pool of a thread per core had four threads fight over two (with two workers): the
# estimation tests took 40-70 % longer under `-n 2`, the vision tests ~10 %. The test problems are
# small, so one thread is not slower on its own either. Set before numpy or cv2 is first imported
# (no plugin imports them earlier), and inherited by the xdist workers and by every labtool process
# a test starts.
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM"):
    os.environ.setdefault(_variable, "1")

from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

FIXTURES = Path(__file__).resolve().parent / "fixtures"
FOREIGN_SESSION = FIXTURES / "foreign-session"


@pytest.fixture
def foreign_session() -> Path:
    """A session folder written by another tool (tests/fixtures/README.md)."""
    return FOREIGN_SESSION


@pytest.fixture
def make_session(tmp_path: Path):
    """make_session(name, **SimulationConfig fields) -> folder of a freshly simulated session."""

    def make(name: str = "sim", **config) -> Path:
        return simulate_session(tmp_path / name, SimulationConfig(**config))

    return make
