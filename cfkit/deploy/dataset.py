"""Read a dataset directory (the contract `cfkit split` writes) with numpy alone: what export needs.

`images.npy` is uint8 `[N, H, W]` (memory-mapped), `labels.npz` holds per-frame arrays, at least `split`
(0 = T_l, 1 = T_u, 2 = Q), `u`, `v` (px), `visible` and `led` (LED state; non-zero = on).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cfkit.arrays import load_npy, load_npz
from cfkit.errors import InputError

SPLIT_LABELED, SPLIT_UNLABELED, SPLIT_TEST = 0, 1, 2
REQUIRED_LABELS = ("split", "u", "v", "visible", "led")


@dataclass(frozen=True)
class Dataset:
    """A dataset directory, opened.

    Attributes:
        path: the directory.
        images: uint8 `(N, H, W)`, memory-mapped.
        labels: per-frame arrays of `labels.npz`, each of length N.
    """

    path: Path
    images: np.ndarray
    labels: dict[str, np.ndarray]

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.images.shape[1]), int(self.images.shape[2])

    def indices(self, *splits: int) -> np.ndarray:
        """Frame indices of the given splits, in file order."""
        return np.flatnonzero(np.isin(self.labels["split"], splits))


def open_dataset(path: str | Path) -> Dataset:
    """Open a dataset directory; raises InputError naming what is missing or malformed."""
    path = Path(path)
    if not path.is_dir():
        raise InputError(path, "not a dataset directory (it does not exist)")
    images_path, labels_path = path / "images.npy", path / "labels.npz"
    for needed in (images_path, labels_path):
        if not needed.is_file():
            raise InputError(path, f"not a dataset directory: it has no {needed.name}")
    images = load_npy(images_path, mmap=True)
    if images.dtype != np.uint8 or images.ndim != 3:
        raise InputError(images_path, f"expected uint8 [N, H, W] images, got {images.dtype} {list(images.shape)}")
    labels = load_npz(labels_path)
    missing = [name for name in REQUIRED_LABELS if name not in labels]
    if missing:
        raise InputError(labels_path, f"missing label arrays: {', '.join(missing)}")
    wrong = [name for name in REQUIRED_LABELS if len(labels[name]) != len(images)]
    if wrong:
        raise InputError(labels_path, f"{', '.join(wrong)} do not have one entry per image ({len(images)})")
    return Dataset(path, images, labels)
