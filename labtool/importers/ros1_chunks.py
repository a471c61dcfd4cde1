"""The raw messages of a ROS 1 bag, read straight from its chunks at the offsets of its index.

rosbags' ROS 1 reader parses every message record's header into a dictionary and reads it
through a file object: about 18 µs a message on a 2 GHz core, 9.7 s of a one-hour bag's
import (540 000 messages). The bag's own index already says where each message is: its
connection, its time and its offset in the uncompressed chunk (ROS bag format 2.0, an
IndexData record per connection after each chunk). So once rosbags has read the index (it
does so when the bag is opened), each chunk is read and decompressed once, and each message
is taken from it at its offset: a record header length, a header holding `op=0x02`, a data
length, the data. What the index promises is checked for every message: a header that is not
a message's (a connection record written before it, which rosbags skips too) goes to a careful
walk of the records at that offset, and a record that is neither is a damaged bag.

The order is rosbags' own (the index entries of the connections merged by time, then chunk,
then offset), so that the two readers yield the same messages in the same order; a message's
connection is the one whose index lists it, as in rosbags' index. A reader that lacks the index
attributes this relies on (another rosbags version) is read with its own `messages()`.
"""

from __future__ import annotations

import heapq
import struct
from collections.abc import Iterator
from typing import Any

_UINT32 = struct.Struct("<I")
_OP_MESSAGE = b"op=\x02"
_OP_CONNECTION = b"op=\x07"


class DamagedChunk(Exception):
    """A chunk's bytes at an indexed offset are not a message record."""


def has_index(reader: Any) -> bool:
    """Whether `reader` is an open rosbags ROS 1 reader with the index this module reads."""
    if not type(reader).__module__.startswith("rosbags.rosbag1"):
        return False
    attributes = ("indexes", "chunks", "bio", "connections")
    if not all(hasattr(reader, a) for a in attributes) or not isinstance(reader.indexes, dict):
        return False
    # The shapes read below: an index entry (time, chunk_pos, offset), a chunk's position, size and
    # decompressor. Another layout (a rosbags version that changed them) is read by rosbags itself,
    # rather than being reported as a damaged bag.
    entry = next((index[0] for index in reader.indexes.values() if index), (0, 0, 0))
    chunk = next(iter(reader.chunks.values()), None)
    shaped = chunk is None or all(hasattr(chunk, a) for a in ("datapos", "datasize", "decompressor"))
    return len(entry) == 3 and shaped


def raw_messages(reader: Any, connections: list[Any]) -> Iterator[tuple[Any, int, bytes]]:
    """(connection, receive time ns, raw bytes) of `connections`, in rosbags' order."""
    wanted = list(connections or reader.connections)
    # (time, chunk, offset) merged as rosbags merges them; plain tuples compare in C
    entries = heapq.merge(*(_tagged(reader.indexes[c.id], k) for k, c in enumerate(wanted)))
    current_pos, chunk = -1, b""
    unpack = _UINT32.unpack_from
    for time, chunk_pos, offset, k in entries:
        if chunk_pos != current_pos:
            header = reader.chunks[chunk_pos]
            reader.bio.seek(header.datapos)
            chunk = header.decompressor(reader.bio.read(header.datasize))
            current_pos = chunk_pos
        try:  # the common case, inline: a message record at the offset
            end = offset + 4 + unpack(chunk, offset)[0]
            length = unpack(chunk, end)[0]
        except struct.error:
            raise DamagedChunk(f"a record at offset {offset} runs past the end of its chunk") from None
        if _OP_MESSAGE in chunk[offset + 4 : end] and end + 4 + length <= len(chunk):
            yield wanted[k], time, chunk[end + 4 : end + 4 + length]
        else:
            yield wanted[k], time, _record(chunk, offset)


def _tagged(index: list[Any], k: int) -> Iterator[tuple[int, int, int, int]]:
    for time, chunk_pos, offset in index:
        yield time, chunk_pos, offset, k


def _record(chunk: bytes, offset: int) -> bytes:
    """The data of the message record at `offset`, after any connection records written before it."""
    while True:
        try:
            (size,) = _UINT32.unpack_from(chunk, offset)
            start = offset + 4
            end = start + size
            (length,) = _UINT32.unpack_from(chunk, end)
        except struct.error:
            raise DamagedChunk(f"a record at offset {offset} runs past the end of its chunk") from None
        header = chunk[start:end]
        data_start = end + 4
        if _OP_MESSAGE in header:
            data = chunk[data_start : data_start + length]
            if len(data) != length:
                raise DamagedChunk(f"the message at offset {offset} runs past the end of its chunk")
            return data
        if _OP_CONNECTION not in header:
            raise DamagedChunk(f"the record at offset {offset} is neither a message nor a connection")
        offset = data_start + length  # a connection record written before the message: skip it
