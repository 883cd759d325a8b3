"""Writing files: the directory a new file goes into checked first, and whole files written so that a stop (Ctrl-C,
a crash, a full disk) never leaves a partial file under their name."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from cfkit.errors import OutputError


def check_parent_writable(path: Path) -> Path:
    """The directory `path` goes into (`.` for a bare name), which must exist and be writable.

    Raises:
        OutputError: it is missing or read-only.
    """
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(path, f"directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(path, "permission denied")
    return parent


def replace_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """`write` a temporary file beside `path`, then rename it to `path`.

    A stop during `write` leaves the previous file (if any) under the name, and takes the partial temporary file
    with it. `write` gets the temporary path, `path` with `.tmp` appended, and must write exactly there.
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    """`path.write_text(text)` through `replace_atomic`."""
    replace_atomic(path, lambda tmp: tmp.write_text(text))


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """`path.write_bytes(data)` through `replace_atomic`."""
    replace_atomic(path, lambda tmp: tmp.write_bytes(data))
