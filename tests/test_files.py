"""The atomic writer and the regular-file readers: what they refuse and what they keep."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest

import mrta_opt
from mrta_opt.errors import DataFormatError, PathError
from mrta_opt.files import (
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    read_regular_bytes,
    read_regular_text,
)


def test_writes_replace_a_regular_file_and_leave_no_temporary(tmp_path: Path) -> None:
    out = tmp_path / "a.txt"
    out.write_text("old")
    atomic_write_text(out, "new")
    assert out.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_parent_folders_are_created(tmp_path: Path) -> None:
    atomic_write_bytes(tmp_path / "x" / "y" / "b.bin", b"\x00\x01")
    assert (tmp_path / "x" / "y" / "b.bin").read_bytes() == b"\x00\x01"


def test_a_fifo_at_the_output_is_refused_and_kept(tmp_path: Path) -> None:
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    with pytest.raises(PathError, match="FIFO"):
        atomic_write_text(fifo, "x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    mp = mrta_opt.Problem(agents=[[0, 0]], tasks=[[1, 1]], capacity=None)
    with pytest.raises(PathError, match="FIFO"):
        mrta_opt.save(mp, fifo)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_a_symlink_to_a_fifo_is_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    link = tmp_path / "link"
    link.symlink_to(fifo)
    with pytest.raises(PathError, match="FIFO"):
        atomic_write_text(link, "x")
    assert link.is_symlink() and stat.S_ISFIFO(os.stat(link).st_mode)


def test_a_device_is_refused() -> None:
    with pytest.raises(PathError, match="device"):
        atomic_write_text("/dev/null", "x")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_a_folder_is_refused(tmp_path: Path) -> None:
    with pytest.raises(PathError, match="folder"):
        atomic_write_text(tmp_path, "x")


def test_an_output_under_a_regular_file_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("keep")
    with pytest.raises(PathError, match="not a folder"):
        atomic_write_text(f / "sub" / "out.txt", "x")
    assert f.read_text() == "keep"


@pytest.mark.parametrize("bad", ["", "a\x00b"])
def test_empty_and_nul_names_are_refused(bad: str) -> None:
    with pytest.raises(PathError, match="empty|NUL"):
        atomic_write_text(bad, "x")


def test_the_input_itself_is_refused_even_through_a_link(tmp_path: Path) -> None:
    src = tmp_path / "in.json"
    src.write_text("data")
    link = tmp_path / "alias.csv"
    link.symlink_to(src)
    for out in (src, link, tmp_path / "." / "in.json"):
        with pytest.raises(PathError, match="input file"):
            atomic_write_text(out, "x", sources=[src])
    assert src.read_text() == "data"


def test_a_symlink_is_kept_and_its_target_replaced(tmp_path: Path) -> None:
    target = tmp_path / "real.txt"
    target.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new"


def test_a_dangling_symlink_writes_its_target_and_a_loop_is_named(tmp_path: Path) -> None:
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "missing.txt")
    atomic_write_text(link, "made")
    assert (tmp_path / "missing.txt").read_text() == "made"
    a, b = tmp_path / "a", tmp_path / "b"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(PathError, match="loop"):
        atomic_write_text(a, "x")


def test_a_failing_writer_leaves_the_old_file_whole(tmp_path: Path) -> None:
    out = tmp_path / "keep.txt"
    out.write_text("old")

    def broken(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(out, broken)
    assert out.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_the_temporary_file_is_hidden_from_globs_of_the_targets_kind(tmp_path: Path) -> None:
    # a SIGKILL mid-write leaves the temporary file: it must not pass for a record
    seen: list[bool] = []

    def write(tmp: Path) -> None:
        tmp.write_text("{}")
        seen.append(tmp in set(tmp_path.glob("*.json")))
        raise KeyboardInterrupt  # the write dies before the rename

    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "000001.json", write)
    assert seen == [False]


def test_readers_refuse_a_fifo_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "f.json"
    os.mkfifo(fifo)
    done: list[BaseException] = []

    def read() -> None:
        try:
            read_regular_text(fifo)
        except BaseException as exc:
            done.append(exc)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(5)
    assert not t.is_alive(), "reading a FIFO blocked"
    assert isinstance(done[0], PathError) and "FIFO" in str(done[0])
    with pytest.raises(PathError, match="FIFO"):
        mrta_opt.load(fifo)


def test_readers_refuse_folders_devices_and_name_missing_files(tmp_path: Path) -> None:
    with pytest.raises(PathError, match="folder"):
        read_regular_bytes(tmp_path)
    with pytest.raises(PathError, match="device"):
        read_regular_bytes("/dev/zero")
    with pytest.raises(FileNotFoundError):
        read_regular_bytes(tmp_path / "nope")
    (tmp_path / "bad.txt").write_bytes(b"\xff\xfe")
    with pytest.raises(DataFormatError, match="UTF-8"):
        read_regular_text(tmp_path / "bad.txt")


def test_settled_identity_vouches_only_for_unchanged_settled_files(tmp_path, monkeypatch):
    from mrta_opt import files

    f = tmp_path / "a.bin"
    f.write_bytes(b"12345")
    assert files.settled_identity(f) is None  # just written: not settled
    monkeypatch.setattr(files, "SETTLE_NS", -1)
    first = files.settled_identity(f)
    assert first is not None and files.settled_identity(f) == first
    f.write_bytes(b"54321")  # same size, new bytes (a distinct mtime even on coarse clocks)
    os.utime(f, ns=(first[3] - 10**9, first[3] - 10**9))
    assert files.settled_identity(f) not in (None, first)
    os.mkfifo(tmp_path / "fifo")
    assert files.settled_identity(tmp_path / "fifo") is None
    assert files.settled_identity(tmp_path / "missing") is None
    assert files.settled_identity(tmp_path) is None
    listing = files.settled_identity(tmp_path, folder=True)
    (tmp_path / "new").write_text("x")
    os.utime(tmp_path, ns=(listing[3] - 10**9, listing[3] - 10**9))
    assert listing is not None and files.settled_identity(tmp_path, folder=True) != listing
