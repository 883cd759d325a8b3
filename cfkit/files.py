"""Reading and writing files: text and JSON read with one-line errors, the directory a new file goes into checked
first, whole files written so that a stop (Ctrl-C, a crash, a full disk, a power cut) never leaves a partial file
under their name, and an exclusive lock on an output that one process at a time may write."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path

from cfkit.errors import InputError, OutputError, OutputExists


def read_text(path: Path, what: str) -> str:
    """The UTF-8 text of `path`, a `what` ("recipe", "calibration").

    Raises:
        InputError: the file is missing or unreadable, or not UTF-8 text.
    """
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(path, f"cannot read {what} ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not a valid {what} file: not UTF-8 text (byte {exc.start})") from exc


def parse_json(text: str | bytes) -> object:
    """`json.loads(text)`, raising `ValueError` for anything that is not JSON: a document nested too deeply for
    Python's recursion (`RecursionError`) included."""
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def read_json(path: Path, what: str) -> object:
    """The JSON document in `path`, a `what` ("manifest", "run config").

    Raises:
        InputError: the file is missing, unreadable, not UTF-8 or not JSON.
    """
    text = read_text(path, what)
    try:
        return parse_json(text)
    except ValueError as exc:
        raise InputError(path, f"not a valid {what} file: not JSON ({exc})") from exc


def read_yaml(path: Path, what: str) -> object:
    """The YAML document in `path` (`yaml.safe_load`), a `what` ("recipe", "calibration").

    Raises:
        InputError: the file is missing, unreadable, not UTF-8 or not YAML (nesting too deep for Python included).
    """
    import yaml  # here: most commands read no YAML

    text = read_text(path, what)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(path, f"not a valid {what} file: not YAML ({exc.__class__.__name__})") from exc
    except RecursionError:
        raise InputError(path, f"not a valid {what} file: YAML nested too deeply") from None
    except ValueError as exc:  # a scalar PyYAML cannot convert: an integer of more than 4300 digits
        raise InputError(path, f"not a valid {what} file: {exc}") from None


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


def check_output_file(path: Path, suffixes: tuple[str, ...], force: bool = True) -> Path:
    """Check that `path` can be written: known suffix, existing writable parent, no clobbering unless `force`.

    Raises:
        OutputError: another suffix, a directory, a missing or read-only parent, a read-only file.
        OutputExists: the file exists and `force` is not set.
    """
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise OutputError(path, f"expected a file ending in {' or '.join(suffixes)}")
    if path.is_dir():
        raise OutputError(path, "it is a directory")
    if path.exists() and not force:
        raise OutputExists(path)
    check_parent_writable(path)
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(path, "permission denied")
    return path


def replace_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """`write` a temporary file beside `path`, make it durable, then rename it to `path`.

    A stop during `write` leaves the previous file (if any) under the name, and takes the partial temporary file
    with it. `write` gets the temporary path (`path`'s name, a random part and `.tmp`: unique, so two writers of
    one file never write into each other's) and must write exactly there. The file is fsynced before the rename
    and its directory after it, so a power cut leaves the old file or the new one, never an empty one.
    """
    tmp = path.with_name(f"{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        write(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync(path.parent if str(path.parent) else Path("."))


def _fsync(path: Path) -> None:
    """Flush a file's (or a directory's entries') data to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_text_atomic(path: Path, text: str) -> None:
    """`path.write_text(text)` through `replace_atomic`."""
    replace_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """`path.write_bytes(data)` through `replace_atomic`."""
    replace_atomic(path, lambda tmp: tmp.write_bytes(data))


def lock_path(output: Path) -> Path:
    """The lock file of an output (a run directory, a dataset directory): `<output>.lock` beside it.

    Raises:
        OutputError: `output` is a file system's root, beside which nothing goes.
    """
    absolute = Path(os.path.abspath(output))  # `.` and `..` by their names, links not followed
    if not absolute.name:
        raise OutputError(output, "cannot write into a file system's root")
    return absolute.with_name(absolute.name + ".lock")


@contextlib.contextmanager
def exclusive_lock(output: Path) -> Iterator[None]:
    """Hold the lock of `output` (a directory one process at a time may write) while the block runs.

    The lock is `fcntl.flock` on `lock_path(output)`, created beside `output` (with its parent directories) and
    removed at the end; the kernel releases it when the process dies, so a killed writer never blocks the next.

    Raises:
        OutputError: another process holds the lock (the message names it), or the lock file cannot be created.
    """
    lock = lock_path(output)
    while True:
        try:
            lock.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(output, exc.strerror or str(exc)) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip()
            os.close(fd)
            raise OutputError(output, f"another process{f' (pid {holder})' if holder else ''} is writing it; "
                                      f"wait for it to end (its lock: {lock})") from None
        # A holder that finished between our open and our flock removed the file we locked: lock the new one.
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        lock.unlink(missing_ok=True)  # before the unlock, so a waiting opener finds the inode gone (above)
        os.close(fd)
