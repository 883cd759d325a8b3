import struct

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.io import cpx
from cfkit.io.cpx import (
    MAX_DATA_SIZE,
    CpxDecodeError,
    CpxHeader,
    Function,
    ImageHeader,
    ImageStreamParser,
    ImageType,
    Target,
    decode_image,
    decode_packets,
    encode_packet,
    image_packets,
)

PROPERTY = settings(derandomize=True, max_examples=150, deadline=None)

headers = st.builds(CpxHeader, st.integers(0, 7), st.integers(0, 7), st.integers(0, 63), st.booleans(),
                    st.integers(0, 3))


def raw_frame(width, height, seed):
    data = np.random.default_rng(seed).integers(0, 256, width * height, dtype=np.uint8).tobytes()
    return data, image_packets(ImageHeader(width, height, 1, ImageType.RAW, len(data)), data)


def feed_in_pieces(parser, stream, cuts, time_ns=0):
    out, prev = [], 0
    for cut in [*sorted(cuts), len(stream)]:
        out += parser.feed(stream[prev:cut], time_ns)
        prev = cut
    return out


def is_ordered_subsequence(got, sent):
    it = iter(sent)
    return all(any(g == s for s in it) for g in got)


def test_worked_example_bytes_of_a_raw_qvga_header():
    # The reference notes' worked example: the header packet of a raw 324x244 frame.
    packets = image_packets(ImageHeader(324, 244, 1, ImageType.RAW, 324 * 244), bytes(324 * 244))
    assert packets[0] == bytes.fromhex("0D 00 63 05 BC 44 01 F4 00 01 00 D0 34 01 00")
    assert cpx.STREAMER_ROUTE.encode() == b"\x63\x05"
    # 77 full chunks + one of 516 bytes, 79,383 bytes on the stream per frame.
    assert [len(p) - 4 for p in packets[1:]] == [1020] * 77 + [516]
    assert sum(map(len, packets)) == 79_383
    assert all(p[2:4] == b"\x63\x05" for p in packets)


def test_known_header_bytes():
    assert CpxHeader(Target.GAP8, Target.HOST, Function.APP, True).encode() == b"\x5c\x05"
    assert CpxHeader(Target.STM32, Target.HOST, Function.CRTP, False).encode() == b"\x19\x03"


@PROPERTY
@given(headers)
def test_routing_header_round_trips(header):
    encoded = header.encode()
    assert len(encoded) == 2 and not encoded[0] & 0x80
    assert CpxHeader.decode(encoded) == header


def test_header_decode_rejects_the_reserved_bit_and_bad_lengths():
    with pytest.raises(CpxDecodeError):
        CpxHeader.decode(b"\xe3\x05")
    with pytest.raises(CpxDecodeError):
        CpxHeader.decode(b"\x63")
    with pytest.raises(ValueError):
        CpxHeader(8, 0, 5)


@PROPERTY
@given(st.lists(st.tuples(headers, st.binary(max_size=MAX_DATA_SIZE)), max_size=8), st.integers(0, 40))
def test_tcp_framing_round_trips(packets, cut):
    stream = b"".join(encode_packet(h, d) for h, d in packets)
    decoded, rest = decode_packets(stream)
    assert [(p.header, p.data) for p in decoded] == packets and rest == b""
    if stream:
        # A truncated stream gives the complete packets and keeps the rest.
        prefix = stream[: max(0, len(stream) - 1 - cut)]
        decoded, rest = decode_packets(prefix)
        assert [(p.header, p.data) for p in decoded] == packets[: len(decoded)]
        assert sum(len(p.data) + 4 for p in decoded) + len(rest) == len(prefix)


def test_encode_packet_enforces_the_mtu():
    with pytest.raises(ValueError):
        encode_packet(cpx.STREAMER_ROUTE, bytes(MAX_DATA_SIZE + 1))
    assert struct.unpack("<H", encode_packet(cpx.STREAMER_ROUTE, bytes(MAX_DATA_SIZE))[:2])[0] == 1022


@PROPERTY
@given(st.integers(0, 65535), st.integers(0, 65535), st.integers(0, 255), st.integers(0, 255),
       st.integers(0, 2**32 - 1))
def test_image_header_round_trips(width, height, depth, image_type, size):
    header = ImageHeader(width, height, depth, image_type, size)
    assert ImageHeader.decode(header.encode()) == header


def test_image_header_problems():
    assert ImageHeader(320, 320, 1, ImageType.RAW, 320 * 320).problem() is None
    assert "raw size" in ImageHeader(320, 320, 1, ImageType.RAW, 5).problem()
    assert "cap" in ImageHeader(4000, 4000, 1, ImageType.RAW, 16_000_000).problem(max_bytes=1_000_000)
    assert "type" in ImageHeader(10, 10, 1, 7, 100).problem()
    assert "depth" in ImageHeader(10, 10, 0, 0, 0).problem()
    with pytest.raises(CpxDecodeError):
        ImageHeader.decode(b"\xbb" + bytes(10))


def test_exact_multiple_of_the_chunk_emits_no_empty_packet():
    data, packets = raw_frame(1020, 2, 0)
    assert [len(p) - 4 for p in packets[1:]] == [1020, 1020]
    assert ImageStreamParser().feed(b"".join(packets))[0].data == data


@pytest.mark.parametrize("size", [(324, 244), (320, 320), (160, 160), (1, 1), (7, 3)])
def test_parser_reassembles_any_size(size):
    data, packets = raw_frame(*size, seed=1)
    message = ImageStreamParser().feed(b"".join(packets) * 2, time_ns=42)
    assert len(message) == 2
    assert message[0].data == data and message[0].header.width == size[0] and message[0].header_time_ns == 42
    assert decode_image(message[0]).shape == (size[1], size[0])


@PROPERTY
@given(st.lists(st.tuples(st.integers(1, 70), st.integers(1, 70)), min_size=1, max_size=5),
       st.lists(st.integers(0, 60_000), max_size=8), st.integers(0, 2**32 - 1))
def test_parser_yields_every_frame_whatever_the_segmentation(sizes, cuts, seed):
    frames = [raw_frame(w, h, seed + i) for i, (w, h) in enumerate(sizes)]
    stream = b"".join(b"".join(p) for _, p in frames)
    parser = ImageStreamParser(capacity=4096)  # small buffer: exercise refills and compaction
    got = feed_in_pieces(parser, stream, [c % (len(stream) + 1) for c in cuts])
    assert [bytes(m.data) for m in got] == [d for d, _ in frames]
    assert parser.stats.incomplete == 0 and parser.stats.resyncs == 0


@PROPERTY
@given(st.binary(max_size=5000), st.lists(st.integers(0, 5000), max_size=6))
def test_random_bytes_never_crash_and_never_yield_a_frame(garbage, cuts):
    parser = ImageStreamParser(capacity=4096)
    assert feed_in_pieces(parser, garbage, [c % (len(garbage) + 1) for c in cuts]) == []
    # Afterwards, a good stream still comes through (at most the first frame is lost to a half-read packet).
    data, packets = raw_frame(50, 40, 3)
    got = parser.feed(b"".join(packets) * 3)
    assert 2 <= len(got) <= 3 and all(m.data == data for m in got)


@PROPERTY
@given(st.integers(0, 2**32 - 1), st.data())
def test_garbage_between_packets_never_yields_a_wrong_frame_and_is_recovered_from(seed, data):
    rng = np.random.default_rng(seed)
    frames, packets, starts = [], [], []
    for i in range(6):
        image, pk = raw_frame(int(rng.integers(8, 60)), int(rng.integers(8, 60)), seed + i)
        frames.append(image)
        starts.append(sum(map(len, packets)))
        packets += pk
    k = data.draw(st.integers(0, len(packets)), label="garbage before packet")
    garbage = data.draw(st.binary(min_size=1, max_size=3000), label="garbage")
    before = b"".join(packets[:k])
    stream = before + garbage + b"".join(packets[k:])
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=6), label="cuts")
    got = [bytes(m.data) for m in feed_in_pieces(ImageStreamParser(capacity=4096), stream, cuts)]
    assert is_ordered_subsequence(got, frames)
    # Garbage makes the parser skip at most one bogus packet (<= 1024 bytes) past its end, then resync.
    safe_from = len(before) + 2048
    for image, start in zip(frames, starts, strict=True):
        if start >= safe_from:
            assert image in got


@PROPERTY
@given(st.integers(1, 40_000), st.integers(0, 2**32 - 1))
def test_truncated_stream_then_reset_counts_the_frame_and_recovers(cut, seed):
    data, packets = raw_frame(100, 80, seed)
    stream = b"".join(packets)
    parser = ImageStreamParser()
    got = parser.feed((stream * 5)[: cut % (5 * len(stream))])
    assert all(m.data == data for m in got)
    partial = parser.in_frame
    parser.reset()
    assert parser.stats.incomplete == int(partial)
    assert [m.data for m in parser.feed(stream * 2)] == [data, data]


def test_interleaved_packets_of_other_functions_are_skipped():
    data, packets = raw_frame(64, 48, 5)
    crtp = encode_packet(CpxHeader(Target.HOST, Target.STM32, Function.CRTP, False), b"\x10\x20\x30")
    console = encode_packet(CpxHeader(Target.HOST, Target.STM32, Function.CONSOLE, True), b"hello\n")
    stream = packets[0] + crtp + packets[1] + console + b"".join(packets[2:]) + crtp
    parser = ImageStreamParser()
    assert [m.data for m in parser.feed(stream)] == [data]
    assert parser.stats.other_packets == 3 and parser.stats.resyncs == 0


def test_lp_flag_is_not_a_delimiter():
    # Routes from the ESP32 or STM32 leave LP at 0; frames still reassemble from the header's size.
    data = bytes(range(256)) * 10
    header = ImageHeader(64, 40, 1, ImageType.RAW, len(data))
    packets = image_packets(header, data, CpxHeader(Target.HOST, Target.GAP8, Function.APP, last_packet=False))
    assert ImageStreamParser().feed(b"".join(packets))[0].data == data


def test_a_header_mid_frame_starts_a_new_frame_and_counts_the_lost_one():
    _, pa = raw_frame(100, 50, 1)
    b, pb = raw_frame(100, 50, 2)
    parser = ImageStreamParser()
    got = parser.feed(b"".join(pa[:3]) + b"".join(pb))
    assert [m.data for m in got] == [b] and parser.stats.incomplete == 1


def test_oversized_header_is_refused_and_its_data_ignored():
    header = ImageHeader(2000, 2000, 1, ImageType.RAW, 4_000_000)
    stream = image_packets(header, bytes(4_000_000))
    parser = ImageStreamParser(max_image_bytes=1_000_000)
    data, packets = raw_frame(30, 30, 0)
    assert [m.data for m in parser.feed(b"".join(stream[:50]) + b"".join(packets))] == [data]
    assert parser.stats.bad_headers == 1


def jpeg_frame(width, height, seed, quality=90):
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.integers(0, 256, (height, width), dtype=np.uint8), (9, 9), 3)
    encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()
    return encoded, image_packets(ImageHeader(width, height, 1, ImageType.JPEG, len(encoded)), encoded)


def test_jpeg_packets_follow_the_gap8_layout_and_decode():
    encoded, packets = jpeg_frame(320, 320, 0)
    sizes = [len(p) - 4 for p in packets[1:]]
    # File header packet (up to the end of start-of-scan), the body in 1020-byte chunks, the end marker.
    assert packets[1][4:6] == b"\xff\xd8" and packets[-1][4:] == b"\xff\xd9"
    assert sizes[0] < 1020 and sizes[-1] == 2 and all(s == 1020 for s in sizes[1:-2])
    message = ImageStreamParser().feed(b"".join(packets))[0]
    assert message.data == encoded
    np.testing.assert_array_equal(decode_image(message), cv2.imdecode(np.frombuffer(encoded, np.uint8), 0))


def test_jpeg_without_markers_is_dropped():
    data = bytes(5000)
    packets = image_packets(ImageHeader(100, 100, 1, ImageType.JPEG, len(data)), data)
    parser = ImageStreamParser()
    assert parser.feed(b"".join(packets)) == [] and parser.stats.incomplete == 1


def test_jpeg_that_does_not_match_its_header_size_does_not_decode():
    encoded, _ = jpeg_frame(64, 64, 1)
    packets = image_packets(ImageHeader(80, 64, 1, ImageType.JPEG, len(encoded)), encoded)
    assert decode_image(ImageStreamParser().feed(b"".join(packets))[0]) is None


def test_recv_buffer_commit_path_matches_feed():
    data, packets = raw_frame(320, 320, 9)
    stream = b"".join(packets) * 3
    parser = ImageStreamParser(capacity=8192)
    got, pos = [], 0
    while pos < len(stream):
        buf = parser.recv_buffer()
        n = min(len(buf), 3000, len(stream) - pos)
        buf[:n] = stream[pos : pos + n]
        pos += n
        got += parser.commit(n, time_ns=pos)
    assert [m.data for m in got] == [data] * 3
    assert got[0].complete_time_ns > got[0].header_time_ns
