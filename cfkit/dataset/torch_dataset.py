"""A PyTorch `Dataset` over a dataset directory: frames stay memory-mapped, nothing is copied into RAM."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from cfkit.dataset.format import SPLIT_CODES, DatasetDir, open_dataset
from cfkit.dataset.splits import split_name


class FrameDataset(Dataset):
    """Frames of one or more splits.

    Each item is a dict: `image` (float32 `[1, H, W]` in [0, 1]), `u`, `v` (px, NaN if unknown), `visible`,
    `led` (1, 0 or -1), `split`, `index` (row in the dataset directory).

    Args:
        dataset: a dataset directory (path or opened).
        splits: which of `T_l`, `T_u`, `Q` (or `test`) to include.
    """

    def __init__(self, dataset: str | Path | DatasetDir, splits: tuple[str, ...] = ("T_l", "T_u")):
        self.dataset = dataset if isinstance(dataset, DatasetDir) else open_dataset(dataset)
        codes = [SPLIT_CODES[split_name(s)] for s in splits]
        self.rows = np.flatnonzero(np.isin(self.dataset.labels["split"], codes))

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        row = int(self.rows[item])
        labels = self.dataset.labels
        # np.array copies just this frame out of the memory map.
        image = torch.from_numpy(np.array(self.dataset.images[row], dtype=np.float32) / 255.0)[None]
        return {
            "image": image,
            "u": torch.tensor(float(labels["u"][row])),
            "v": torch.tensor(float(labels["v"][row])),
            "visible": torch.tensor(bool(labels["visible"][row])),
            "led": torch.tensor(int(labels["led"][row])),
            "split": torch.tensor(int(labels["split"][row])),
            "index": torch.tensor(row),
        }
