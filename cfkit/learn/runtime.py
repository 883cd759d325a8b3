"""How a training run uses the machine it runs on: the device, the precision (bf16 only where the hardware
computes it natively), channels-last memory, glibc's allocation thresholds and `torch.compile`. None of it
changes what a run computes beyond rounding; measurements: `benchmarks/train_speed.py` and docs/speed.md.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
from collections.abc import Callable, Iterator

import torch

from cfkit.errors import ConfigError

log = logging.getLogger(__name__)


@contextlib.contextmanager
def torch_threads(count: int | None = None) -> Iterator[None]:
    """torch's thread count set to `count` inside the block (None: left as it is), the caller's again after."""
    threads = torch.get_num_threads()
    if count is not None:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def resolve_device(name: str) -> torch.device:
    """`auto` picks CUDA when present; asking for CUDA without a GPU is an error."""
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda but no CUDA GPU is available (use --device cpu or auto)")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def native_bf16(device: torch.device) -> bool:
    """Whether `device` computes bf16 in hardware: AMX or AVX512-BF16 on a CPU, bf16 support on a GPU."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in checks)


def resolve_precision(name: str, device: torch.device) -> str:
    """`auto` is bf16 where `device` computes it natively and fp32 elsewhere; `bf16` and `fp32` stay.

    Without AMX or AVX512-BF16 (e.g. an AVX2-only CPU) bf16 autocast is emulated and several times slower than
    fp32, so an explicit `bf16` there is kept but warned about.
    """
    if name == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if name == "bf16" and not native_bf16(device):
        log.warning("--precision bf16 on a %s without native bf16: emulated, several times slower than fp32 "
                    "(--precision auto picks fp32 here)", device.type.upper())
    return name


def channels_last(precision: str, device: torch.device, capability: str | None = None) -> bool:
    """Whether training keeps activations channels-last: fp32 on a CPU running one thread, or on an AVX512 CPU
    (`capability`: torch's word for this CPU's vector unit), where it is faster. On more threads of an AVX2 CPU
    PyTorch's channels-last batch norm stops scaling and the plain layout wins (measurements in docs/speed.md)."""
    if precision != "fp32" or device.type != "cpu":
        return False
    capability = torch.backends.cpu.get_cpu_capability() if capability is None else capability
    return torch.get_num_threads() == 1 or capability.startswith("AVX512")


MMAP_THRESHOLD_BYTES = 1 << 30  # up to 1 GiB from the heap, not mmap
TRIM_THRESHOLD_BYTES = 1 << 31  # keep up to 2 GiB of free heap


def keep_large_allocations() -> None:
    """Stop glibc from returning each freed activation to the OS and faulting it in again on the next step.

    Activations of 200 MB and more are past glibc's mmap threshold; raising both thresholds (as
    MALLOC_MMAP_THRESHOLD_ / MALLOC_TRIM_THRESHOLD_ would) keeps them on the heap. No effect where glibc is not
    the allocator.
    """
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, MMAP_THRESHOLD_BYTES)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, TRIM_THRESHOLD_BYTES)  # M_TRIM_THRESHOLD


class CompiledForward:
    """The model's forward pass through `torch.compile` for full batches, eager for the rest.

    One fixed shape keeps it to a single compilation (the epoch's last, smaller batch would trigger a second,
    dynamic-shape one). The compiled module shares the model's parameters and buffers. If the first compiled
    call fails (no working C++ compiler, an unsupported platform) the run goes on in eager mode.
    """

    def __init__(self, model: torch.nn.Module, batch: int):
        self.model, self.batch = model, batch
        self.compiled: Callable | None = torch.compile(model, dynamic=False)
        self.proven = False

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        if self.compiled is None or len(images) != self.batch:
            return self.model(images)
        if self.proven:
            return self.compiled(images)
        try:
            logits = self.compiled(images)
        except Exception as exc:  # any compiler failure: the eager model computes the same
            log.warning("torch.compile failed (%s: %s); training in eager mode", type(exc).__name__,
                        str(exc).splitlines()[0] if str(exc) else "")
            self.compiled = None
            return self.model(images)
        self.proven = True
        return logits
