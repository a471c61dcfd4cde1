"""Shared fixtures: simulated sessions are cheap (a fraction of a second), so tests make their own."""

from __future__ import annotations

from pathlib import Path

import pytest

from labtool.simulation.sessions import SimulationConfig, simulate_session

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
