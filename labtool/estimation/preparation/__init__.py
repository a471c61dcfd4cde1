"""The preparation: a session's raw rows made into the screened tracks every method fits, in one pass.

Stages, in order (a file each): encoders screened (`encoders`), wheel angles (`wheels`), tracks cut
at gaps (`stretches`), poses screened (`poses`, with `recorder` and `screen`), headings unwrapped
(`headings`), grid (`grid`); `stages.prepare` runs them. docs/estimation.md, "What the data go
through first", says what each finds.

Imports `labtool.estimation.tracks` (what it makes), `stats`, `sync`, `units`, `labtool.kinematics`
and `labtool.session`. `prepare` and `Prepared` are loaded on first use, so that `tracks` can read
the grid stage's functions without loading the stages that import it.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Prepared", "estimation_phases", "prepare", "prepare_tracks"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from labtool.estimation.preparation import stages

        return getattr(stages, name)
    raise AttributeError(f"module 'labtool.estimation.preparation' has no attribute {name!r}")
