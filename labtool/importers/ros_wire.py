"""A few fields of many ROS messages at once, straight from their serialized bytes (CDR or ROS 1).

Deserializing half a million messages one at a time costs seconds in Python, and a calibration
needs only a few numbers of each: a stamp, two joint positions, a position and a quaternion.
When every message of a stream lays those numbers out at the same byte offsets -- the same
frame ids, joint names and sequence lengths before them, which is what a driver publishing at
a fixed rate does -- numpy reads them for all messages at once.

No layout rule is written here: `find_layout` takes one reference message, changes each wanted
field and serializes it again with rosbags, and the bytes that changed are that field. The
numbers before the last wanted field vary too (a stamp, a ROS 1 header's `seq`, a z); the
bytes between them (string lengths and contents, sequence counts, padding) are the layout.
`decode` reads a message only when those bytes equal the reference's, and leaves every other
message to the caller's message-by-message path. Nothing is guessed: a message is either read
at offsets proven for its exact layout, or deserialized.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

_DTYPES = {
    "bool": "u1", "byte": "u1", "char": "u1", "uint8": "u1", "int8": "i1",
    "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4",
    "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8",
}  # fmt: skip
_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def parse_path(path: str) -> list[str | int]:
    """'a.b[2].c' -> ['a', 'b', 2, 'c']; ValueError if it is not a field path."""
    steps: list[str | int] = []
    for part in path.split("."):
        m = _PART.match(part)
        if not m:
            raise ValueError(path)
        steps.append(m.group(1))
        steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return steps


def base_type(fielddefs: dict[str, Any], msgtype: str, steps: list[str | int]) -> str | None:
    """The primitive type ('float64', 'int32', ...) at `steps` of `msgtype`, or None if there is none."""
    node: tuple[int, Any] = (2, msgtype)
    for step in steps:
        kind = int(node[0])
        if isinstance(step, int):
            if kind not in (3, 4):  # only arrays and sequences take an index
                return None
            node = node[1][0]
        else:
            if kind != 2 or node[1] not in fielddefs:
                return None
            fields = dict(fielddefs[node[1]][1])
            if step not in fields:
                return None
            node = fields[step]
    return str(node[1][0]) if int(node[0]) == 1 else None


def get_field(msg: Any, steps: list[str | int]) -> Any:
    value = msg
    for step in steps:
        value = value[step] if isinstance(step, int) else getattr(value, step)
    return value


def _set_field(msg: Any, steps: list[str | int], value: Any) -> None:
    parent = get_field(msg, steps[:-1])
    last = steps[-1]
    if not isinstance(last, int):
        setattr(parent, last, value)
        return
    if isinstance(parent, np.ndarray) and not parent.flags.writeable:
        parent = parent.copy()  # deserialized arrays may view the read-only message bytes
        _set_field(msg, steps[:-1], parent)
    parent[last] = value


def numeric_leaves(fielddefs: dict[str, Any], msgtype: str, msg: Any, prefix: tuple = ()) -> list[list]:
    """Steps to every number in `msg`, in the order they are serialized; strings are left out."""
    out: list[list] = []
    for name, (node, detail) in fielddefs[msgtype][1]:
        steps = [*prefix, name]
        kind = int(node)
        if kind == 1:
            if detail[0] in _DTYPES:
                out.append(steps)
        elif kind == 2:
            out.extend(numeric_leaves(fielddefs, detail, getattr(msg, name), tuple(steps)))
        else:  # array or sequence
            (sub_kind, sub), value = detail[0], getattr(msg, name)
            for i in range(len(value)):
                if int(sub_kind) == 1 and sub[0] in _DTYPES:
                    out.append([*steps, i])
                elif int(sub_kind) == 2:
                    out.extend(numeric_leaves(fielddefs, sub, value[i], (*steps, i)))
    return out


@dataclass(frozen=True)
class Layout:
    """Where the wanted fields sit in messages laid out as the reference, and how to tell them."""

    offsets: tuple[int, ...]
    dtypes: tuple[str, ...]
    check_at: np.ndarray  # byte offsets that must hold the reference's bytes
    check_bytes: np.ndarray
    min_length: int


def find_layout(typestore: Any, msgtype: str, ros1: bool, raw: bytes, wanted: list[str]) -> Layout | None:
    """The layout of the `wanted` fields in messages shaped as `raw`; None if it cannot be proven."""
    deserialize = typestore.deserialize_ros1 if ros1 else typestore.deserialize_cdr
    serialize = typestore.serialize_ros1 if ros1 else typestore.serialize_cdr
    raw = bytes(raw)
    if not ros1 and (len(raw) < 4 or raw[1] != 1):
        return None  # big-endian CDR: the message-by-message path reads it
    try:
        ref = deserialize(raw, msgtype)
        base = bytes(serialize(ref, msgtype))
        leaves = numeric_leaves(typestore.fielddefs, msgtype, ref)
    except Exception:  # a type rosbags cannot round-trip: leave it to the caller
        return None
    wanted_steps = [parse_path(p) for p in wanted]
    if any(w not in leaves for w in wanted_steps):
        return None
    # Every number up to the last wanted one varies from message to message; the bytes between
    # them (string lengths and contents, sequence counts, padding) are the layout.
    last = max(leaves.index(w) for w in wanted_steps)
    spans: dict[tuple, tuple[int, int]] = {}
    for steps in leaves[: last + 1]:
        kind = base_type(typestore.fielddefs, msgtype, steps)
        span = _span_of(deserialize, serialize, raw, msgtype, steps, kind or "", base)
        if span is None:
            return None
        spans[tuple(steps)] = span
    end = max(spans[tuple(w)][1] for w in wanted_steps)
    if base[:end] != raw[:end]:
        return None  # the bag's bytes are not what rosbags writes: no layout is proven
    layout_bytes = np.ones(end, dtype=bool)
    for start, stop in spans.values():
        layout_bytes[start : min(stop, end)] = False
    check_at = np.flatnonzero(layout_bytes)
    return Layout(
        offsets=tuple(spans[tuple(w)][0] for w in wanted_steps),
        dtypes=tuple(_DTYPES[str(base_type(typestore.fielddefs, msgtype, w))] for w in wanted_steps),
        check_at=check_at,
        check_bytes=np.frombuffer(raw, dtype=np.uint8)[check_at].copy(),
        min_length=end,
    )


def _span_of(
    deserialize: Any, serialize: Any, raw: bytes, msgtype: str, steps: list, kind: str, base: bytes
) -> tuple[int, int] | None:
    """[start, stop) of one number: the bytes that change when it does (two bit patterns)."""
    if kind not in _DTYPES:
        return None
    dtype = _DTYPES[kind]
    size = np.dtype(dtype).itemsize
    changed = np.zeros(len(base), dtype=bool)
    for pattern in (0xA5, 0x5A):  # each byte differs under at least one of the two
        msg = deserialize(raw, msgtype)
        old = get_field(msg, steps)
        if kind == "bool":
            new: Any = not old
        else:
            bits = np.array([old], dtype=dtype).view(f"u{size}")
            bits ^= np.array([int.from_bytes(bytes([pattern]) * size, "little")], dtype=f"u{size}")
            new = bits.view(dtype)[0].item()
        _set_field(msg, steps, new)
        out = bytes(serialize(msg, msgtype))
        if len(out) != len(base):
            return None
        changed |= np.frombuffer(out, dtype=np.uint8) != np.frombuffer(base, dtype=np.uint8)
    where = np.flatnonzero(changed)
    want = 1 if kind == "bool" else size
    if where.size != want or where[-1] - where[0] != want - 1:
        return None
    return int(where[0]), int(where[0]) + size


def decode(layout: Layout, raws: list[bytes]) -> tuple[np.ndarray, list[np.ndarray]]:
    """(mask of the messages laid out as the reference, the wanted fields of those messages)."""
    n = len(raws)
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1])) if n else np.zeros(0, dtype=np.int64)
    buf = np.frombuffer(b"".join(raws), dtype=np.uint8)
    fits = lengths >= layout.min_length
    same = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(fits)
    chunk = max(1, 4_000_000 // max(layout.check_at.size, 1))  # bound the temporary arrays
    for a in range(0, idx.size, chunk):
        rows = idx[a : a + chunk]
        block = buf[starts[rows][:, None] + layout.check_at[None, :]]
        same[rows] = np.all(block == layout.check_bytes[None, :], axis=1)
    good = starts[same]
    fields = []
    for offset, dtype in zip(layout.offsets, layout.dtypes, strict=True):
        size = np.dtype(dtype).itemsize
        cells = buf[good[:, None] + offset + np.arange(size)[None, :]]
        fields.append(np.ascontiguousarray(cells).view(dtype)[:, 0])
    return same, fields
