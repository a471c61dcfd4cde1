"""What the pose stream of a session is: a camera, motion capture, a scan matcher, visual odometry.

The estimate treats the kinds differently, so the manifest says which one recorded poses.csv
(`pose_source`, docs/session-format.md). A camera or motion capture measures each pose on its own:
its error is white, and a pose far from its neighbours' track is a wild frame. A scan matcher or
visual odometry chains relative motions: its error is a drift, a random walk of the pose, whose
increments are what is white, so a pose that drifted is genuine data. And a positioning system
(UWB anchors, a total station, a tracker of one LED) reports positions without a heading, which the
paper's first step needs and `ml` fits without.

Sessions written before `pose_source` existed were all recorded by a camera or motion capture:
the default is the camera. The words of messages come from here (`noun`, `reword`), so a warning
about a scan matcher's poses does not speak of a camera.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from labtool.errors import SessionError

# kind -> what messages call it. The order is the one options and docs list.
KINDS = {
    "camera": "camera",
    "motion-capture": "motion capture",
    "scan-matcher": "scan matcher",
    "visual-odometry": "visual odometry",
    "positioning": "positioning system",
}
OPTIONS = tuple(KINDS)  # `--pose-source` of the importers
ODOMETRY_LIKE = ("scan-matcher", "visual-odometry")  # chained relative motions: the error drifts
DEFAULT_KIND = "camera"
_WORD = re.compile(r"\b(the |a |no )?camera(?!\.json| calibration|'s floor| floor)('s)?\b")


@dataclass(frozen=True)
class PoseSource:
    """The kind of pose stream and whether it carries a heading."""

    kind: str = DEFAULT_KIND
    heading: bool = True

    @property
    def odometry_like(self) -> bool:
        """Chained relative motions (a drift, not white noise per pose)."""
        return self.kind in ODOMETRY_LIKE

    @property
    def noun(self) -> str:
        return KINDS.get(self.kind, self.kind.replace("-", " "))

    def record(self) -> dict[str, Any]:
        """The manifest's `pose_source` object."""
        return {"kind": self.kind, "heading": self.heading}

    def reword(self, text: str) -> str:
        """A sentence written for a camera, in this source's words ("camera poses" -> "scan matcher
        poses", "the camera" -> "the scan matcher"); a camera's sentences are left as they are, and
        so are the camera's own files and calibration."""
        if self.kind == "camera":
            return text
        noun = self.noun

        def repl(m: re.Match[str]) -> str:
            article = m.group(1) or ""
            if article == "a " and noun[0] in "aeiou":
                article = "an "
            return f"{article}{noun}{m.group(2) or ''}"

        return _WORD.sub(repl, text)


def pose_source(manifest: dict[str, Any], where: str = "session.json") -> PoseSource:
    """The manifest's `pose_source`, the camera where it has none (older sessions); a value of the wrong
    type is an error naming the key. A kind this version does not know is kept as it is and treated
    as a camera's (white noise per pose)."""
    raw = manifest.get("pose_source")
    if raw is None:
        return PoseSource()
    if not isinstance(raw, dict):
        raise SessionError(f"{where}: pose_source must be an object with 'kind' (and 'heading')")
    kind = raw.get("kind", DEFAULT_KIND)
    heading = raw.get("heading", kind != "positioning")
    if not isinstance(kind, str) or not kind:
        raise SessionError(f"{where}: pose_source.kind must be a string, one of {', '.join(KINDS)}")
    if not isinstance(heading, bool):
        raise SessionError(f"{where}: pose_source.heading must be true or false")
    return PoseSource(kind, heading)
