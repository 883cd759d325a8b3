"""Fuzzing the MCAP reader, `info` and `recover` with cut, bit-flipped and random files made from a real recording.

Whatever the bytes, each ends in a one-line `CfkitError` or in a result that counts what it skipped: never another
exception, a hang, a huge allocation, or a `recover` that calls damaged input complete.
"""

from __future__ import annotations

import contextlib
import signal
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.errors import CfkitError
from cfkit.io.recording_reader import open_recording, recording_info, recover
from tests.io.memory import traced

FUZZ = settings(derandomize=True, deadline=None, max_examples=40)
MAGIC = b"\x89MCAP0\r\n"
# A read of the 200 kB recording peaks under 2 MB; a size taken from damaged bytes on trust would go far past this.
ALLOCATION_LIMIT = 64 << 20
HANG_LIMIT_S = 10  # one example takes tens of milliseconds; this only turns a hang into a failure


@pytest.fixture(scope="module")
def original(small_recording):
    """The real recording's bytes, its message count and the offsets of its top-level records."""
    data = small_recording.read_bytes()
    offsets, at = [], len(MAGIC)
    while at + 9 <= len(data) - len(MAGIC):
        offsets.append(at)
        at += 9 + struct.unpack_from("<Q", data, at + 1)[0]
    return data, sum(1 for _ in open_recording(small_recording).messages()), offsets


@contextlib.contextmanager
def no_hang():
    """Fail, rather than hang, past HANG_LIMIT_S."""
    def hang(*_):
        raise AssertionError(f"no answer within {HANG_LIMIT_S} s")

    previous = signal.signal(signal.SIGALRM, hang)
    signal.alarm(HANG_LIMIT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def traced_info(path):
    """`recording_info(path)`, failing if its peak traced allocation passes the limit (traced once per example:
    every command reads through the same size checks, and tracing doubles the time)."""
    info, peak = traced(recording_info, path)
    assert peak < ALLOCATION_LIMIT, f"allocated {peak} bytes"
    return info


def exercise(data: bytes, total: int, tmp_path) -> None:
    """Read `data` every way the commands do; any failure must be one line, any success must add up."""
    path, repaired = tmp_path / "fuzzed.mcap", tmp_path / "repaired.mcap"
    path.write_bytes(data)
    repaired.unlink(missing_ok=True)
    with no_hang():
        try:
            info = traced_info(path)
            recording = open_recording(path)
            recording.topics()
            result = recover(path, repaired)
            for message in recording.messages():
                message.decode()
        except CfkitError as exc:
            assert "\n" not in str(exc)
            return
    assert result.saved == info.message_count  # one reader, one answer
    assert info.message_count + (info.messages_lost or 0) <= total
    assert result.complete == (info.clean and not info.corrupt_chunks and info.messages_lost == 0)
    assert not result.complete or result.saved == total  # never "complete" with a message missing
    again = open_recording(repaired)
    assert again.clean and sum(1 for _ in again.messages()) == result.saved and not again.corrupt_chunks


@FUZZ
@given(st.data())
def test_cut_files(original, tmp_path_factory, data):
    raw, total, offsets = original
    # Anywhere, and just around record boundaries (where framing is cut).
    cut = data.draw(st.one_of(st.integers(0, len(raw)),
                              st.builds(lambda o, d: max(0, o + d), st.sampled_from(offsets), st.integers(-3, 20))))
    exercise(raw[:cut], total, tmp_path_factory.mktemp("cut"))


@settings(FUZZ, max_examples=80)
@given(st.data())
def test_bit_flipped_files(original, tmp_path_factory, data):
    raw, total, offsets = original
    # Mostly in record heads, chunk headers, indexes, the summary and the footer (the bytes that hold sizes and
    # offsets); sometimes anywhere, in the compressed records.
    position = st.one_of(st.builds(lambda o, d: min(o + d, len(raw) - 1), st.sampled_from(offsets),
                                   st.integers(0, 48)),
                         st.integers(len(raw) - 120, len(raw) - 1), st.integers(0, len(raw) - 1))
    flips = data.draw(st.lists(st.tuples(position, st.integers(1, 255)), min_size=1, max_size=4))
    damaged = bytearray(raw)
    for at, mask in flips:
        damaged[at] ^= mask
    exercise(bytes(damaged), total, tmp_path_factory.mktemp("flip"))


@FUZZ
@given(st.data())
def test_random_files(original, tmp_path_factory, data):
    raw, total, offsets = original
    # Random bytes after the magic, or after a real prefix that ends at a record boundary.
    prefix = data.draw(st.one_of(st.just(MAGIC), st.builds(lambda o: raw[:o], st.sampled_from(offsets))))
    exercise(prefix + data.draw(st.binary(max_size=600)), total, tmp_path_factory.mktemp("random"))
