"""A folder of sessions at a glance: status and headline result of each, and why a broken one is broken."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labtool.errors import SessionError
from labtool.kinematics.params import Params
from labtool.session.format import MANIFEST, RESULTS
from labtool.session.reader import effective_status, read_manifest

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
    """Every folder under root that looks like a session, newest id first; broken ones say why."""
    root = Path(root)
    if not root.is_dir():
        raise SessionError(f"{root} is not a folder of sessions")
    for folder in sorted((p for p in root.iterdir() if p.is_dir()), reverse=True):
        if not (folder / MANIFEST).exists():
            continue
        try:
            manifest = read_manifest(folder)
        except SessionError as exc:
            yield SessionSummary(folder, folder.name, "unreadable", (), 0.0, None, str(exc))
            continue
        phases = manifest["phases"]
        t0 = float(phases[0]["t0"])
        t1 = float(phases[-1].get("t1", phases[-1]["t0"]))
        headline = None
        results_path = folder / RESULTS
        if results_path.exists():
            try:
                results = json.loads(results_path.read_text(encoding="utf-8"))
                default = results.get("default")
                method = (results.get("methods") or {}).get(default)
                if isinstance(method, dict):
                    headline = {"method": default, **{k: method.get(k) for k in Params.__annotations__}}
                    val = (results.get("validation") or {}).get(default)
                    if isinstance(val, dict):
                        headline["pos_rms"] = val.get("pos_rms")
            except (OSError, ValueError, AttributeError):
                headline = None
        yield SessionSummary(
            folder,
            manifest["id"],
            effective_status(folder, manifest),
            tuple(p["name"] for p in phases),
            t1 - t0,
            headline,
        )
