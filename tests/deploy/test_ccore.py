"""The C inference core (built with ASan + UBSan, run through ctypes in a child process) against the numpy
integer reference: bit-identical maps and results, the same schedule and ring sizes, clear errors."""

import subprocess
import zlib

import numpy as np
import pytest

from cfkit.deploy import ccore
from cfkit.deploy.blob import write_blob
from cfkit.deploy.intmodel import decode_integer, run_integer
from cfkit.deploy.memplan import L2_BYTES, memory_plan, ring_rows, schedule
from tests.deploy import cworkers
from tests.deploy.conftest import integer_model
from tests.deploy.synthetic import structured_frames, synthetic_frames


def _frames(size: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([
        rng.integers(0, 256, (12, size, size), dtype=np.uint8),  # uniform noise
        np.clip(rng.normal(128, 60, (6, size, size)), 0, 255).astype(np.uint8),
        synthetic_frames(10, size, seed)["images"],  # blobs on clutter
        structured_frames(size),
    ])


@pytest.mark.parametrize(("variant", "size", "band_rows"), [
    ("reference", 64, 1), ("reference", 64, 3), ("reference", 96, 2), ("reference", 96, 12), ("reference", 96, 96),
    ("paper", 64, 1), ("paper", 64, 64), ("paper", 96, 2),
])
def test_c_core_is_bit_identical_to_the_integer_reference(gap8_asan, sanitized, variant, size, band_rows):
    model = integer_model(variant, size)
    blob = write_blob(model)
    frames = _frames(size, seed=size + band_rows)
    got = sanitized.submit(cworkers.net_run, gap8_asan, blob, frames, band_rows).result(timeout=300)
    expected = run_integer(model, frames)
    assert got["maps"].dtype == np.int32 and np.array_equal(got["maps"], expected)
    assert got["results"] == [decode_integer(m, model.stride) for m in expected]
    assert got["ring_rows"] == ring_rows(model, band_rows)
    assert got["steps"] == [(s.layer, s.first, s.count) for s in schedule(model, band_rows)]
    plan = memory_plan(model, band_rows, len(blob))
    memory = got["memory"]
    assert (memory["blob"], memory["input"], memory["arena"], memory["output"]) == \
           (plan.blob_bytes, plan.input_bytes, plan.arena_bytes, plan.output_bytes)


@pytest.mark.parametrize("cores", [2, 3, 8])
def test_core_shares_of_every_step_add_up_to_the_frame(gap8_asan, sanitized, cores):
    model = integer_model("paper", 64)
    frame = _frames(64, 3)[0]
    got = sanitized.submit(cworkers.net_run_cores, gap8_asan, write_blob(model), frame, 1, cores).result(timeout=120)
    assert np.array_equal(got, run_integer(model, frame))


def test_320_frames_in_row_bands_match_and_fit_the_l2(gap8_asan, sanitized):
    model = integer_model("reference", 320)
    blob = write_blob(model)
    frames = np.stack([synthetic_frames(1, 320, 9)["images"][0], structured_frames(320)[3]])
    got = sanitized.submit(cworkers.net_run, gap8_asan, blob, frames, 1).result(timeout=300)
    assert np.array_equal(got["maps"], run_integer(model, frames))
    plan = memory_plan(model, 1, len(blob))
    memory = got["memory"]
    assert memory["arena"] == plan.arena_bytes < 40 * 1024  # the first layer's full output is 800 KB
    assert memory["total"] == memory["blob"] + memory["input"] + memory["arena"] + memory["output"] + memory["state"]
    assert memory["total"] < L2_BYTES and plan.fits_l2


def test_integer_sigmoid_and_crc_match_python(gap8_asan, sanitized):
    from cfkit.deploy.intmodel import sigmoid_q16

    rng = np.random.default_rng(0)
    logits = np.concatenate([rng.integers(-40000, 40000, 3000), [-(2**31), 2**31 - 1, 0, 16 << 10, -(16 << 10)]])
    data = rng.integers(0, 256, 999, dtype=np.uint8).tobytes()
    c_sigmoid, c_crc = sanitized.submit(cworkers.sigmoid_and_crc, gap8_asan, logits, 10, data).result(timeout=60)
    assert np.array_equal(c_sigmoid, sigmoid_q16(logits, 10))
    assert c_crc == zlib.crc32(data)


def test_corrupt_and_foreign_blobs_get_a_clear_error(gap8_asan, sanitized):
    blob = bytearray(write_blob(integer_model("reference", 64)))
    cases = {}
    corrupt = bytearray(blob)
    corrupt[5000] ^= 0x10  # a weight
    cases["crc"] = bytes(corrupt)
    cases["magic"] = b"ONNX" + bytes(blob[4:])
    cases["version"] = bytes(blob[:4]) + b"\x07\x00" + bytes(blob[6:])
    cases["truncated"] = bytes(blob[:-8])
    errors = {name: sanitized.submit(cworkers.net_load_error, gap8_asan, data).result(timeout=60)
              for name, data in cases.items()}
    assert "CRC-32 mismatch" in errors["crc"]
    assert "not a cfkit network blob" in errors["magic"]
    assert "format version" in errors["version"]
    assert "truncated" in errors["truncated"]
    assert sanitized.submit(cworkers.net_load_error, gap8_asan, bytes(blob)).result(timeout=60) == ""
    assert "invalid argument" in sanitized.submit(cworkers.net_load_error, gap8_asan, bytes(blob), 0).result(60)


def test_the_sanitizers_are_live(gap8_asan):
    """An out-of-bounds read in the library must kill the child, or the tests above prove less."""
    from concurrent.futures.process import BrokenProcessPool

    with ccore.sanitized_executor() as pool, pytest.raises(BrokenProcessPool):
        pool.submit(cworkers.crc_past_the_end, gap8_asan).result(timeout=60)


def test_api_check_runs_clean_with_sanitizers(tmp_path):
    exe = ccore.build("gap8", tmp_path, sanitize=True, shared=False, name="api_check",
                      extra_sources=(ccore.firmware_dir() / ccore.API_CHECKS["gap8"],))
    result = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr


def test_core_uses_no_floating_point(tmp_path):
    """x86 GCC with -mgeneral-regs-only refuses any float or double operation: the GAP8 has no FPU."""
    root = ccore.firmware_dir()
    cmd = [ccore.compiler(), *ccore.STRICT_FLAGS, "-O2", "-mgeneral-regs-only", f"-I{root / 'gap8/core'}",
           f"-I{root / 'common'}", "-c", str(root / "gap8/core/cfk_net.c"), str(root / "common/cfk_msg.c")]
    result = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=120, check=False)
    assert result.returncode == 0, result.stderr


def test_sigmoid_table_header_is_generated_from_python():
    header = ccore.firmware_dir() / ccore.SIGMOID_LUT_HEADER
    assert header.read_text() == ccore.sigmoid_lut_header()
