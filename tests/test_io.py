"""Tests of flexpath.io: atomic writes that never clobber or leave half files."""

from __future__ import annotations

import os

import pytest

from flexpath.io import atomic_path, atomic_write_bytes, atomic_write_text, refuse_existing


def names(directory) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_write_text_and_bytes(tmp_path):
    path = atomic_write_text(tmp_path / "a.json", '{"ü": 1}\r\n')
    assert path == tmp_path / "a.json"
    assert path.read_bytes() == '{"ü": 1}\r\n'.encode("utf-8")  # no newline translation
    atomic_write_bytes(tmp_path / "b.bin", b"\x00\xff")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\xff"
    assert names(tmp_path) == ["a.json", "b.bin"]


def test_existing_file_is_refused_and_unchanged(tmp_path):
    path = atomic_write_text(tmp_path / "c.toml", "old")
    with pytest.raises(FileExistsError) as info:
        atomic_write_text(path, "new")
    message = str(info.value)
    assert str(path) in message
    assert "overwrite=True" in message and "--force" in message and "another name" in message
    assert path.read_text() == "old"
    atomic_write_text(path, "new", overwrite=True)
    assert path.read_text() == "new"
    assert names(tmp_path) == ["c.toml"]


def test_temp_path_is_hidden_next_to_target_and_replaces_it(tmp_path):
    target = tmp_path / "run.h5"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".run.h5.")
        assert tmp.exists() and not target.exists()
        tmp.write_text("payload")
    assert target.read_text() == "payload"
    assert names(tmp_path) == ["run.h5"]


def test_exception_in_block_removes_temp_and_keeps_old_file(tmp_path):
    target = atomic_write_text(tmp_path / "r.csv", "old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target, overwrite=True) as tmp:
            tmp.write_text("half a fi")
            raise RuntimeError("boom")
    assert target.read_text() == "old"
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(tmp_path / "new.csv") as tmp:
            raise RuntimeError("boom")
    assert names(tmp_path) == ["r.csv"]


def test_failing_fsync_removes_temp(tmp_path, monkeypatch):
    def broken_fsync(fd):
        raise OSError("I/O error (injected)")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="injected"):
        atomic_write_text(tmp_path / "x.txt", "data")
    assert names(tmp_path) == []


def test_target_created_meanwhile_is_not_clobbered(tmp_path):
    target = tmp_path / "race.txt"
    with pytest.raises(FileExistsError, match="overwrite=True"):
        with atomic_path(target) as tmp:
            tmp.write_text("ours")
            target.write_text("theirs")  # another writer got there first
    assert target.read_text() == "theirs"
    assert names(tmp_path) == ["race.txt"]


def test_without_hard_links_still_refuses_and_writes(tmp_path, monkeypatch):
    def no_link(src, dst):
        raise PermissionError("hard links not supported (injected)")

    monkeypatch.setattr(os, "link", no_link)
    path = atomic_write_text(tmp_path / "f.txt", "one")
    assert path.read_text() == "one"
    atomic_write_text(path, "two", overwrite=True)
    assert path.read_text() == "two"
    late = tmp_path / "g.txt"
    with pytest.raises(FileExistsError, match="g.txt"):
        with atomic_path(late) as tmp:
            tmp.write_text("ours")
            late.write_text("theirs")  # after the early check: the fallback must catch it
    assert late.read_text() == "theirs"
    assert names(tmp_path) == ["f.txt", "g.txt"]


def test_missing_directory_is_reported(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist; create it first"):
        atomic_write_text(tmp_path / "no" / "such" / "file.txt", "x")


def test_file_mode_follows_umask_like_open(tmp_path):
    reference = tmp_path / "plain.txt"
    reference.write_text("x")
    path = atomic_write_text(tmp_path / "atomic.txt", "x")
    assert path.stat().st_mode == reference.stat().st_mode


def test_refuse_existing(tmp_path):
    refuse_existing(tmp_path / "absent")
    (tmp_path / "present").write_text("")
    refuse_existing(tmp_path / "present", overwrite=True)
    with pytest.raises(FileExistsError, match="present"):
        refuse_existing(tmp_path / "present")
