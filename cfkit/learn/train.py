"""`cfkit train`: the paper's training (section IV-D) of one run, epoch by epoch.

`train` begins or resumes the run directory (`cfkit.learn.run_setup`), gathers the strategy's frames
(`cfkit.learn.training_data`), and runs the epochs: per batch, augment (`BatchAugmenter`), build the target
maps, the forward pass (under bf16 autocast, channels-last or compiled as `cfkit.learn.runtime` chooses), the
paper's loss and an Adam step; per epoch, a line of `metrics.jsonl`, a checkpoint, and the losses with a figure of
the position maps to the tracking sinks (`cfkit.learn.tracking`: `RUN/tb/`, MLflow where asked). At the first
learning-rate drop it warns if the run is still on the early loss plateau (`stalled`). What a run is:
`cfkit.learn.config`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch.profiler import record_function

from cfkit.dataset.format import open_dataset
from cfkit.errors import CfkitError, Interrupted
from cfkit.files import exclusive_lock
from cfkit.learn.alternatives import AlternativeLoop
from cfkit.learn.augment import BatchAugmenter
from cfkit.learn.config import (
    ALTERNATIVES,
    TRAINING_MODES,
    TrainConfig,
    TrainingMode,
    first_drop_epoch,
    learning_rate,
)
from cfkit.learn.distributed import Rank, announce, join_group, launched_rank, leave_group, resolve_nproc, run_ranks
from cfkit.learn.figures import figure_frames, position_figure
from cfkit.learn.losses import losses, position_prior, target_maps
from cfkit.learn.model import LedPretextFCN, macs_per_frame, parameter_count
from cfkit.learn.networks import build_network
from cfkit.learn.run import (
    CONFIG_FILE,
    DUMMY_FILE,
    WEIGHTS_FILE,
    EpochReport,
    append_metrics,
    read_config,
    read_metrics,
    save_weights,
    write_dummy,
    write_labeled,
)
from cfkit.learn.run_setup import RunSetup, begin_run, join_run, restore_training_state, save_training_state
from cfkit.learn.runtime import (
    CompiledForward,
    channels_last,
    keep_large_allocations,
    resolve_device,
    resolve_precision,
    torch_threads,
)
from cfkit.learn.tracking import RunTracker, TrackingConfig
from cfkit.learn.training_data import TrainingData, training_data

log = logging.getLogger(__name__)
# A run whose task loss at the first learning-rate drop is still above this share of epoch 1's has stalled
# (such runs ended far below the others; the README gives the figures).
STALL_FRACTION = 0.95
ALONE = Rank()  # training in one process
RANKED = ("ledp", "bas", "bas-tl", "bas-tl-steps", "ub")  # the strategies `--nproc` trains data-parallel
AUGMENT_SEED_STEP = 7919  # rank r augments with the seed + r times this


def describe(config: TrainConfig) -> dict:
    """What `--dry-run` prints: the model's size and cost and the training set sizes."""
    dataset = open_dataset(config.dataset)
    height, width = dataset.image_size
    data = training_data(dataset, config)
    labeled = data.labeled_rows
    model = build_network(config.to_dict(), (height, width))
    fcn = isinstance(model, LedPretextFCN)
    return {
        "variant": config.variant if fcn else config.strategy,
        "parameters": parameter_count(model),
        "macs_per_frame": macs_per_frame(config.variant, height, width) if fcn else None,
        "image_size": [height, width],
        "output_size": [height // 8, width // 8],
        "training_frames": len(data.rows),
        "labelled_frames": len(labeled) if config.strategy != "ub" else len(data.rows),
        "batches_per_epoch": math.ceil(data.samples_per_epoch / config.batch),
        "mode": config.mode,
        "epochs": config.total_epochs,
        "lambda": config.lam,
        "learning_rates": sorted({learning_rate(config, e) for e in range(config.epochs)}, reverse=True),
        "device": str(device := resolve_device(config.device)),
        "precision": resolve_precision(config.precision, device),
    }


def train(
    config: TrainConfig,
    resume: bool = False,
    on_batch: Callable[[int, int, dict], None] | None = None,
    on_epoch: Callable[[EpochReport], None] | None = None,
    tracking: TrackingConfig | None = None,
) -> Path:
    """Train one run and write its run directory.

    Args:
        config: the run.
        resume: continue an interrupted run in `config.out` from its checkpoint.
        on_batch: called as `(batch, batches per epoch, figures)` after every batch.
        on_epoch: called with each epoch's report.
        tracking: where to log the run besides `RUN/tb/` (None: TensorBoard alone).

    Returns:
        The run directory.

    Raises:
        OutputExists: the run directory exists and `resume` is not set.
        OutputError: another process is training into it.
        InputError / ConfigError: bad dataset or options, a corrupt checkpoint or run config on `resume`.
        Interrupted: Ctrl-C; the last finished epoch is saved and `resume` continues from it.
        MlflowMissing / TrackingError: `tracking` names an MLflow store and mlflow is missing or the store fails.
    """
    launched = launched_rank() if config.strategy in RANKED else None
    if launched is not None:
        return _train_launched(config, resume, on_batch, on_epoch, tracking, launched)
    with exclusive_lock(Path(config.out)):  # a second `train --out` of this run fails at once
        setup = begin_run(config, resume)
        world = resolve_nproc(config.nproc, config.device) if config.strategy in RANKED else 1
        if world == 1:
            return _train(config, setup, resume, on_batch, on_epoch, tracking)
        return run_ranks(world, partial(_train_rank, config, resume, on_batch, on_epoch, tracking, setup),
                         partial(_train_rank, config, resume, None, None, None, None))


def _train_launched(config: TrainConfig, resume: bool, on_batch: Callable[[int, int, dict], None] | None,
                    on_epoch: Callable[[EpochReport], None] | None, tracking: TrackingConfig | None,
                    rank: Rank) -> Path:
    """One process of a run that torchrun started on every rank: rank 0 begins the run under its lock, then the
    others join it."""
    join_group(rank, None, resolve_device(config.device))
    completed = False
    try:
        if not rank.main:
            announce(rank, None)
            out = _train(config, join_run(config), resume, None, None, None, rank)
        else:
            with exclusive_lock(Path(config.out)):
                try:
                    setup = begin_run(config, resume)
                except CfkitError as exc:
                    announce(rank, str(exc))
                    raise
                announce(rank, None)
                out = _train(config, setup, resume, on_batch, on_epoch, tracking, rank)
        completed = True
        return out
    finally:
        leave_group(completed)


def _train_rank(config: TrainConfig, resume: bool, on_batch: Callable[[int, int, dict], None] | None,
                on_epoch: Callable[[EpochReport], None] | None, tracking: TrackingConfig | None,
                setup: RunSetup | None, rank: Rank, port: int) -> Path:
    """One rank of a data-parallel run (`cfkit.learn.distributed`): rank 0 with the run it began, the others
    joining it."""
    setup = setup or join_run(config)
    with torch_threads():  # rank 0 is the caller's process: join_group's share of the cores ends with the run
        join_group(rank, port, setup.device)
        return _train(config, setup, resume, on_batch, on_epoch, tracking, rank)


def _train(config: TrainConfig, setup: RunSetup, resume: bool, on_batch: Callable[[int, int, dict], None] | None,
           on_epoch: Callable[[EpochReport], None] | None, tracking: TrackingConfig | None,
           rank: Rank = ALONE) -> Path:
    """`train` under the run directory's lock, in one process or as one `rank` of several."""
    out, dataset = setup.out, setup.dataset
    torch.manual_seed(config.seed)
    data = training_data(dataset, config)
    if rank.main:
        write_labeled(out, data.labeled_rows)
    if config.strategy == "dummy":
        write_dummy(out, float(np.nanmean(dataset.labels["u"][data.labeled_rows])),
                    float(np.nanmean(dataset.labels["v"][data.labeled_rows])))
        with RunTracker(out, tracking) as tracker:
            tracker.start(read_config(out))
            tracker.artifacts(out, (CONFIG_FILE, DUMMY_FILE))
        return out
    keep_large_allocations()
    alternative = config.strategy in ALTERNATIVES
    loop = AlternativeLoop(config, setup, data) if alternative else _EpochLoop(config, setup, data, rank)
    start_epoch = restore_training_state(out, setup.device, loop.model, loop.optimizer, loop.generators,
                                         config.total_epochs, main=rank.main) if resume else 0
    first_drop = None if alternative else first_drop_epoch(config)  # the plateau warning is the FCN's
    epoch = start_epoch
    tracker = RunTracker(out, tracking, resume_at=start_epoch if resume else None) if rank.main else None
    with tracker or contextlib.nullcontext():
        if tracker:
            tracker.start(read_config(out))
        try:
            for epoch in range(start_epoch, config.total_epochs):
                report = loop.epoch(epoch, on_batch)
                generators = _every_ranks_generators(loop, rank)
                if not rank.main:
                    continue
                append_metrics(out, asdict(report))
                save_training_state(out, loop.model, loop.optimizer, epoch, generators)
                tracker.epoch(report.epoch, _tracked(report), {"train/position_maps": loop.position_maps()})
                if epoch + 1 == first_drop:
                    _warn_if_stalled(out, config, loop.labelled_share * config.batch)
                if on_epoch is not None:
                    on_epoch(report)
        except KeyboardInterrupt as exc:
            raise Interrupted(f"stopped during epoch {epoch + 1}; epochs 1-{epoch} are saved in {out}: continue "
                              "with the same command and --resume") from exc
        if tracker:
            save_weights(out, loop.model.state_dict())
            tracker.artifacts(out, (CONFIG_FILE, WEIGHTS_FILE))
    return out


def _every_ranks_generators(loop, rank: Rank) -> dict[str, torch.Generator]:
    """The generators the checkpoint saves: this process's, and with several ranks every rank's augmentation
    generator (`augment-<rank>`), gathered to each."""
    if rank.world == 1:
        return loop.generators
    generators = {"batches": loop.batches}
    for r, state in enumerate(rank.gather(loop.augmenter.generator.get_state())):
        generators[augment_key(Rank(r, rank.world))] = torch.Generator().set_state(state)
    return generators


def augment_key(rank: Rank) -> str:
    """A rank's augmentation generator in the checkpoint: `augment` (rank 0 and training alone), `augment-<r>`."""
    return "augment" if rank.main else f"augment-{rank.rank}"


def _tracked(report: EpochReport) -> dict[str, float]:
    """An epoch's numbers as the tracking sinks name them (`train/loss_task`, ...)."""
    return {f"train/{key}": value for key, value in asdict(report).items() if key not in ("epoch", "samples")}


class _EpochLoop:
    """A run's model, optimizer and batch machinery, and one epoch of training with them."""

    def __init__(self, config: TrainConfig, setup: RunSetup, data: TrainingData, rank: Rank = ALONE):
        self.config, self.data, self.rank = config, data, rank
        self.mode: TrainingMode = TRAINING_MODES[config.mode]
        self.image_size, self.device = setup.image_size, setup.device
        height, width = setup.image_size
        model = LedPretextFCN(config.variant)
        if self.mode.prior_init:
            model.init_position_prior(position_prior(height, width))
        self.memory_format = (torch.channels_last if channels_last(setup.precision, setup.device)
                              else torch.contiguous_format)
        self.model = model.to(setup.device, memory_format=self.memory_format)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.forward = CompiledForward(self.model, config.batch) if config.compile else self.model
        if rank.world > 1:  # gradients averaged over the ranks in backward
            from torch.nn.parallel import DistributedDataParallel

            self.forward = DistributedDataParallel(self.model)
        # Rank 0's augmentation is a process's training alone; each other rank draws its own.
        self.augmenter = BatchAugmenter(height, width, config.augment, seed=config.seed + AUGMENT_SEED_STEP * rank.rank,
                                        padding=self.mode.padding)
        self.batches = torch.Generator().manual_seed(config.seed + 7)  # the same batch order on every rank
        self.generators = {augment_key(rank): self.augmenter.generator, "batches": self.batches}
        self.use_bf16 = setup.precision == "bf16"
        # The paper normalises each loss term by the size of its set; per batch, by the count a batch holds on
        # average.
        self.labelled_share = float(data.labelled.float().mean())
        self.led_known_share = float((data.led >= 0).float().mean())
        self.figure_frames = figure_frames(data)

    def position_maps(self) -> np.ndarray:
        """The epoch's figure (`cfkit.learn.figures.position_figure`)."""
        return position_figure(self.model, self.figure_frames, self.device, self.memory_format)

    def epoch(self, epoch: int, on_batch: Callable[[int, int, dict], None] | None) -> EpochReport:
        """Train epoch `epoch` (from 0) and report its figures."""
        config, data, device, mode = self.config, self.data, self.device, self.mode
        height, width = self.image_size
        n = data.samples_per_epoch
        per_epoch = math.ceil(n / config.batch)
        lr = learning_rate(config, epoch)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.model.train()
        started = time.perf_counter()
        order = data.epoch_order(self.batches)
        sums = {"loss": 0.0, "task": 0.0, "pretext": 0.0}
        for b in range(per_epoch):
            index = self.rank.share(order[b * config.batch:(b + 1) * config.batch])
            # The phases are named for torch.profiler (benchmarks/profile_step.py); free when it is off.
            with record_function("cfkit.load"):
                images = data.images[index].float().div_(255.0)[:, None]
            with record_function("cfkit.augment"):
                images, u, v = self.augmenter(images, data.u[index], data.v[index])
            with record_function("cfkit.targets"):
                targets = target_maps(u, v, height, width, profile=mode.target)
            with record_function("cfkit.forward"):
                images = images.to(device, non_blocking=True).contiguous(memory_format=self.memory_format)
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=self.use_bf16):
                    logits = self.forward(images)
            with record_function("cfkit.loss"):
                terms = losses(logits, targets.to(device), data.labelled[index].to(device),
                               data.led[index].to(device), config.lam, task_count=len(index) * self.labelled_share,
                               pretext_count=len(index) * self.led_known_share, pretext_loss=mode.pretext_loss)
            with record_function("cfkit.backward"):
                self.optimizer.zero_grad(set_to_none=True)
                terms.total.backward()
            with record_function("cfkit.optimizer"):
                self.optimizer.step()
            weight = len(index)
            sums["loss"] += float(terms.total.detach()) * weight
            sums["task"] += terms.task * weight
            sums["pretext"] += terms.pretext * weight
            if on_batch is not None:
                elapsed = time.perf_counter() - started
                on_batch(b + 1, per_epoch, {"epoch": epoch + 1, "loss_task": terms.task,
                                            "loss_pretext": terms.pretext,
                                            "samples_per_s": min(n, (b + 1) * config.batch) / max(elapsed, 1e-9)})
        total, task, pretext = self.rank.sum([sums["loss"], sums["task"], sums["pretext"]])  # over every rank's share
        seconds = time.perf_counter() - started
        return EpochReport(epoch + 1, total / n, task / n, pretext / n, lr, n, n / seconds, seconds)


def stalled(metrics: list[dict], config: TrainConfig) -> bool | None:
    """Whether a run had not begun to localise by its first learning-rate drop (None: not there yet).

    `metrics` are the run's `metrics.jsonl` lines; stalled means the task loss at the drop is still within
    5 % of epoch 1's. A run that drops after its first epoch has nothing to compare epoch 1 with (None).
    """
    drop = first_drop_epoch(config)
    if drop is None or drop < 2 or len(metrics) < drop:
        return None
    return metrics[drop - 1]["loss_task"] > STALL_FRACTION * metrics[0]["loss_task"]


def run_stalled(run: Path) -> bool | None:
    """`stalled` for a run directory, from its `metrics.jsonl` and `config.json` (None: no metrics or too short)."""
    lines = read_metrics(run)
    if not lines:
        return None
    return stalled(lines, TrainConfig.from_run_config(read_config(run)))


def _warn_if_stalled(run: Path, config: TrainConfig, labelled_per_batch: float) -> None:
    lines = read_metrics(run)
    if stalled(lines, config):
        first, now = lines[0]["loss_task"], lines[-1]["loss_task"]
        log.warning("epoch %d: the task loss (%.2e) is still within %.0f %% of epoch 1's (%.2e): this run has not "
                    "begun to localise the drone yet. With few position labels per batch (%.1f of %d here) some seeds "
                    "stay on this plateau until the learning rate drops; on sim-mini's earlier data such runs ended "
                    "about 20 points of P30 below the others. More --epochs (at 96x96 none of 10 such runs stalled at "
                    "60; at 160x160 60 were not enough) or another --seed may do better.", lines[-1]["epoch"], now,
                    100 * (1 - STALL_FRACTION), first, labelled_per_batch, config.batch)
