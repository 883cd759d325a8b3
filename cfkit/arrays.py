"""Reading NumPy files (`.npy`, `.npz`): never a pickle, and a one-line error of cfkit's own on a bad file.

numpy's own messages for a damaged file tell the user to load it with `allow_pickle`, which would run whatever
the file holds; cfkit never does, and says so instead.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

from cfkit.errors import InputError

_NPY_MAGIC = b"\x93NUMPY"
_ZIP_MAGICS = (b"PK\x03\x04", b"PK\x05\x06")  # an archive with members; an empty one
# What numpy and zipfile raise on a damaged file.
_LOAD_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)


def load_npy(path: str | Path, mmap: bool = False) -> np.ndarray:
    """The array in a `.npy` file (memory-mapped read-only if `mmap`).

    Raises:
        InputError: unreadable, not a `.npy` file, damaged, or holding Python objects.
    """
    path = Path(path)
    _check_magic(path, (_NPY_MAGIC,), "a NumPy .npy file")
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except _LOAD_ERRORS as exc:
        raise InputError(path, _problem(exc)) from exc


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of a `.npz` archive, read whole.

    Raises:
        InputError: unreadable, not a `.npz` archive, damaged, or holding Python objects.
    """
    path = Path(path)
    _check_magic(path, _ZIP_MAGICS, "a NumPy .npz archive")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except _LOAD_ERRORS as exc:
        raise InputError(path, _problem(exc)) from exc


def _check_magic(path: Path, magics: tuple[bytes, ...], what: str) -> None:
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise InputError(path, f"cannot read it ({exc.strerror or exc})") from exc
    if not head.startswith(magics):
        raise InputError(path, f"not {what} (damaged, or another format)")


def _problem(exc: Exception) -> str:
    text = str(exc)
    if "pickle" in text or "Python objects" in text:  # numpy's words for an object array
        return "it holds Python objects (pickled data), which cfkit never loads"
    return f"damaged ({text or exc.__class__.__name__})"
