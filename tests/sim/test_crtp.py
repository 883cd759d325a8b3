import math
import struct

import numpy as np
from cflib.crtp.crtpstack import CRTPPacket
from cflib.utils.encoding import compress_quaternion
from hypothesis import given
from hypothesis import strategies as st

from cfkit.sim.crtp import build, decompress_quaternion, is_null, pack_value, parse


@given(st.integers(0, 15), st.integers(0, 3), st.binary(max_size=30))
def test_build_parse_round_trip_and_cflib_agrees(port, channel, payload):
    raw = build(port, channel, payload)
    assert parse(raw) == (port, channel, payload)
    # cflib's own packet class reads the same port and channel from our header.
    pk = CRTPPacket(raw[0], raw[1:])
    assert (pk.port, pk.channel, bytes(pk.data)) == (port, channel, payload)


@given(st.integers(0, 15), st.integers(0, 3), st.binary(max_size=30))
def test_reserved_bits_do_not_matter(port, channel, payload):
    cflib_style = bytes([port << 4 | 0x0C | channel]) + payload
    assert parse(cflib_style) == parse(build(port, channel, payload))


def test_null_packets():
    assert is_null(b"\xff") and is_null(b"\xf3") and not is_null(b"\xfd") and not is_null(b"")
    assert parse(b"") is None


@given(
    st.sampled_from(["<B", "<H", "<I", "<b", "<h", "<i", "<f", "<e", "<Q", "<q", "<d"]),
    st.floats(allow_nan=True, allow_infinity=True),
)
def test_pack_value_never_raises_and_saturates(fmt, value):
    raw = pack_value(fmt, value)
    assert len(raw) == struct.calcsize(fmt)
    out = struct.unpack(fmt, raw)[0]
    if fmt[-1] in "BHIQbhiq" and math.isfinite(value):
        bits = struct.calcsize(fmt) * 8
        lo, hi = (0, 2**bits - 1) if fmt[-1].isupper() else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
        assert out == min(max(int(value), lo), hi)


def test_pack_value_examples():
    assert struct.unpack("<B", pack_value("<B", 300.0))[0] == 255
    assert struct.unpack("<b", pack_value("<b", -300.0))[0] == -128
    assert struct.unpack("<H", pack_value("<H", 3.99))[0] == 3  # C truncation
    assert struct.unpack("<e", pack_value("<e", 1e9))[0] == 65504.0
    assert struct.unpack("<i", pack_value("<i", float("nan")))[0] == 0


@given(st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_decompress_inverts_cflibs_compress_quaternion(q):
    q = np.array(q) / np.linalg.norm(q)
    out = np.array(decompress_quaternion(compress_quaternion(q)))
    # The encoding keeps the largest component positive: q and -q are the same rotation.
    assert min(np.abs(out - q).max(), np.abs(out + q).max()) < 4e-3
    assert abs(np.linalg.norm(out) - 1) < 1e-6


@given(st.integers(0, 2**32 - 1))
def test_decompress_any_bits_gives_a_finite_quaternion(bits):
    assert all(math.isfinite(c) for c in decompress_quaternion(bits))
