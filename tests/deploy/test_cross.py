"""Cross-compilation of the portable cores for the GAP8's RV32IMC and the Crazyflie's Cortex-M4F, and the GAP8
core run under QEMU on RV32 against the numpy reference.

Needs Debian's gcc-riscv64-unknown-elf, picolibc-riscv64-unknown-elf, gcc-arm-none-eabi,
libnewlib-arm-none-eabi and (for the QEMU runs) qemu-system-misc. Without them these tests are skipped,
and they fail instead when CFKIT_REQUIRE_CROSS=1 (CI sets it)."""

import os
import re
import shutil
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

from cfkit.deploy import ccore
from cfkit.deploy.blob import c_header, write_blob
from cfkit.deploy.intmodel import decode_integer, run_integer
from cfkit.deploy.memplan import CORE_STATE_BYTES_ILP32, memory_plan
from tests.deploy.conftest import integer_model
from tests.deploy.synthetic import structured_frames, synthetic_frames

SMOKE = ccore.firmware_dir() / "cross_smoke.sh"
PICOLIBC_SPECS = Path("/usr/lib/picolibc/riscv64-unknown-elf/picolibc.specs")
DRIVER = Path(__file__).parent / "c" / "frames_check.c"


def _require(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None and not Path(t).is_file()]
    if missing:
        message = f"cross toolchain missing: {', '.join(missing)} (see firmware_app/cross_smoke.sh)"
        if os.environ.get("CFKIT_REQUIRE_CROSS") == "1":
            pytest.fail(message)
        pytest.skip(message)


def test_cross_smoke_script():
    _require("riscv64-unknown-elf-gcc", "arm-none-eabi-gcc", str(PICOLIBC_SPECS))
    result = subprocess.run([str(SMOKE)], capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "cross_smoke: ok" in result.stdout


def _frames_data(tmp_path: Path, variant: str) -> tuple[Path, int]:
    model = integer_model(variant, 64)
    blob = write_blob(model)
    frames = np.concatenate([synthetic_frames(4, 64, 21)["images"], structured_frames(64)[:4],
                             np.random.default_rng(5).integers(0, 256, (2, 64, 64), dtype=np.uint8)])
    maps = run_integer(model, frames)
    plan = memory_plan(model, 2, len(blob))
    (tmp_path / "model_int8.h").write_text(c_header(blob, model, 2, plan.arena_bytes))
    lines = ['#include "model_int8.h"', f"#define FRAME_COUNT {len(frames)}u",
             f"static const uint8_t frames[FRAME_COUNT][{64 * 64}] = {{"]
    lines += ["{" + ",".join(str(int(v)) for v in f.ravel()) + "}," for f in frames]
    lines += ["};", "static const uint32_t expected_crc[FRAME_COUNT] = {"]
    lines += [f"0x{zlib.crc32(m.astype('<i4').tobytes()):08X}u," for m in maps]
    lines += ["};", "static const uint16_t expected[FRAME_COUNT][4] = {"]
    for m in maps:
        r = decode_integer(m, model.stride)
        lines.append(f"{{{r.u_q4}u, {r.v_q4}u, {r.led_q16}u, {r.confidence_q16}u}},")
    lines += ["};", ""]
    (tmp_path / "frames_data.h").write_text("\n".join(lines))
    return tmp_path, len(frames)


def _check_output(stdout: str, count: int) -> int:
    match = re.search(r"frames (\d+) mismatches (\d+) state_bytes (\d+)", stdout)
    assert match, stdout
    assert (int(match[1]), int(match[2])) == (count, 0), stdout
    return int(match[3])


@pytest.mark.parametrize("variant", ["reference", "paper"])
def test_generated_header_and_core_on_the_host(tmp_path, variant):
    data_dir, count = _frames_data(tmp_path, variant)
    exe = ccore.build("gap8", tmp_path, sanitize=True, shared=False, name="frames_check",
                      extra_sources=(DRIVER,), include_dirs=(data_dir,))
    result = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    _check_output(result.stdout, count)


@pytest.mark.parametrize("variant", ["reference", "paper"])
def test_rv32imc_build_is_bit_identical_under_qemu(tmp_path, variant):
    _require("riscv64-unknown-elf-gcc", str(PICOLIBC_SPECS), "qemu-system-riscv32")
    data_dir, count = _frames_data(tmp_path, variant)
    root = ccore.firmware_dir()
    elf = tmp_path / "frames_check.elf"
    cmd = ["riscv64-unknown-elf-gcc", *ccore.STRICT_FLAGS, "-march=rv32imc", "-mabi=ilp32", "-O2",
           f"--specs={PICOLIBC_SPECS}", "--oslib=semihost", "--crt0=semihost",
           "-Wl,--defsym=__flash=0x80000000,--defsym=__flash_size=0x100000,"
           "--defsym=__ram=0x80100000,--defsym=__ram_size=0x80000",
           f"-I{root / 'gap8/core'}", f"-I{data_dir}", str(root / "gap8/core/cfk_net.c"), str(DRIVER), "-o", str(elf)]
    build = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert build.returncode == 0, build.stderr
    console = tmp_path / "semihosting.txt"  # the program's stdout, through a QEMU chardev
    run = subprocess.run(["qemu-system-riscv32", "-machine", "virt", "-cpu", "rv32", "-bios", "none", "-display",
                          "none", "-monitor", "none", "-serial", "none", "-chardev", f"file,id=sh,path={console}",
                          "-semihosting-config", "enable=on,target=native,chardev=sh", "-kernel", str(elf)],
                         capture_output=True, text=True, timeout=300, check=False, stdin=subprocess.DEVNULL)
    output = console.read_text() if console.exists() else ""
    assert run.returncode == 0, output + run.stderr
    # the 32-bit struct sizes the GAP8 memory plan counts
    assert _check_output(output, count) == CORE_STATE_BYTES_ILP32
