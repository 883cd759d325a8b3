"""Starting or resuming a training run's directory: the checks before a run begins (the dataset's image size,
a new directory, or on `--resume` the same run), the `config.json` it records, and the training state a
checkpoint saves and restores. The file names and formats are `cfkit.learn.run`'s.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields
from pathlib import Path

import torch

from cfkit import __version__
from cfkit.dataset.format import DatasetDir, open_dataset
from cfkit.errors import ConfigError, InputError, OutputExists
from cfkit.learn.config import STRATEGY_MEANING, TrainConfig
from cfkit.learn.model import check_input_size
from cfkit.learn.run import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    STRATEGIES_VERSION,
    is_run,
    load_checkpoint,
    read_config,
    save_checkpoint,
    truncate_metrics,
    write_config,
)
from cfkit.learn.runtime import resolve_device, resolve_precision

log = logging.getLogger(__name__)
# How a run executes may change on --resume, and where its directory is; what it computes may not.
RESUMABLE_CHANGES = ("device", "compile", "out", "nproc")


@dataclass(frozen=True)
class RunSetup:
    """A run directory ready to train into.

    Attributes:
        out: the run directory.
        dataset: the dataset it trains on.
        image_size: `(height, width)` of its frames.
        device: where it trains.
        precision: `bf16` or `fp32`, resolved (on `--resume`: the run's own).
    """

    out: Path
    dataset: DatasetDir
    image_size: tuple[int, int]
    device: torch.device
    precision: str


def begin_run(config: TrainConfig, resume: bool = False) -> RunSetup:
    """Check a run can begin (or, `resume`, continue) and write its `config.json` if it begins.

    Raises:
        OutputExists: the run directory exists and `resume` is not set.
        InputError / ConfigError: bad dataset or options, nothing to resume, or `--resume` with other options.
    """
    out = Path(config.out)
    dataset = open_dataset(config.dataset)
    height, width = dataset.image_size
    try:
        check_input_size(height, width)
    except ValueError as exc:
        raise InputError(dataset.path, str(exc)) from exc
    device = resolve_device(config.device)
    precision = config.precision
    if resume:
        precision = _resumed_precision(out, config)
    elif out.exists():
        raise OutputExists(out, "use another --out, or --resume to continue it")
    else:
        out.mkdir(parents=True)
    precision = resolve_precision(precision, device)
    if not resume:
        write_config(out, run_config(config, dataset, device, precision))
    return RunSetup(out, dataset, (height, width), device, precision)


def join_run(config: TrainConfig) -> RunSetup:
    """The run directory another process began (`begin_run`), as a data-parallel rank sees it; writes nothing."""
    out = Path(config.out)
    dataset = open_dataset(config.dataset)
    saved = read_config(out, require=("precision",))
    return RunSetup(out, dataset, dataset.image_size, resolve_device(config.device), saved["precision"])


def _resumed_precision(out: Path, config: TrainConfig) -> str:
    """The precision of the run `config` resumes, after checking it is that run."""
    if not is_run(out):
        raise InputError(out, "nothing to resume: not a run directory")
    saved_run = read_config(out, require=("train",))
    try:
        saved = TrainConfig.from_run_config(saved_run)
    except (ConfigError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(out / CONFIG_FILE, f"unreadable run config ({exc.__class__.__name__}: {exc})") from exc
    changed = [f.name for f in fields(config) if f.name not in RESUMABLE_CHANGES
               and getattr(saved, f.name) != getattr(config, f.name)]
    if changed:
        there_here = ", ".join(f"{name} {getattr(saved, name)!r} there, {getattr(config, name)!r} here"
                               for name in changed)
        raise ConfigError(f"--resume with other options than {out}/{CONFIG_FILE} ({there_here}); "
                          "give the run's own options")
    # Continue in the precision the run began in, even where `auto` would choose another on this machine.
    return saved_run.get("precision", saved.precision)


def run_config(config: TrainConfig, dataset: DatasetDir, device: torch.device, precision: str) -> dict:
    """What `config.json` records: the training config and what the run ran on."""
    height, width = dataset.image_size
    return {
        "train": config.to_dict(), "variant": config.variant, "image_size": [height, width],
        "strategy": config.strategy, "strategy_meaning": STRATEGY_MEANING[config.strategy],
        "strategies_version": STRATEGIES_VERSION, "dataset": str(dataset.path),
        "dataset_manifest_sha256": dataset.sha256,
        "dataset_name": dataset.manifest.get("name"), "cfkit_version": __version__, "torch_version": torch.__version__,
        "device": str(device), "precision": precision,
    }


def save_training_state(out: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, epoch: int,
                        generators: dict[str, torch.Generator]) -> None:
    """Checkpoint a finished epoch: model, optimizer, the epoch and the random generators' states."""
    save_checkpoint(out, {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "epoch": epoch,
                          "generators": {k: g.get_state() for k, g in generators.items()}})


def restore_training_state(out: Path, device: torch.device, model: torch.nn.Module,
                           optimizer: torch.optim.Optimizer, generators: dict[str, torch.Generator],
                           epochs: int, main: bool = True) -> int:
    """Load the run's checkpoint into `model`, `optimizer` and `generators`; returns the epoch to continue at
    (0 without a checkpoint). `metrics.jsonl` keeps the epochs the checkpoint covers (the `main` process, the one
    that writes the run directory, cuts it)."""
    state = load_checkpoint(out, device)
    if state is None:
        return 0
    try:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        for name, g in generators.items():
            if name.startswith("augment-") and name not in state["generators"]:
                continue  # a data-parallel rank new to the run (resumed with more --nproc): its seeded start
            g.set_state(state["generators"][name])
        start_epoch = int(state["epoch"]) + 1
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise InputError(out / CHECKPOINT_FILE, f"corrupt checkpoint ({exc.__class__.__name__}: {exc!s:.80}); "
                                                "cannot resume from it") from exc
    if main:
        truncate_metrics(out, start_epoch)
        log.info("resuming %s at epoch %d of %d", out, start_epoch + 1, epochs)
    return start_epoch
