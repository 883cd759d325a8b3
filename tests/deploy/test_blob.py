import dataclasses
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.deploy.blob import BlobError, c_header, check_model, load_blob, read_blob, write_blob
from cfkit.errors import InputError
from tests.deploy.conftest import integer_model


@pytest.mark.parametrize("variant", ["reference", "paper"])
def test_blob_round_trips(variant):
    model = integer_model(variant, 64)
    blob = write_blob(model)
    back = read_blob(blob)
    assert back.variant == variant and back.in_size == (64, 64) and back.out_size == (8, 8)
    assert len(back.layers) == len(model.layers)
    for a, b in zip(model.layers, back.layers, strict=True):
        assert (a.kind, a.kernel, a.stride, a.pad, a.in_size, a.out_size, a.shift, a.out_int32) == \
               (b.kind, b.kernel, b.stride, b.pad, b.in_size, b.out_size, b.shift, b.out_int32)
        if a.kind == "conv":
            assert np.array_equal(a.weights, b.weights) and np.array_equal(a.k, b.k)
            assert np.array_equal(a.lam, b.lam)
    assert write_blob(back) == blob


BLOB = write_blob(integer_model("reference", 64))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, len(BLOB) - 1), st.integers(1, 255))
def test_any_corrupt_byte_is_refused(position, flip):
    corrupt = bytearray(BLOB)
    corrupt[position] ^= flip
    with pytest.raises(BlobError):
        read_blob(bytes(corrupt))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, len(BLOB) - 1))
def test_truncated_blobs_are_refused(length):
    with pytest.raises(BlobError):
        read_blob(BLOB[:length])


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(BlobError, match="CRC-32 mismatch"):
        read_blob(BLOB[:-1] + bytes([BLOB[-1] ^ 1]))
    with pytest.raises(BlobError, match="format version 2"):
        read_blob(BLOB[:4] + b"\x02\x00" + BLOB[6:])
    with pytest.raises(BlobError, match="not a cfkit network blob"):
        read_blob(b"ONNX" + BLOB[4:])
    path = tmp_path / "bad.bin"
    path.write_bytes(BLOB[:100])
    with pytest.raises(InputError, match=r"bad\.bin: .*header announces"):
        load_blob(path)
    with pytest.raises(InputError, match="cannot read"):
        load_blob(tmp_path / "missing.bin")


def test_models_beyond_the_format_are_refused():
    model = integer_model("reference", 64)
    first = model.layers[0]
    broken = dataclasses.replace(model, layers=(dataclasses.replace(first, shift=41), *model.layers[1:]))
    with pytest.raises(BlobError, match="shift 41"):
        check_model(broken)
    wrong_chain = dataclasses.replace(model, layers=(model.layers[1], *model.layers[1:]))
    with pytest.raises(BlobError, match="does not match the previous"):
        check_model(wrong_chain)


def test_c_header_holds_the_same_bytes():
    model = integer_model("reference", 64)
    text = c_header(BLOB, model, band_rows=1, arena_bytes=1234)
    values = bytes(int(h, 16) for h in re.findall(r"0x([0-9A-F]{2}),", text))
    assert values == BLOB
    crc = int.from_bytes(BLOB[12:16], "little")
    assert f"#define CFK_MODEL_CRC32 0x{crc:08X}u" in text and "#define CFK_MODEL_ARENA_BYTES 1234u" in text
    assert text.startswith("/*") and "#ifndef CFK_MODEL_INT8_H" in text
