"""The one atomic writer: its text, JSON, bytes and callback forms publish whole files, fsynced."""

from __future__ import annotations

import json
import os
import stat

import pytest

from aquajepa import atomic


@pytest.fixture
def fsynced(monkeypatch):
    """The inodes ``os.fsync`` was called on (files and folders), in call order."""
    calls = []
    real = os.fsync

    def recording(fd):
        info = os.fstat(fd)
        calls.append(("folder" if stat.S_ISDIR(info.st_mode) else "file", info.st_ino))
        return real(fd)

    monkeypatch.setattr(atomic.os, "fsync", recording)
    return calls


def test_every_form_writes_the_whole_file_and_fsyncs_it_and_its_folder(tmp_path, fsynced):
    atomic.atomic_write_json(tmp_path / "a.json", {"b": 1, "a": [1.5, float("nan")]}, indent=1, sort_keys=True)
    assert (tmp_path / "a.json").read_text() == json.dumps({"a": [1.5, float("nan")], "b": 1}, indent=1)
    assert fsynced == [("file", (tmp_path / "a.json").stat().st_ino), ("folder", tmp_path.stat().st_ino)]
    atomic.atomic_write_text(tmp_path / "t.txt", "héllo\n")
    atomic.atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    atomic.atomic_write(tmp_path / "sub" / "c.bin", lambda tmp: tmp.write_bytes(b"cb"))  # returns a count: ignored
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "héllo\n"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01" and (tmp_path / "sub" / "c.bin").read_bytes() == b"cb"
    assert [kind for kind, _ in fsynced] == ["file", "folder"] * 4
    atomic.atomic_write_text(tmp_path / "quick.txt", "x", fsync=False)
    assert len(fsynced) == 8


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "keep.json"
    atomic.atomic_write_json(target, {"old": True})

    def half_then_fail(tmp):
        tmp.write_text('{"new": ')
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="killed mid-write"):
        atomic.atomic_write(target, half_then_fail)
    assert json.loads(target.read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.json"]
