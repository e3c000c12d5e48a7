"""Tests of the one atomic writer (scslam_common.io): old file kept on failure, no temporary left
behind, the suffix kept, normal permissions, errors raised as the caller's class."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from scslam_common.io import atomic_path, write_text, write_with


class WriteError(Exception):
    pass


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "a.txt"
    write_text(target, "good")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "good"
    assert sorted(os.listdir(tmp_path)) == ["a.txt"]  # no temporary left behind


def test_temporary_file_is_beside_the_target_and_keeps_its_suffix(tmp_path):
    seen = []

    def writer(tmp):
        seen.append(tmp)
        tmp.write_bytes(b"ply")

    write_with(tmp_path / "mesh.ply", writer)
    assert seen[0].parent == tmp_path and seen[0].suffix == ".ply" and seen[0] != tmp_path / "mesh.ply"
    assert (tmp_path / "mesh.ply").read_bytes() == b"ply"


def test_atomic_outputs_get_normal_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644


def test_a_writer_returning_false_fails_and_leaves_nothing(tmp_path):
    with pytest.raises(OSError, match="writer failed"):
        write_with(tmp_path / "a.png", lambda tmp: False)
    with pytest.raises(WriteError, match=r"a\.png: writer failed"):
        write_with(tmp_path / "a.png", lambda tmp: False, error=WriteError)
    assert list(tmp_path.iterdir()) == []


def test_failures_are_raised_as_the_callers_error_naming_the_path(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError):
        write_text(tmp_path / "missing" / "a.txt", "x")
    with pytest.raises(WriteError, match="output folder does not exist"):
        write_text(tmp_path / "missing" / "a.txt", "x", error=WriteError)
    path = write_text(tmp_path / "a.txt", "old")

    def full_disk(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", full_disk)
    with pytest.raises(WriteError, match=r"a\.txt: cannot write \(No space left on device\)"):
        write_text(path, "new", error=WriteError)
    with pytest.raises(OSError) as info:
        write_text(path, "new")
    assert info.value.errno == errno.ENOSPC
    monkeypatch.undo()
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]
