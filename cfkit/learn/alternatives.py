"""Training Table I's alternatives (`aep`, `ednn`, `frontnet`, `clip`; what each is: `cfkit.learn.config`) with
the FCN's machinery: the same run directory, checkpoints and resume, augmentation, Adam and the paper's
learning-rate schedule (applied to each phase on its own), and the same `EpochReport` per epoch.

A two-phase strategy (`TWO_PHASES`) trains its pre-training phase first (`pretext_epochs`, logged as the pretext
loss) and then the task (`epochs`, the task loss); the epochs of a run count across both, so `--resume` continues
in either. What differs from the reference code is said where it happens.
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from cfkit.dataset.format import open_dataset
from cfkit.errors import InputError
from cfkit.learn.augment import BatchAugmenter
from cfkit.learn.config import TRAINING_MODES, TrainConfig, step_rate
from cfkit.learn.figures import figure_frames, position_figure
from cfkit.learn.losses import losses, position_prior, target_maps
from cfkit.learn.networks import build_network, pixels_to_point
from cfkit.learn.run import EpochReport
from cfkit.learn.run_setup import RunSetup
from cfkit.learn.training_data import TrainingData, gather, joined_rows

ENCODER_LR_RATIO = 1e-2  # AE-P's task phase: the encoder's learning rate over the head's (the reference code's)
FEATURE_BATCH = 64  # frames per pass of CLIP's frozen encoder


@dataclass
class Phase:
    """A stretch of a run's epochs with one data set, one optimizer and one loss.

    Attributes:
        name: `pretext` (its loss logged as the pretext loss) or `task`.
        epochs: how many epochs it lasts.
        data: its frames.
        optimizer: its Adam; each group's `base_lr` is where the schedule starts.
        loss: the loss of a batch `(images [B, 1, H, W], u, v, rows)` (augmented; `rows` index `data`).
        augment: whether batches are augmented (CLIP's cached features are not).
        onednn: whether the CPU's convolutions may run on oneDNN; without (`without_onednn`), the phase runs in
            fp32 whatever the run's precision (PyTorch's own bf16 kernels are slower than its fp32 ones).
    """

    name: str
    epochs: int
    data: TrainingData
    optimizer: torch.optim.Optimizer
    loss: Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
    augment: bool = True
    onednn: bool = True


@contextmanager
def without_onednn() -> Iterator[None]:
    """PyTorch's own CPU convolutions instead of oneDNN's, forward and backward: MS-SSIM's one-channel 1-D
    Gaussian filters run 5x faster so, and AE-P's autoencoder step 2x (fp32, 96x96, one thread: 584 against 1309 ms
    a batch of 64; in bf16 1686 without oneDNN, 1262 with it)."""
    flags = torch.backends.mkldnn.flags(enabled=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the flags' note on TF32 for Intel GPUs
        flags.__enter__()
    try:
        yield
    finally:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            flags.__exit__(None, None, None)


class PhasedOptimizer:
    """The phases' optimizers as one for the checkpoint: `state_dict` holds each phase's."""

    def __init__(self, phases: list[Phase]):
        self.phases = phases

    def state_dict(self) -> dict:
        return {phase.name: phase.optimizer.state_dict() for phase in self.phases}

    def load_state_dict(self, state: dict) -> None:
        for phase in self.phases:
            phase.optimizer.load_state_dict(state[phase.name])


def ms_ssim_loss(reconstruction: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """1 - MS-SSIM (`pytorch_msssim`, five scales) with the widest Gaussian window (up to the usual 11 px) that
    the image's side allows: MS-SSIM halves the image four times and needs the window to fit at the last scale."""
    from pytorch_msssim import ms_ssim

    side = min(images.shape[-2:])
    window = next((w for w in range(11, 2, -2) if side > (w - 1) * 2**4), 0)
    if not window:
        raise InputError("dataset", f"AE-P's MS-SSIM needs frames of at least 33 px a side, got {side}")
    with torch.autocast(images.device.type, enabled=False):  # SSIM's ratios of small differences need fp32
        return 1.0 - ms_ssim(reconstruction.float(), images.float(), data_range=1.0, win_size=window)


def focal_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """EDNN's focal loss on the position map (Li et al. 2022, as the reference code's `EDNN.loss`): each cell's
    binary cross-entropy weighted by its squared error, summed over the map, averaged over the batch."""
    position = logits[:, 0].float()
    weight = (targets - torch.sigmoid(position)) ** 2
    return (weight * F.binary_cross_entropy_with_logits(position, targets, reduction="none")).sum(dim=(1, 2)).mean()


class AlternativeLoop:
    """A run of an alternative: its network, phases and generators, and one epoch of training with them."""

    def __init__(self, config: TrainConfig, setup: RunSetup, data: TrainingData):
        self.config, self.device = config, setup.device
        self.image_size = setup.image_size
        height, width = setup.image_size
        self.mode = TRAINING_MODES[config.mode]
        model = build_network(config.to_dict(), setup.image_size)
        if self.mode.prior_init and hasattr(model, "init_position_prior"):  # Frontnet has no map
            model.init_position_prior(position_prior(height, width))
        self.model = model.to(setup.device)
        self.augmenter = BatchAugmenter(height, width, config.augment, seed=config.seed, padding=self.mode.padding)
        self.batches = torch.Generator().manual_seed(config.seed + 7)
        self.generators = {"augment": self.augmenter.generator, "batches": self.batches}
        self.use_bf16 = setup.precision == "bf16"
        self.labelled_share = 1.0  # every task frame of an alternative is position-labelled
        self.figure_frames = figure_frames(data)
        self.phases = self._phases(setup, data)
        self.optimizer = PhasedOptimizer(self.phases)

    def _adam(self, groups: list[dict]) -> torch.optim.Optimizer:
        for group in groups:
            group["base_lr"] = group["lr"]
        return torch.optim.Adam(groups)

    def _task_loss(self, logits: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        height, width = self.image_size
        targets = target_maps(u, v, height, width, profile=self.mode.target).to(self.device)
        labelled = torch.ones(len(u), dtype=torch.bool, device=self.device)
        return losses(logits, targets, labelled, torch.full_like(labelled, -1, dtype=torch.long), 0.0,
                      pretext_loss=self.mode.pretext_loss).total

    def _phases(self, setup: RunSetup, data: TrainingData) -> list[Phase]:
        config, model, lr = self.config, self.model, self.config.lr
        pretext_epochs = config.pretext_epochs or config.epochs
        height, width = self.image_size
        if config.strategy == "aep":
            joined = gather(setup.dataset, joined_rows(setup.dataset, data.labeled_rows), np.array([], int))
            autoencoder = [*model.encoder.parameters(), *model.unflatten.parameters(), *model.decoder.parameters()]
            return [
                Phase("pretext", pretext_epochs, joined, self._adam([{"params": autoencoder, "lr": lr}]),
                      lambda images, u, v, rows: ms_ssim_loss(model.reconstruct(images), images), onednn=False),
                Phase("task", config.epochs, data, self._adam([
                    {"params": model.encoder.parameters(), "lr": lr * ENCODER_LR_RATIO},
                    {"params": model.position_head.parameters(), "lr": lr}]),
                    lambda images, u, v, rows: self._task_loss(model(images), u, v)),
            ]
        if config.strategy == "ednn":
            synthetic = _synthetic_data(config.synthetic, self.image_size)
            return [
                Phase("pretext", pretext_epochs, synthetic, self._adam([{"params": model.parameters(), "lr": lr}]),
                      lambda images, u, v, rows: focal_loss(model(images), target_maps(
                          u, v, height, width, profile=self.mode.target).to(self.device))),
                Phase("task", config.epochs, data, self._adam([{"params": model.parameters(), "lr": lr}]),
                      lambda images, u, v, rows: self._task_loss(model(images), u, v)),
            ]
        if config.strategy == "frontnet":
            return [Phase("task", config.epochs, data, self._adam([{"params": model.parameters(), "lr": lr}]),
                          lambda images, u, v, rows: self._point_loss(model(images), u, v))]
        # clip: the encoder is frozen, so its features are computed once, of the frames as they are. (The reference
        # code augments every batch before the encoder; at 200 epochs that is 200 encoder passes over T_l.)
        features = torch.cat([model.features(data.images[i:i + FEATURE_BATCH].float().div(255.0)[:, None]
                                             .to(self.device)) for i in range(0, len(data.images), FEATURE_BATCH)])
        return [Phase("task", config.epochs, data, self._adam([{"params": model.head.parameters(), "lr": lr}]),
                      lambda images, u, v, rows: self._task_loss(model.from_features(features[rows]), u, v),
                      augment=False)]

    def _point_loss(self, point: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Frontnet's L1 loss on `(u, v)` (fractions of the frame) over the frames with the drone in the frame."""
        height, width = self.image_size
        inside = torch.isfinite(u) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
        if not bool(inside.any()):
            return point.sum() * 0.0
        target = pixels_to_point(u[inside], v[inside], height, width).to(self.device)
        return F.l1_loss(point[inside.to(self.device)].float(), target)

    def phase_of(self, epoch: int) -> tuple[Phase, int]:
        """The phase epoch `epoch` (from 0) belongs to and the epoch within it."""
        for phase in self.phases:
            if epoch < phase.epochs:
                return phase, epoch
            epoch -= phase.epochs
        raise ValueError(f"epoch {epoch} is past the run's end")

    def position_maps(self) -> np.ndarray:
        """The epoch's figure (`cfkit.learn.figures.position_figure`)."""
        return position_figure(self.model, self.figure_frames, self.device)

    def epoch(self, epoch: int, on_batch: Callable[[int, int, dict], None] | None) -> EpochReport:
        """Train epoch `epoch` (from 0, across the phases) and report its figures."""
        phase, within = self.phase_of(epoch)
        for group in phase.optimizer.param_groups:
            group["lr"] = step_rate(group["base_lr"], within, phase.epochs)
        lr = phase.optimizer.param_groups[-1]["lr"]
        n = phase.data.samples_per_epoch
        self.model.train()
        started = time.perf_counter()
        order = phase.data.epoch_order(self.batches)
        with contextlib.nullcontext() if phase.onednn else without_onednn():
            total = self._batches(phase, epoch, order, on_batch, started)
        seconds = time.perf_counter() - started
        mean = total / n
        return EpochReport(epoch + 1, mean, mean if phase.name == "task" else 0.0,
                           mean if phase.name == "pretext" else 0.0, lr, n, n / seconds, seconds)

    def _batches(self, phase: Phase, epoch: int, order: torch.Tensor,
                 on_batch: Callable[[int, int, dict], None] | None, started: float) -> float:
        """Train one epoch's batches of `phase` in `order`; returns the summed loss (times each batch's size)."""
        data, batch = phase.data, self.config.batch
        n = data.samples_per_epoch
        per_epoch = math.ceil(n / batch)
        total = 0.0
        for b in range(per_epoch):
            index = order[b * batch:(b + 1) * batch]
            if len(index) < 2:  # batch norm cannot train on one sample
                continue
            images, u, v = data.images[index].float().div_(255.0)[:, None], data.u[index], data.v[index]
            if phase.augment:
                images, u, v = self.augmenter(images, u, v)
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.use_bf16 and phase.onednn):
                loss = phase.loss(images.to(self.device), u, v, index)
            phase.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            phase.optimizer.step()
            total += float(loss.detach()) * len(index)
            if on_batch is not None:
                figure = float(loss.detach())
                on_batch(b + 1, per_epoch, {"epoch": epoch + 1, "loss_task": figure if phase.name == "task" else 0.0,
                                            "loss_pretext": figure if phase.name == "pretext" else 0.0,
                                            "samples_per_s": min(n, (b + 1) * batch)
                                            / max(time.perf_counter() - started, 1e-9)})
        return total


def _synthetic_data(path: str, image_size: tuple[int, int]) -> TrainingData:
    """EDNN's `T_s`: every position-labelled frame of the synthetic dataset at `path`.

    Raises:
        InputError: not a dataset, of another image size, or without labelled frames.
    """
    synthetic = open_dataset(path)
    if synthetic.image_size != tuple(image_size):
        raise InputError(synthetic.path, f"the synthetic set's frames are {synthetic.image_size[1]}x"
                                         f"{synthetic.image_size[0]} but the dataset's {image_size[1]}x{image_size[0]}:"
                                         " build it with `cfkit sim synthetic --size` the dataset's side")
    rows = synthetic.indices("T_l")
    if len(rows) == 0:
        raise InputError(synthetic.path, "the synthetic set has no T_l (position-labelled) frames")
    return gather(synthetic, rows, rows)
