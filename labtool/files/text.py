"""Text out of someone else's file, made safe to print on a terminal.

A session's `reason`, a phase name or a line quoted in an error message is whatever the
folder's author wrote: an escape sequence in it would move the cursor, recolour or retitle
the operator's terminal, and a line feed would forge a second line of output. Everything
labtool prints that may hold such text goes through `printable`, which shows each control
character as its Python escape (`\\x1b`, `\\n`) instead.
"""

from __future__ import annotations

import re

# C0 controls, DEL, C1 controls, the bidirectional overrides that reorder what is shown, and lone
# surrogates (JSON may hold "\ud800"), which a UTF-8 terminal cannot even be sent.
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069\ud800-\udfff]")


def _escape(match: re.Match[str]) -> str:
    return repr(match.group())[1:-1]  # '\\x1b', '\\n', '\\u202e': what Python itself shows


def printable(text: object) -> str:
    """`text` as one line with every control character escaped; plain text comes back unchanged."""
    s = str(text)
    return _CONTROL.sub(_escape, s) if _CONTROL.search(s) else s
