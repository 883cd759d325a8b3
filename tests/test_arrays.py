"""Reading NumPy files: cfkit's own one-line errors, never numpy's advice to load a pickle."""

import os

import numpy as np
import pytest

from cfkit.arrays import load_npy, load_npz
from cfkit.errors import InputError


def test_arrays_round_trip(tmp_path):
    np.save(tmp_path / "a.npy", np.arange(6, dtype=np.uint8).reshape(2, 3))
    np.savez(tmp_path / "b.npz", x=np.ones(3), y=np.zeros(2, np.int8))
    assert load_npy(tmp_path / "a.npy", mmap=True).tolist() == [[0, 1, 2], [3, 4, 5]]
    assert {k: v.tolist() for k, v in load_npz(tmp_path / "b.npz").items()} == {"x": [1, 1, 1], "y": [0, 0]}


@pytest.mark.parametrize("kind", ["random", "objects", "cut", "missing"])
@pytest.mark.parametrize("load", [load_npy, lambda p: load_npy(p, mmap=True), load_npz], ids=["npy", "mmap", "npz"])
def test_a_bad_numpy_file_is_one_line_that_never_suggests_a_pickle(tmp_path, kind, load):
    path = tmp_path / "bad"
    npz = load is load_npz
    if kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(1000))
    elif kind == "objects":  # a valid file of Python objects: loading it would unpickle them
        array = np.array([{"a": 1}, None], dtype=object)
        with open(path, "wb") as f:
            np.savez(f, x=array) if npz else np.save(f, array)
    elif kind == "cut":
        with open(path, "wb") as f:
            np.savez(f, x=np.arange(10_000)) if npz else np.save(f, np.arange(10_000))
        os.truncate(path, path.stat().st_size // 2)
    with pytest.raises(InputError) as raised:
        load(path)
    message = str(raised.value)
    assert message.startswith(str(path)) and "\n" not in message and "allow_pickle" not in message
    expected = {"random": "not a NumPy", "objects": "Python objects (pickled data), which cfkit never loads",
                "cut": "damaged", "missing": "cannot read it"}[kind]
    assert expected in message


@pytest.mark.parametrize("opener", ["cfkit.dataset.format", "cfkit.deploy.dataset"])
@pytest.mark.parametrize("damaged", ["images.npy", "labels.npz"])
def test_a_dataset_with_random_bytes_for_an_array_names_the_file(tmp_path, opener, damaged):
    import importlib
    import json

    from cfkit.dataset.format import FORMAT_VERSION

    (tmp_path / "manifest.json").write_text(json.dumps({"format_version": FORMAT_VERSION}))
    np.save(tmp_path / "images.npy", np.zeros((2, 4, 4), np.uint8))
    np.savez(tmp_path / "labels.npz", split=np.zeros(2, np.int8))
    (tmp_path / damaged).write_bytes(np.random.default_rng(1).bytes(1000))
    with pytest.raises(InputError) as raised:
        importlib.import_module(opener).open_dataset(tmp_path)
    assert str(raised.value).startswith(f"{tmp_path / damaged}: not a NumPy") and "pickle" not in str(raised.value)
