"""The write-then-rename helper every stage's outputs go through."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from cfkit.errors import OutputError
from cfkit.files import exclusive_lock, lock_path, replace_atomic, write_bytes_atomic, write_text_atomic


def test_a_write_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "eval.json"
    write_text_atomic(path, "old")
    write_bytes_atomic(path, b"new")
    assert path.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["eval.json"]


@pytest.mark.parametrize("stop", [KeyboardInterrupt(), OSError(28, "No space left on device")])
def test_a_stop_during_the_write_keeps_the_previous_file_and_removes_the_partial_one(tmp_path, stop):
    path = tmp_path / "model.pt"
    path.write_bytes(b"epoch 1")

    def write_half(tmp):
        tmp.write_bytes(b"half of epoch 2")
        raise stop

    with pytest.raises(type(stop)):
        replace_atomic(path, write_half)
    assert path.read_bytes() == b"epoch 1"
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]


def test_a_stop_before_the_first_write_leaves_nothing(tmp_path):
    path = tmp_path / "predictions.npz"

    def fail(tmp):
        tmp.write_bytes(b"x")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        replace_atomic(path, fail)
    assert list(tmp_path.iterdir()) == []


def test_two_writers_of_one_file_never_share_a_temporary(tmp_path):
    # Each write's temporary is its own: one writer's rename cannot take (or remove) the other's half-written file.
    path = tmp_path / "checkpoint.pt"
    seen = []

    def outer(tmp):
        seen.append(tmp)
        tmp.write_bytes(b"outer, first half")
        write_bytes_atomic(path, b"inner")  # a second writer, while the first is between write and rename
        assert tmp.read_bytes() == b"outer, first half"
        tmp.write_bytes(b"outer")

    replace_atomic(path, outer)
    assert path.read_bytes() == b"outer"
    assert seen[0].parent == tmp_path and seen[0].name.startswith("checkpoint.pt.") and seen[0].suffix == ".tmp"
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_a_write_is_durable_before_and_after_its_rename(tmp_path, monkeypatch):
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")), real_fsync(fd)))
    write_text_atomic(tmp_path / "eval.json", "{}")
    assert len(synced) == 2
    assert synced[0].startswith(str(tmp_path / "eval.json.")) and synced[0].endswith(".tmp")  # the data
    assert synced[1] == str(tmp_path)  # the rename


def test_a_second_lock_holder_fails_at_once_with_the_first_ones_pid(tmp_path):
    run = tmp_path / "runs" / "a"
    with exclusive_lock(run):
        assert lock_path(run).read_text() == f"{os.getpid()}\n"
        with pytest.raises(OutputError, match=rf"another process \(pid {os.getpid()}\) is writing it"), \
                exclusive_lock(run):
            pass
        with exclusive_lock(tmp_path / "runs" / "b"):  # another output is not locked
            pass
    assert not lock_path(run).exists()
    with exclusive_lock(run):  # free again
        pass


def test_a_lock_is_taken_across_processes_and_freed_when_its_holder_dies(tmp_path):
    out = tmp_path / "data"
    holder = subprocess.Popen([sys.executable, "-c", "import signal\nfrom cfkit.files import exclusive_lock\n"
                               f"with exclusive_lock({str(out)!r}):\n    print('held', flush=True)\n"
                               "    signal.pause()  # until killed"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(OutputError, match=rf"pid {holder.pid}\)"), exclusive_lock(out):
            pass
    finally:
        holder.kill()
        holder.wait()
    assert lock_path(out).exists()  # killed: its lock file stays, but no lock on it
    with exclusive_lock(out):
        pass
