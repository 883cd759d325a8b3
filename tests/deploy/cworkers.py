"""Calls into the sanitized C core, run in the child process of `ccore.sanitized_executor` (numpy and
ctypes only: this module must not import torch)."""

from __future__ import annotations

import numpy as np

from cfkit.deploy import ccore


def net_run(library: str, blob: bytes, images: np.ndarray, band_rows: int) -> dict:
    """Maps, decoded results, memory report, ring sizes and schedule of a batch of frames."""
    core = ccore.NetCore(library, blob, band_rows)
    maps = core.infer_batch(images)
    return {"maps": maps, "results": [core.decode(m) for m in maps], "memory": core.memory(),
            "ring_rows": core.ring_rows(), "steps": core.steps(), "step_count": core.step_count}


def net_run_cores(library: str, blob: bytes, image: np.ndarray, band_rows: int, cores: int) -> np.ndarray:
    """One frame split over `cores` emulated cluster cores."""
    return ccore.NetCore(library, blob, band_rows).infer_cores(image, cores)


def net_load_error(library: str, blob: bytes, band_rows: int = 1) -> str:
    """The C core's error for a blob (or band height), '' if it loads."""
    try:
        ccore.NetCore(library, blob, band_rows)
    except ccore.CoreError as exc:
        return str(exc)
    return ""


def sigmoid_and_crc(library: str, logits: np.ndarray, frac_bits: int, data: bytes) -> tuple[np.ndarray, int]:
    return ccore.sigmoid_q16(library, logits, frac_bits), ccore.crc32(library, data)


def msg_encode(library: str, fields: tuple[int, int, int, int, int]) -> bytes:
    return ccore.msg_encode(library, fields)


def msg_parse(library: str, stream: bytes) -> tuple[list[tuple[int, ...]], tuple[int, int, int]]:
    return ccore.msg_parse(library, stream)


def crc_past_the_end(library: str) -> int:
    """Reads one byte past a heap buffer: AddressSanitizer must abort."""
    import ctypes

    buffer = ctypes.create_string_buffer(4096)  # large enough for malloc (ASan's), not Python's small-object pool
    return ccore._net_library(library).cfk_crc32(ctypes.cast(buffer, ctypes.c_char_p), 4097)
