"""Frame sources whose every image says which call made it, so tests can prove a frame is not corrupt."""

from __future__ import annotations

import threading

import numpy as np


class CountingSource:
    """`frame_source` for the simulated AI-deck: image `k` is a fixed random image XOR `k`, with `k` in its
    first four pixels (little-endian)."""

    def __init__(self, width: int = 320, height: int = 320, seed: int = 0):
        self.base = np.random.default_rng(seed).integers(0, 256, (height, width), dtype=np.uint8)
        self.calls = 0
        self._lock = threading.Lock()

    def expected(self, k: int) -> np.ndarray:
        image = self.base ^ np.uint8(k % 251)
        flat = image.reshape(-1)
        flat[:4] = np.frombuffer(np.uint32(k).tobytes(), np.uint8)[: min(4, flat.size)]
        return image

    def __call__(self) -> np.ndarray:
        with self._lock:
            k = self.calls
            self.calls += 1
        return self.expected(k)

    @staticmethod
    def index(image: np.ndarray) -> int:
        return int(np.frombuffer(np.ascontiguousarray(image).reshape(-1)[:4].tobytes(), np.uint32)[0])
