"""results.json read back: the estimate of record, checked as strictly as the session it came from.

results.json travels with the session folder and may have been edited, cut short or written by
another version; the exports that take their numbers from it (ros-yaml, mat) and the session
listing must find numbers where numbers belong, or say which key is wrong. Only the keys they
use are checked; the rest is kept as it is.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from labtool.errors import BadInput
from labtool.files.reading import read_json
from labtool.kinematics.params import PARAM_NAMES
from labtool.session.format import LIMITS, RESULTS, check_session_id, is_number

_REWRITE = "delete it or run `labtool estimate` to write it again"


def read_results(folder: Path) -> dict[str, Any] | None:
    """The folder's results.json, checked; None when there is none, or it records a failed estimate."""
    path = folder / RESULTS
    if not os.path.lexists(path):
        return None
    obj = read_json(path, limit=LIMITS[RESULTS], what="results file", inside=folder)
    if not isinstance(obj, dict):
        raise BadInput(f"{path}: must hold a JSON object; {_REWRITE}")
    if obj.get("ok", True) is False or not obj.get("methods"):
        return None
    check_results(obj, path)
    return obj


def check_results(obj: dict[str, Any], path: Path | str) -> None:
    """Raise `BadInput` naming the key of `obj` (a results object) that an export could not use."""
    if "session" not in obj:
        raise BadInput(f"{path}: 'session' is missing; {_REWRITE}")
    check_session_id(obj["session"], where=f"{path}: session")
    methods = obj.get("methods")
    if not isinstance(methods, dict):
        raise BadInput(f"{path}: 'methods' must be an object of methods; {_REWRITE}")
    default = obj.get("default")
    if default is not None and not isinstance(default, str):
        raise BadInput(f"{path}: 'default' must be the name of a method; {_REWRITE}")
    for name, method in methods.items():
        if not isinstance(method, dict):
            raise BadInput(f"{path}: methods.{name} must be an object; {_REWRITE}")
        if "r_right" in method:
            _check_physical(method, f"methods.{name}", path)
    nominal = obj.get("nominal")
    if not isinstance(nominal, dict):
        raise BadInput(f"{path}: 'nominal' is missing; {_REWRITE}")
    _check_physical(nominal, "nominal", path, std=False)
    validation = obj.get("validation")
    if validation is not None and not (
        isinstance(validation, dict) and all(isinstance(v, dict) for v in validation.values())
    ):
        raise BadInput(f"{path}: 'validation' must be an object of objects; {_REWRITE}")


def _check_physical(values: dict[str, Any], key: str, path: Path | str, *, std: bool = True) -> None:
    for name in PARAM_NAMES:
        v = values.get(name)
        if not is_number(v) or v <= 0:
            shown = "missing" if name not in values else repr(v)[:40]
            raise BadInput(f"{path}: {key}.{name} is {shown}, not a positive number of metres; {_REWRITE}")
    if not std:
        return
    deviations = values.get("std")
    if deviations is not None and not (
        isinstance(deviations, dict) and all(v is None or is_number(v) for v in deviations.values())
    ):
        raise BadInput(f"{path}: {key}.std must be an object of numbers; {_REWRITE}")
    cov = values.get("cov")
    if cov is not None and not (
        isinstance(cov, list)
        and len(cov) == 3
        and all(isinstance(row, list) and len(row) == 3 and all(is_number(v) for v in row) for row in cov)
    ):
        raise BadInput(f"{path}: {key}.cov must be a 3x3 list of numbers; {_REWRITE}")


