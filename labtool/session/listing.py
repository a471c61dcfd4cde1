"""A folder of sessions at a glance: status and headline result of each, and why a broken one is broken."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labtool.errors import LabtoolError, SessionError
from labtool.kinematics.params import PARAM_NAMES
from labtool.session.format import MANIFEST, is_number
from labtool.session.reader import effective_status, read_manifest
from labtool.session.results import read_results

# --------------------------------------------------------------------------- listing


@dataclass(frozen=True)
class SessionSummary:
    folder: Path
    id: str
    status: str
    phases: tuple[str, ...]
    duration: float
    headline: dict[str, Any] | None
    error: str | None = None


def list_sessions(root: Path | str) -> Iterator[SessionSummary]:
    """Every folder under root that looks like a session, newest id first; broken ones say why.

    One session that cannot be read -- whatever is wrong with it -- is one line with its reason
    and never hides the others.
    """
    root = Path(root)
    if not root.is_dir():
        raise SessionError(f"{root} is not a folder of sessions")
    try:
        entries = sorted((p for p in root.iterdir() if p.is_dir()), reverse=True)
    except OSError as exc:
        raise SessionError(f"{root}: cannot be listed ({exc.strerror or exc})") from None
    for folder in entries:
        if not os.path.lexists(folder / MANIFEST):
            continue
        try:
            yield _summary(folder)
        except LabtoolError as exc:
            yield SessionSummary(folder, folder.name, "unreadable", (), 0.0, None, str(exc))


def _summary(folder: Path) -> SessionSummary:
    manifest = read_manifest(folder)
    phases = manifest["phases"]
    t0 = float(phases[0]["t0"])
    t1 = float(phases[-1].get("t1", phases[-1]["t0"]))
    return SessionSummary(
        folder,
        manifest["id"],
        effective_status(folder, manifest),
        tuple(p["name"] for p in phases),
        t1 - t0,
        _headline(folder),
    )


def _headline(folder: Path) -> dict[str, Any] | None:
    """The default method's estimate and validation error from results.json; None if it has none.

    A results.json that cannot be used leaves the session listed without a headline: it is
    derived, and the session itself is what the listing vouches for.
    """
    try:
        results = read_results(folder)
    except LabtoolError:
        return None
    if results is None:
        return None
    default = results.get("default")
    method = results["methods"].get(default)
    if not isinstance(method, dict) or "r_right" not in method:
        return None
    headline: dict[str, Any] = {"method": default, **{k: method[k] for k in PARAM_NAMES}}
    val = (results.get("validation") or {}).get(default)
    if isinstance(val, dict) and is_number(val.get("pos_rms")):
        headline["pos_rms"] = val["pos_rms"]
    return headline


