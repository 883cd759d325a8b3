"""The deployed cores behind the simulator's onboard twin (`cfkit.sim.onboard.OnboardCores`).

`DeployedCores` gives the simulated AI-deck and Crazyflie what the real ones run: the integer network
(`cfkit.deploy.intmodel`, the numpy reference bit-exact with the GAP8's C core) with its integer decoding and
16-byte result message (`cfkit.deploy.message`), and the STM32 servo core (`firmware_app/stm32/core/cfk_servo.c`)
host-compiled and cached (`servo_library`), through ctypes. `load_cores` reads a `model_int8.bin` for
`cfkit sim serve --onboard-model`, whose command passes it to `cfkit.sim.serve.serve`.

Frames larger than the network's input are area-resized onto it (`camera_input`, the HM01B0's 2 x 2 binning
for a 160 x 160 network on 320 x 320 frames); the real GAP8 app crops instead (its networks take the full
320 x 320 frame).
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cfkit.deploy import ccore
from cfkit.deploy.blob import find_blob, load_blob
from cfkit.deploy.intmodel import IntegerModel, decode_integer, run_integer
from cfkit.deploy.message import ResultMessage, encode
from cfkit.learn.predict import camera_input


def cache_dir() -> Path:
    """Where the host-compiled cores live: `$XDG_CACHE_HOME/cfkit/ccore`, else `~/.cache/cfkit/ccore`."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cfkit" / "ccore"


def servo_library() -> Path:
    """The STM32 servo core built with `-O2` for this host, cached by the hash of its sources and the compiler.

    Raises:
        BuildError: no C compiler, or it failed.
    """
    root = ccore.firmware_dir()
    _, includes, _ = ccore.TARGETS["stm32"]
    digest = hashlib.sha256(ccore.compiler().encode())
    for folder in includes:
        for path in sorted((root / folder).glob("*.[ch]")):
            digest.update(path.name.encode() + path.read_bytes())
    out = cache_dir() / digest.hexdigest()[:16]
    library = out / "libcfk_stm32.so"
    if not library.is_file():
        out.mkdir(parents=True, exist_ok=True)
        built = ccore.build("stm32", out, sanitize=False, name=f"libcfk_stm32.{os.getpid()}.tmp.so")
        built.replace(library)  # atomic: another process building the same never sees half a file
    return library


class DeployedCores:
    """The integer network and the C servo core, as `cfkit.sim.onboard`'s apps take them.

    Args:
        model: the integer network the GAP8 runs.
        library: builds (or finds) the STM32 core; called once, when the servo app first needs it.
    """

    def __init__(self, model: IntegerModel, library: Callable[[], Path] = servo_library):
        self.model = model
        self.name = model.variant
        self.in_size = model.in_size
        self._build = library

    @functools.cached_property
    def library(self) -> Path:
        """The STM32 core's shared library (built on first use)."""
        return self._build()

    def servo_defaults(self) -> dict:
        """`cfk_servo_default_params` as a dict."""
        return ccore.ServoCore.default_params(self.library)

    def new_servo(self) -> ccore.ServoCore:
        """A fresh servo core (power-on state)."""
        return ccore.ServoCore(self.library)

    def infer(self, frame: np.ndarray, frame_id: int) -> bytes:
        """One frame's 16-byte result message, as the GAP8 computes it."""
        model = self.model
        maps = run_integer(model, camera_input(frame, model.in_size))
        result = decode_integer(maps, model.stride, model.logit_frac_bits)
        # In the frame's pixels (the network may take a binned frame), 1/16 px.
        sx, sy = frame.shape[1] / model.in_size[1], frame.shape[0] / model.in_size[0]
        u_q4 = round((result.u_q4 + 8) * sx - 8)
        v_q4 = round((result.v_q4 + 8) * sy - 8)
        return encode(ResultMessage(frame_id & 0xFFFFFFFF, max(0, min(0xFFFF, u_q4)), max(0, min(0xFFFF, v_q4)),
                                    result.led_q16, result.confidence_q16))


def load_cores(path: Path) -> DeployedCores:
    """The cores for `--onboard-model PATH` (`model_int8.bin`, or a `cfkit export` directory holding it).

    Raises:
        ConfigError: none found there.
        InputError: the network cannot be read.
    """
    return DeployedCores(load_blob(find_blob(None, path, "--onboard-model")))
