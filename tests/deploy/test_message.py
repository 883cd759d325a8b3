"""The GAP8 -> STM32 result message: Python codec and stream parser, and the C codec agreeing with them."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.deploy.message import SIZE, ResultMessage, StreamParser, crc16, decode, encode
from tests.deploy import cworkers

messages = st.builds(ResultMessage, st.integers(0, 2**32 - 1), st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1),
                     st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1))


def test_crc_check_value_and_layout_by_hand():
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE's published check value
    wire = encode(ResultMessage(frame_id=0x01020304, u_q4=2600, v_q4=1400, led_q16=40000, confidence_q16=65000))
    assert len(wire) == SIZE and wire[:2] == b"\xcf\x01" and wire[2:6] == b"\x04\x03\x02\x01"
    assert wire[6:8] == (2600).to_bytes(2, "little")


@given(messages)
def test_round_trip(msg):
    wire = encode(msg)
    assert decode(wire) == msg
    assert decode(wire[:-1] + bytes([wire[-1] ^ 1])) is None


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(messages, st.binary(max_size=40).map(lambda b: bytes(x for x in b if x != 0xCF))),
                max_size=8))
def test_parser_finds_every_message_between_garbage(pieces):
    stream = b"".join(junk + encode(msg) for msg, junk in pieces)
    parser = StreamParser()
    found = []
    for i in range(0, len(stream), 7):  # arbitrary chunking
        found += parser.feed(stream[i:i + 7])
    assert found == [msg for msg, _ in pieces]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(messages.map(encode), st.binary(max_size=24),
                          messages.map(lambda m: encode(m)[:-3] + b"\xcf\x01\x00")), max_size=10))
def test_c_parser_and_codec_agree_with_python(gap8_asan, sanitized, chunks):
    stream = b"".join(chunks)
    parser = StreamParser()
    expected = [(m.frame_id, m.u_q4, m.v_q4, m.led_q16, m.confidence_q16) for m in parser.feed(stream)]
    found, counters = sanitized.submit(cworkers.msg_parse, gap8_asan, stream).result(timeout=60)
    assert found == expected
    assert counters == (parser.messages, parser.bad_crc, parser.skipped_bytes)


def test_c_encoder_writes_the_python_bytes(gap8_asan, sanitized):
    rng = np.random.default_rng(0)
    for _ in range(20):
        fields = (int(rng.integers(0, 2**32)), *(int(x) for x in rng.integers(0, 2**16, 4)))
        c_bytes = sanitized.submit(cworkers.msg_encode, gap8_asan, fields).result(timeout=60)
        assert c_bytes == encode(ResultMessage(*fields))
