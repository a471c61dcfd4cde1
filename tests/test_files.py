"""Reading and writing files someone else made: no hang, no unbounded read, no write through a link."""

from __future__ import annotations

import os

import pytest

from labtool.errors import BadInput
from labtool.files.reading import read_bytes, read_text
from labtool.files.writing import write_atomic

KB = 1024


def test_a_regular_file_within_its_limit_is_read(tmp_path):
    (tmp_path / "a.txt").write_bytes("\ufeffhello\n".encode())
    assert read_text(tmp_path / "a.txt", limit=KB) == "hello\n"
    assert read_bytes(tmp_path / "a.txt", limit=KB, inside=tmp_path).endswith(b"hello\n")


@pytest.mark.timeout(10)
def test_a_fifo_is_refused_at_once_instead_of_blocking(tmp_path):
    os.mkfifo(tmp_path / "encoders.csv")
    with pytest.raises(BadInput, match="named pipe"):
        read_bytes(tmp_path / "encoders.csv", limit=KB, what="CSV file")


@pytest.mark.timeout(10)
def test_devices_and_folders_are_refused(tmp_path):
    with pytest.raises(BadInput, match="device"):
        read_bytes("/dev/zero", limit=KB)
    with pytest.raises(BadInput, match="folder"):
        read_bytes(tmp_path, limit=KB)
    with pytest.raises(BadInput, match="no such"):
        read_bytes(tmp_path / "nothing", limit=KB)


def test_a_file_over_its_limit_is_refused_without_being_read(tmp_path):
    (tmp_path / "big").write_bytes(b"x" * (3 * KB))
    with pytest.raises(BadInput, match="more than"):
        read_bytes(tmp_path / "big", limit=2 * KB)


def test_binary_is_not_text(tmp_path):
    (tmp_path / "x.png").write_bytes(b"line one\n\x89PNG\xff")
    with pytest.raises(BadInput, match="line 2: not UTF-8 text"):
        read_text(tmp_path / "x.png", limit=KB, what="camera profile")


def test_inside_a_session_folder_links_are_refused_wherever_they_point(tmp_path):
    session = tmp_path / "s"
    session.mkdir()
    (tmp_path / "outside.csv").write_text("t\n")
    (session / "encoders.csv").symlink_to(tmp_path / "outside.csv")
    with pytest.raises(BadInput, match="symbolic link"):
        read_bytes(session / "encoders.csv", limit=KB, inside=session)
    (session / "zero.csv").symlink_to("/dev/zero")
    with pytest.raises(BadInput, match="symbolic link"):
        read_bytes(session / "zero.csv", limit=KB, inside=session)
    # The same link is the user's business outside a session folder.
    assert read_bytes(session / "encoders.csv", limit=KB) == b"t\n"


def test_write_atomic_replaces_a_regular_file(tmp_path):
    target = tmp_path / "results.json"
    target.write_text("old")
    write_atomic(target, "new", inside=tmp_path)
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]  # no temporary left behind


@pytest.mark.parametrize("planted", [".results.json.tmp", "results.json"])
def test_write_atomic_never_writes_through_a_planted_link(tmp_path, planted):
    victim = tmp_path / "victim"
    victim.write_text("precious")
    session = tmp_path / "s"
    session.mkdir()
    (session / planted).symlink_to(victim)
    if planted.endswith(".tmp"):  # a link under any temporary name it might use is refused too
        (session / f".results.json.{os.getpid()}.tmp").symlink_to(victim)
    with pytest.raises(BadInput, match="refusing to write"):
        write_atomic(session / "results.json", "{}", inside=session)
    assert victim.read_text() == "precious"


def test_write_atomic_refuses_a_folder_and_anything_outside(tmp_path):
    (tmp_path / "report.html").mkdir()
    with pytest.raises(BadInput, match="not a regular file"):
        write_atomic(tmp_path / "report.html", "x")
    session = tmp_path / "s"
    session.mkdir()
    (session / "export").symlink_to(tmp_path)  # a planted link to a folder outside
    with pytest.raises(BadInput, match="outside"):
        write_atomic(session / "export" / "params.csv", "x", inside=session)
    assert not (tmp_path / "params.csv").exists()
