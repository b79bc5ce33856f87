"""gsc_torch.io.atomic_write: old file or whole new one, durable, no temporary files left."""

from __future__ import annotations

import os
import stat

import pytest
import torch

from gsc_torch import io as gio
from gsc_torch.io import atomic_write


def test_writes_text_bytes_and_a_writer_function(tmp_path):
    p = tmp_path / "a.txt"
    assert atomic_write(p, "héllo\nworld\n") == p
    assert p.read_bytes() == "héllo\nworld\n".encode()  # utf-8, newlines as given
    atomic_write(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    t = tmp_path / "t.pt"
    atomic_write(str(t), lambda f: torch.save({"x": torch.arange(3)}, f))
    assert torch.equal(torch.load(t, weights_only=True)["x"], torch.arange(3))
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.txt", "t.pt"]  # no temporary file left


def test_permissions_are_those_of_a_new_file(tmp_path):
    umask = os.umask(0o022)
    try:
        p = atomic_write(tmp_path / "a", "x")
    finally:
        os.umask(umask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644  # not mkstemp's 0o600


@pytest.mark.parametrize("where", ["write", "replace"])
def test_a_failure_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch, where):
    p = tmp_path / "run.json"
    p.write_text("old\n")

    def broken(f):
        f.write(b"half")
        raise KeyboardInterrupt  # a kill mid-write

    if where == "replace":
        monkeypatch.setattr(gio.os, "replace", lambda *a: (_ for _ in ()).throw(OSError("disk gone")))
    with pytest.raises(KeyboardInterrupt if where == "write" else OSError):
        atomic_write(p, broken if where == "write" else "new\n")
    assert p.read_text() == "old\n"
    assert [q.name for q in tmp_path.iterdir()] == ["run.json"]


def test_fsyncs_the_file_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append("fsync-dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync-file")
        real_fsync(fd)

    def replace(a, b):
        events.append("replace")
        assert os.path.dirname(a) == str(tmp_path) and os.path.basename(a).startswith(".x.json.") and a.endswith(".tmp")
        real_replace(a, b)

    monkeypatch.setattr(gio.os, "fsync", fsync)
    monkeypatch.setattr(gio.os, "replace", replace)
    atomic_write(tmp_path / "x.json", "{}")
    assert events == ["fsync-file", "replace", "fsync-dir"]


def test_needs_an_existing_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        atomic_write(tmp_path / "missing" / "a.txt", "x")
