"""Estimation of the odometric parameters (r_right, r_left, wheelbase) from a session.

`estimate_session` (in `pipeline`) is the entry point; each method is a module of
`methods/`, and the helpers they share (tracks, stats, trajectory, crlb,
identifiability, checks, sync, validation) sit beside the pipeline. See
docs/estimation.md for the methods, the choices made and how to read them.

Imports `labtool.kinematics`, `labtool.session` and `labtool.errors`; never `capture`, `tui` or
`commands`. The names below are loaded on first use, so that importing a helper does not load
the pipeline.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "METHODS",
    "Estimate",
    "FourParamEstimate",
    "SessionResults",
    "estimate_session",
    "estimate_sessions",
]


def __getattr__(name: str) -> Any:
    if name in ("METHODS", "SessionResults", "estimate_session"):
        from labtool.estimation import pipeline

        return getattr(pipeline, name)
    if name == "estimate_sessions":
        from labtool.estimation import pooling

        return pooling.estimate_sessions
    if name in ("Estimate", "FourParamEstimate"):
        from labtool.estimation import result

        return getattr(result, name)
    raise AttributeError(f"module 'labtool.estimation' has no attribute {name!r}")
