"""The write-then-rename helper every stage's outputs go through."""

from __future__ import annotations

import pytest

from cfkit.files import replace_atomic, write_bytes_atomic, write_text_atomic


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
