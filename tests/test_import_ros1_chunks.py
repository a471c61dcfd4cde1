"""The ROS 1 fast path (labtool/importers/ros1_chunks.py) against rosbags' own reader.

Bags written by rosbags' ROS 1 writer, uncompressed, bz2 and lz4, with small chunks so that
topics interleave across many of them, and messages of two topics at the same receive time:
the fast path must yield the same (connection, time, bytes) in the same order as
`Reader.messages`, for all connections and for a subset. A chunk spoilt at a message's offset
is a damaged bag, not a wrong message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bag_cases import BagWriter, yaw_quaternion
from rosbags.rosbag1 import Reader
from rosbags.rosbag1 import Writer as Writer1

from labtool.cli import main
from labtool.importers.ros1_chunks import DamagedChunk, has_index, raw_messages

COMPRESSIONS = {"none": None, "bz2": Writer1.CompressionFormat.BZ2, "lz4": Writer1.CompressionFormat.LZ4}


def _bag(path: Path, compression: Writer1.CompressionFormat | None) -> Path:
    bag = BagWriter(path, "ros1")
    if compression is not None:
        bag.writer.set_compression(compression)
    bag.writer.chunk_threshold = 4000  # a few dozen messages a chunk: many chunks, topics interleaved
    rng = np.random.default_rng(1)
    with bag:
        for k in range(600):
            ns = 1_000_000_000 + 10_000_000 * k
            bag.write("/joint_states", bag.joint_state(ns, ["l", "r"], [0.01 * k, 0.02 * k]), ns)
            if k % 2 == 0:  # the same receive time as the joint state, and a frame id that varies
                msg = bag.pose("pose", ns, float(rng.normal()), 0.1 * k, yaw_quaternion(0.01 * k))
                bag.write("/mocap/pose", msg, ns)
            if k % 7 == 0:
                bag.write("/ticks", bag.int32_array([k, -k]), ns + 3)
    return path


@pytest.mark.parametrize("compression", list(COMPRESSIONS))
def test_the_chunks_read_at_the_index_offsets_are_rosbags_messages(tmp_path, compression):
    path = _bag(tmp_path / "run.bag", COMPRESSIONS[compression])
    with Reader(path) as reader:
        assert has_index(reader) and len(reader.chunks) > 20
        every = reader.connections
        some = [c for c in every if c.topic != "/joint_states"]
        for conns in (every, some, []):
            ours = [(c.id, t, bytes(raw)) for c, t, raw in raw_messages(reader, conns)]
            theirs = [(c.id, t, bytes(raw)) for c, t, raw in reader.messages(connections=conns)]
            assert ours == theirs and len(ours) > 300


def test_a_chunk_spoilt_at_a_message_is_a_damaged_bag(tmp_path, capsys):
    path = _bag(tmp_path / "run.bag", None)
    with Reader(path) as reader:
        entry = reader.indexes[reader.connections[0].id][40]
        spot = reader.chunks[entry.chunk_pos].datapos + entry.offset
    data = bytearray(path.read_bytes())
    data[spot : spot + 4] = (10**9).to_bytes(4, "little")  # a record header far longer than the chunk
    path.write_bytes(bytes(data))
    with Reader(path) as reader, pytest.raises(DamagedChunk):
        list(raw_messages(reader, []))
    code = main(["import", "rosbag", str(path), "--out", str(tmp_path / "s"), "--list"])
    assert code in (0, 2)  # listing reads only the first messages: it may not reach the spot
    code = main([
        "import", "rosbag", str(path), "--out", str(tmp_path / "s2"),
        "--joints", "/joint_states", "--left-joint", "l", "--right-joint", "r", "--pose", "/mocap/pose",
        "--profile", "khepera2",
    ])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "damaged" in err[-1] and "Traceback" not in "\n".join(err)
    assert not (tmp_path / "s2").exists()


def test_a_reader_without_the_index_is_not_taken_for_one():
    class Other:
        indexes, chunks, bio, connections = {}, {}, None, []

    assert not has_index(Other())  # not rosbags' ROS 1 reader


def test_a_rosbags_reader_whose_index_has_another_shape_is_left_to_rosbags(tmp_path):
    path = _bag(tmp_path / "run.bag", None)
    with Reader(path) as reader:
        assert has_index(reader)
        first = next(iter(reader.indexes))
        reader.indexes[first] = [(*entry, 0) for entry in reader.indexes[first]]  # a fourth field
        assert not has_index(reader)
