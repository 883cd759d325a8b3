"""The frames one training run learns from: `select_labeled` draws the `T_l` subsample, `training_data`
gathers a strategy's frames (read batch by batch) and labels, and `TrainingData.epoch_order` orders an epoch."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from cfkit.dataset.format import DatasetDir, FrameReader
from cfkit.errors import ConfigError, InputError
from cfkit.learn.config import JOINED, TrainConfig


class TrainingFrames:
    """A run's frames: `frames[index]` is a uint8 tensor `[B, H, W]` read from the dataset (`FrameReader`), so the
    frames are not held in memory; `index` a tensor or array of positions, or a slice."""

    def __init__(self, reader: FrameReader):
        self.reader = reader

    def __len__(self) -> int:
        return len(self.reader)

    def __getitem__(self, index: torch.Tensor | np.ndarray | slice) -> torch.Tensor:
        if isinstance(index, torch.Tensor):
            index = index.numpy()
        return torch.from_numpy(self.reader[index])


@dataclass
class TrainingData:
    """The frames one run trains on (read batch by batch) and their labels, in memory."""

    images: TrainingFrames  # [N, H, W] uint8
    u: torch.Tensor  # px, NaN where no usable position label
    v: torch.Tensor
    labelled: torch.Tensor  # bool: the position label is used
    led: torch.Tensor  # int: 1, 0, -1
    labeled_rows: np.ndarray  # dataset rows of the labelled frames used
    rows: np.ndarray  # dataset rows of all frames used
    samples_per_epoch: int  # len(rows), or LED-P's for the step-matched baseline (passes over rows repeated)

    def epoch_order(self, generator: torch.Generator) -> torch.Tensor:
        """One epoch's sample order: a permutation of the rows, repeated as often as `samples_per_epoch` needs."""
        n = len(self.rows)
        passes = -(-self.samples_per_epoch // n)
        return torch.cat([torch.randperm(n, generator=generator) for _ in range(passes)])[:self.samples_per_epoch]


def select_labeled(dataset: DatasetDir, config: TrainConfig) -> np.ndarray:
    """Rows of `T_l` this run uses: all, or a seeded subsample (the same for every strategy of a seed)."""
    rows = dataset.indices("T_l")
    if len(rows) == 0:
        raise InputError(dataset.path, "the dataset has no T_l frames (position-labelled training set)")
    count = len(rows)
    if config.labeled is not None:
        count = config.labeled
    elif config.labeled_fraction is not None:
        count = max(1, round(config.labeled_fraction * len(rows)))
    if count > len(rows):
        raise ConfigError(f"--labeled {count} but T_l holds only {len(rows)} frames")
    rng = np.random.default_rng([config.seed if config.subset_seed is None else config.subset_seed, 1])
    return np.sort(rng.choice(rows, count, replace=False)) if count < len(rows) else rows


def training_data(dataset: DatasetDir, config: TrainConfig) -> TrainingData:
    """Gather a strategy's training frames into memory (the task phase's for Table I's alternatives)."""
    labeled_rows = select_labeled(dataset, config)
    joined = joined_rows(dataset, labeled_rows)
    samples_per_epoch = None
    if config.strategy in JOINED:
        rows, labelled_rows = joined, labeled_rows
    elif config.strategy == "ub":  # every training frame with its position label
        rows = np.sort(np.concatenate([dataset.indices("T_l"), dataset.indices("T_u")]))
        labelled_rows = rows
    else:  # bas-tl, bas-tl-steps, dummy and the alternatives: T_l (subsample) alone
        rows, labelled_rows = labeled_rows, labeled_rows
        if config.strategy == "bas-tl-steps":
            samples_per_epoch = len(joined)
    return gather(dataset, rows, labelled_rows, labeled_rows, samples_per_epoch)


def joined_rows(dataset: DatasetDir, labeled_rows: np.ndarray) -> np.ndarray:
    """LED-P's training rows: the labelled ones used and `T_u`."""
    return np.sort(np.concatenate([labeled_rows, dataset.indices("T_u")]))


def gather(dataset: DatasetDir, rows: np.ndarray, labelled_rows: np.ndarray, labeled_rows: np.ndarray | None = None,
           samples_per_epoch: int | None = None) -> TrainingData:
    """`rows` of a dataset in memory, the position labels of those in `labelled_rows` (the others NaN).

    `labeled_rows` is what the run records as its labelled frames (default: `labelled_rows`).
    """
    labels = dataset.labels
    labelled = np.isin(rows, labelled_rows)
    visible = labels["visible"][rows]
    u = np.where(labelled & visible, labels["u"][rows], np.nan).astype(np.float32)
    v = np.where(labelled & visible, labels["v"][rows], np.nan).astype(np.float32)
    return TrainingData(TrainingFrames(FrameReader(dataset.images, rows)), torch.from_numpy(u), torch.from_numpy(v),
                        torch.from_numpy(labelled), torch.from_numpy(labels["led"][rows].astype(np.int64)),
                        labelled_rows if labeled_rows is None else labeled_rows, rows, samples_per_epoch or len(rows))
