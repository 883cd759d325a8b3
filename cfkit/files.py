"""Writing a file so that a stop (Ctrl-C, a crash, a full disk) never leaves a partial file under its name."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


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
