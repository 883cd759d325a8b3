"""`cfkit train`: the paper's training (section IV-D) for the strategies of its main table.

Strategies (`STRATEGIES`), as the paper and its reference code train them:
- `ledp`: LED-P, `L = (1 - lambda) L_task + lambda L_pretext`; mini-batches from `T_l` (or its subsample) joined
  with `T_u`; `L_task` on the `T_l` samples of each batch, `L_pretext` on every sample with a known LED state.
- `bas`: the paper's baseline: LED-P's loader, batches and steps with lambda = 0 (the reference code's
  `--weight-pos 1.0`), so for one seed BAS and LED-P see the same batches and differ only in the pretext.
- `bas-tl`: `L_task` on `T_l` (or its subsample) alone, one pass over it an epoch (cfkit's `bas` before
  2026-12-24: with 300 labels, 5 batches an epoch against LED-P's 35).
- `bas-tl-steps`: `bas-tl` with as many batches an epoch as LED-P (passes over `T_l` repeated).
- `ub`: the upper bound, `L_task` on the joined loader (`T_l` and `T_u`) with every frame's position label.
- `dummy`: no network, always the mean `T_l` position.

`--labeled N` / `--labeled-fraction F` subsample `T_l` with `--subset-seed` (default: the run's `--seed`); the
frames of `T_l` left out are not used at all, as in the paper's "30% T_l u T_u". The reference code fixes one
labelled subset for every replica and varies only the training seed: give one `--subset-seed` for that.

Training modes (`TRAINING_MODES`): `cfkit` (BCE pretext loss, a 4 px target disk, the position head started at
the target maps' mean, augmentation borders replicated) and `reference` (the reference code's cross-entropy on
`[1 - p, p]`, its tanh target with 15 px tails, PyTorch's default initialisation, zero-filled borders).

Adam, learning rate 1e-2 divided by 5 at 25, 50 and 75 % of the epochs (the paper's 200 epochs: 1e-2 to 8e-5).
An epoch is one pass over the strategy's training frames. Precision `auto` (`resolve_precision`) picks bf16
only where the hardware computes it natively; channels-last memory (`channels_last`) is used for fp32 on a CPU
running one thread; `compile` (`CompiledForward`) adds about a fifth. Measurements: `benchmarks/train_speed.py`.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from cfkit import __version__
from cfkit.dataset.format import DatasetDir, open_dataset
from cfkit.errors import ConfigError, InputError, Interrupted, OutputExists
from cfkit.files import replace_atomic, write_text_atomic
from cfkit.learn.augment import AugmentConfig, BatchAugmenter
from cfkit.learn.losses import losses, target_maps
from cfkit.learn.model import VARIANTS, LedPretextFCN, check_input_size, macs_per_frame, parameter_count
from cfkit.learn.run import (
    CONFIG_FILE,
    METRICS_FILE,
    STRATEGIES_VERSION,
    WEIGHTS_FILE,
    read_metrics,
    upgrade_run_config,
)

log = logging.getLogger(__name__)
# On sim-mini's earlier data (the target 0.3-1.1 m away; 63 runs of 20-200 epochs), runs whose task loss at the
# first learning-rate drop was still within 5 % of epoch 1's ended at a median P30 of 42 % (LED-P's batches) and
# 32 % (BAS), the others at 62 % and 64 %.
STALL_FRACTION = 0.95

STRATEGIES = ("ledp", "bas", "bas-tl", "bas-tl-steps", "ub", "dummy")
# What each strategy trains on, in words (config.json's `strategy_meaning`).
STRATEGY_MEANING = {
    "ledp": "LED-P: T_l (subsample) joined with T_u, task loss on T_l, pretext loss on every known LED state",
    "bas": "BAS (the paper's): LED-P's batches and steps with lambda = 0",
    "bas-tl": "BAS on T_l (subsample) alone, one pass over it an epoch",
    "bas-tl-steps": "BAS on T_l (subsample) alone, as many batches an epoch as LED-P",
    "ub": "UB: T_l joined with T_u, every frame position-labelled",
    "dummy": "DUMMY: the mean T_l position, no network",
}
JOINED = ("ledp", "bas")  # strategies on LED-P's loader: T_l (subsample) and T_u, position labels on T_l only
PRECISIONS = ("auto", "bf16", "fp32")
DEFAULT_LAMBDA = 0.001  # the paper's best for 100 and 300 labels (0.0005 for 1000)
CHECKPOINT_FILE = "checkpoint.pt"
DUMMY_FILE = "dummy.json"
LABELED_FILE = "labeled_indices.npy"


@dataclass(frozen=True)
class TrainingMode:
    """The choices on which cfkit's training and the reference code's differ.

    Attributes:
        target: target map profile (a key of `cfkit.learn.losses.TARGET_PROFILES`).
        pretext_loss: a member of `cfkit.learn.losses.PRETEXT_LOSSES`.
        prior_init: start the position head at the target maps' mean instead of PyTorch's default (maps at 0.5).
        padding: augmentation border fill (a key of `cfkit.learn.augment.PADDINGS`).
    """

    target: str
    pretext_loss: str
    prior_init: bool
    padding: str


TRAINING_MODES = {
    "cfkit": TrainingMode(target="disk", pretext_loss="bce", prior_init=True, padding="replicate"),
    "reference": TrainingMode(target="reference", pretext_loss="ce-prob", prior_init=False, padding="zeros"),
}


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved as `config.json`).

    Attributes:
        dataset: dataset directory.
        out: run directory.
        strategy: a member of `STRATEGIES`.
        lam: pretext weight lambda (default 0.001 for `ledp`; always 0 for the others).
        labeled: use this many `T_l` frames (None: all).
        labeled_fraction: or this fraction of `T_l`.
        subset_seed: seeds the `T_l` subsample (None: `seed`); fixed across replicas, as the reference code does.
        mode: `cfkit` or `reference` (`TRAINING_MODES`).
        epochs: passes over the training frames.
        batch: mini-batch size.
        lr: initial learning rate.
        seed: seeds the subsample, initialisation, batches and augmentation.
        device: `cpu`, `cuda` or `auto`.
        precision: `auto` (bf16 where the device computes it natively, else fp32), `bf16` (autocast) or `fp32`.
        variant: model variant (`reference` or `paper`).
        augment: augmentation settings.
        compile: run the full batches' forward and backward through `torch.compile` (falls back to eager, with a
            warning, where that fails, e.g. without a C++ compiler); like `device`, it may change on `--resume`.
    """

    dataset: str
    out: str
    strategy: str = "ledp"
    lam: float | None = None
    labeled: int | None = None
    labeled_fraction: float | None = None
    subset_seed: int | None = None
    mode: str = "cfkit"
    epochs: int = 200
    batch: int = 64
    lr: float = 1e-2
    seed: int = 0
    device: str = "auto"
    precision: str = "auto"
    variant: str = "reference"
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    compile: bool = False

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ConfigError(f"unknown strategy {self.strategy!r}; choose from {', '.join(STRATEGIES)}")
        if self.mode not in TRAINING_MODES:
            raise ConfigError(f"unknown training mode {self.mode!r}; choose from {', '.join(TRAINING_MODES)}")
        if self.variant not in VARIANTS:
            raise ConfigError(f"unknown model variant {self.variant!r}; choose from {', '.join(VARIANTS)}")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"--precision must be auto, bf16 or fp32, got {self.precision!r}")
        if not isinstance(self.compile, bool):
            raise ConfigError(f"compile must be true or false, got {self.compile!r}")
        if self.device not in ("cpu", "cuda", "auto"):
            raise ConfigError(f"--device must be cpu, cuda or auto, got {self.device!r}")
        if self.labeled is not None and self.labeled_fraction is not None:
            raise ConfigError("give --labeled or --labeled-fraction, not both")
        if self.labeled_fraction is not None and not 0 < self.labeled_fraction <= 1:
            raise ConfigError(f"--labeled-fraction must be in (0, 1], got {self.labeled_fraction}")
        if self.labeled is not None and self.labeled < 1:
            raise ConfigError(f"--labeled must be at least 1, got {self.labeled}")
        if self.epochs < 1 or self.batch < 1 or self.lr <= 0:
            raise ConfigError("--epochs and --batch must be at least 1 and the learning rate positive")
        lam = self.lam if self.lam is not None else (DEFAULT_LAMBDA if self.strategy == "ledp" else 0.0)
        if self.strategy != "ledp" and lam != 0.0:
            raise ConfigError(f"--lambda applies to ledp only; {self.strategy} trains on the task loss alone")
        if not 0.0 <= lam < 1.0:
            raise ConfigError(f"--lambda must be in [0, 1), got {lam}")
        object.__setattr__(self, "lam", lam)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_run_config(cls, run_config: dict) -> TrainConfig:
        """The training config of a run directory's `config.json` (older runs' strategy names upgraded)."""
        return cls.from_dict(upgrade_run_config(run_config)["train"])

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        data = dict(data)
        data["augment"] = AugmentConfig(**{k: tuple(v) if isinstance(v, list) else v
                                           for k, v in data.get("augment", {}).items()})
        return cls(**{k: v for k, v in data.items() if k in cls.__dataclass_fields__})


def learning_rate(config: TrainConfig, epoch: int) -> float:
    """The paper's schedule: divide by 5 at 25, 50 and 75 % of the epochs (epoch counts from 0)."""
    quarter = min(3, math.floor(4 * epoch / config.epochs))
    return config.lr / 5**quarter


def first_drop_epoch(config: TrainConfig) -> int | None:
    """The number of epochs trained at the initial learning rate (None: it never drops)."""
    return next((e for e in range(1, config.epochs) if learning_rate(config, e) < config.lr), None)


def position_prior(height: int, width: int) -> float:
    """Mean cell value of a target map: one disk's mass spread over the output grid."""
    one = target_maps(torch.tensor([width / 2]), torch.tensor([height / 2]), height, width)
    return float(one.sum()) / one[0].numel()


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

    Without AMX or AVX512-BF16 (e.g. an AVX2-only CPU) bf16 autocast is emulated and measured 5-7x slower
    than fp32 on this network, so an explicit `bf16` there is kept but warned about.
    """
    if name == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if name == "bf16" and not native_bf16(device):
        log.warning("--precision bf16 on a %s without native bf16: emulated, several times slower than fp32 "
                    "(--precision auto picks fp32 here)", device.type.upper())
    return name


def channels_last(precision: str, device: torch.device) -> bool:
    """Whether training keeps activations channels-last: fp32 on a CPU running one thread, else not.

    Measured on an AVX2 CPU (Zen 3), 2 cores, batch 64: on one thread channels-last trains 1.45x faster at
    320x320 (54.9 against 37.9 samples/s) and 1.5x at 96x96; on two its batch norm stops scaling with the
    threads (the 8-channel layers' took 3x as long as on one), and the plain layout was faster (58.5 against
    48.7-54.0 at 320x320, 647 against 621 at 96x96).
    """
    return precision == "fp32" and device.type == "cpu" and torch.get_num_threads() == 1


def keep_large_allocations() -> None:
    """Stop glibc from returning each freed activation to the OS and faulting it in again on the next step.

    A 64x8x320x320 activation is 210 MB; with the default thresholds about half of a CPU training step is
    spent in page faults. Raising both thresholds (as MALLOC_MMAP_THRESHOLD_ / MALLOC_TRIM_THRESHOLD_ would)
    removes that. No effect where glibc is not the allocator.
    """
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 1 << 30)  # M_MMAP_THRESHOLD: up to 1 GiB from the heap, not mmap
        libc.mallopt(-1, 1 << 31)  # M_TRIM_THRESHOLD: keep up to 2 GiB of free heap


@dataclass
class TrainingData:
    """The frames one run trains on, in memory (uint8), with their labels."""

    images: torch.Tensor  # [N, H, W] uint8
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
    """Gather a strategy's training frames into memory."""
    labels = dataset.labels
    labeled_rows = select_labeled(dataset, config)
    joined = np.sort(np.concatenate([labeled_rows, dataset.indices("T_u")]))
    samples_per_epoch = None
    if config.strategy in JOINED:
        rows, labelled_rows = joined, labeled_rows
    elif config.strategy == "ub":  # every training frame with its position label
        rows = np.sort(np.concatenate([dataset.indices("T_l"), dataset.indices("T_u")]))
        labelled_rows = rows
    else:  # bas-tl, bas-tl-steps, dummy
        rows, labelled_rows = labeled_rows, labeled_rows
        if config.strategy == "bas-tl-steps":
            samples_per_epoch = len(joined)
    labelled = np.isin(rows, labelled_rows)
    visible = labels["visible"][rows]
    u = np.where(labelled & visible, labels["u"][rows], np.nan).astype(np.float32)
    v = np.where(labelled & visible, labels["v"][rows], np.nan).astype(np.float32)
    images = torch.from_numpy(np.ascontiguousarray(dataset.images[rows]))
    return TrainingData(images, torch.from_numpy(u), torch.from_numpy(v), torch.from_numpy(labelled),
                        torch.from_numpy(labels["led"][rows].astype(np.int64)), labeled_rows, rows,
                        samples_per_epoch or len(rows))


@dataclass
class EpochReport:
    """One epoch's figures (a line of `metrics.jsonl`)."""

    epoch: int
    loss: float
    loss_task: float
    loss_pretext: float
    lr: float
    samples: int
    samples_per_s: float
    seconds: float


def describe(config: TrainConfig) -> dict:
    """What `--dry-run` prints: the model's size and cost and the training set sizes."""
    dataset = open_dataset(config.dataset)
    height, width = dataset.image_size
    data = training_data(dataset, config)
    labeled = data.labeled_rows
    model = LedPretextFCN(config.variant)
    return {
        "variant": config.variant,
        "parameters": parameter_count(model),
        "macs_per_frame": macs_per_frame(config.variant, height, width),
        "image_size": [height, width],
        "output_size": [height // 8, width // 8],
        "training_frames": len(data.rows),
        "labelled_frames": len(labeled) if config.strategy != "ub" else len(data.rows),
        "batches_per_epoch": math.ceil(data.samples_per_epoch / config.batch),
        "mode": config.mode,
        "epochs": config.epochs,
        "lambda": config.lam,
        "learning_rates": sorted({learning_rate(config, e) for e in range(config.epochs)}, reverse=True),
        "device": str(device := resolve_device(config.device)),
        "precision": resolve_precision(config.precision, device),
    }


def _save_checkpoint(path: Path, model, optimizer, epoch: int, generators: dict[str, torch.Generator]) -> None:
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "epoch": epoch,
             "generators": {k: g.get_state() for k, g in generators.items()}}
    replace_atomic(path, lambda tmp: torch.save(state, tmp))


def train(
    config: TrainConfig,
    resume: bool = False,
    on_batch: Callable[[int, int, dict], None] | None = None,
    on_epoch: Callable[[EpochReport], None] | None = None,
) -> Path:
    """Train one run and write its run directory.

    Args:
        config: the run.
        resume: continue an interrupted run in `config.out` from its checkpoint.
        on_batch: called as `(batch, batches per epoch, figures)` after every batch.
        on_epoch: called with each epoch's report.

    Returns:
        The run directory.

    Raises:
        OutputExists: the run directory exists and `resume` is not set.
        InputError / ConfigError: bad dataset or options.
        Interrupted: Ctrl-C; the last finished epoch is saved and `resume` continues from it.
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
    start_epoch = 0
    if resume:
        if not (out / CONFIG_FILE).is_file():
            raise InputError(out, "nothing to resume: not a run directory")
        saved_run = json.loads((out / CONFIG_FILE).read_text())
        saved = TrainConfig.from_run_config(saved_run)
        # How a run executes (device, compile) may change, and where its directory is; what it computes may not.
        changed = [f.name for f in fields(config) if f.name not in ("device", "compile", "out")
                   and getattr(saved, f.name) != getattr(config, f.name)]
        if changed:
            there_here = ", ".join(f"{name} {getattr(saved, name)!r} there, {getattr(config, name)!r} here"
                                   for name in changed)
            raise ConfigError(f"--resume with other options than {out}/{CONFIG_FILE} ({there_here}); "
                              "give the run's own options")
        # Continue in the precision the run began in, even where `auto` would choose another on this machine.
        precision = saved_run.get("precision", saved.precision)
    elif out.exists():
        raise OutputExists(out, "use another --out, or --resume to continue it")
    else:
        out.mkdir(parents=True)
    precision = resolve_precision(precision, device)
    run_config = {
        "train": config.to_dict(), "variant": config.variant, "image_size": [height, width],
        "strategy": config.strategy, "strategy_meaning": STRATEGY_MEANING[config.strategy],
        "strategies_version": STRATEGIES_VERSION, "dataset": str(dataset.path),
        "dataset_manifest_sha256": dataset.sha256,
        "dataset_name": dataset.manifest.get("name"), "cfkit_version": __version__, "torch_version": torch.__version__,
        "device": str(device), "precision": precision,
    }
    if not resume:
        write_text_atomic(out / CONFIG_FILE, json.dumps(run_config, indent=2))
    torch.manual_seed(config.seed)
    data = training_data(dataset, config)
    np.save(out / LABELED_FILE, data.labeled_rows)
    if config.strategy == "dummy":
        mean = {"u": float(np.nanmean(dataset.labels["u"][data.labeled_rows])),
                "v": float(np.nanmean(dataset.labels["v"][data.labeled_rows]))}
        write_text_atomic(out / DUMMY_FILE, json.dumps(mean))
        return out
    keep_large_allocations()
    mode = TRAINING_MODES[config.mode]
    model = LedPretextFCN(config.variant)
    if mode.prior_init:
        model.init_position_prior(position_prior(height, width))
    memory_format = torch.channels_last if channels_last(precision, device) else torch.contiguous_format
    model = model.to(device, memory_format=memory_format)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    forward = CompiledForward(model, config.batch) if config.compile else model
    augmenter = BatchAugmenter(height, width, config.augment, seed=config.seed, padding=mode.padding)
    batches = torch.Generator().manual_seed(config.seed + 7)
    generators = {"augment": augmenter.generator, "batches": batches}
    if resume and (out / CHECKPOINT_FILE).is_file():
        state = torch.load(out / CHECKPOINT_FILE, map_location=device, weights_only=True)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        for name, g in generators.items():
            g.set_state(state["generators"][name])
        start_epoch = state["epoch"] + 1
        _truncate_metrics(out / METRICS_FILE, start_epoch)
        log.info("resuming %s at epoch %d of %d", out, start_epoch + 1, config.epochs)
    use_bf16 = precision == "bf16"
    n = data.samples_per_epoch
    per_epoch = math.ceil(n / config.batch)
    # The paper normalises each loss term by the size of its set; per batch, by the count a batch holds on average.
    labelled_share = float(data.labelled.float().mean())
    led_known_share = float((data.led >= 0).float().mean())
    first_drop = first_drop_epoch(config)
    epoch = start_epoch
    try:
        for epoch in range(start_epoch, config.epochs):
            lr = learning_rate(config, epoch)
            for group in optimizer.param_groups:
                group["lr"] = lr
            model.train()
            started = time.perf_counter()
            order = data.epoch_order(batches)
            sums = {"loss": 0.0, "task": 0.0, "pretext": 0.0}
            for b in range(per_epoch):
                index = order[b * config.batch:(b + 1) * config.batch]
                images = data.images[index].float().div_(255.0)[:, None]
                images, u, v = augmenter(images, data.u[index], data.v[index])
                targets = target_maps(u, v, height, width, profile=mode.target)
                images = images.to(device, non_blocking=True).contiguous(memory_format=memory_format)
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
                    logits = forward(images)
                terms = losses(logits, targets.to(device), data.labelled[index].to(device), data.led[index].to(device),
                               config.lam, task_count=len(index) * labelled_share,
                               pretext_count=len(index) * led_known_share, pretext_loss=mode.pretext_loss)
                optimizer.zero_grad(set_to_none=True)
                terms.total.backward()
                optimizer.step()
                weight = len(index)
                sums["loss"] += float(terms.total.detach()) * weight
                sums["task"] += terms.task * weight
                sums["pretext"] += terms.pretext * weight
                if on_batch is not None:
                    elapsed = time.perf_counter() - started
                    on_batch(b + 1, per_epoch, {"epoch": epoch + 1, "loss_task": terms.task,
                                                "loss_pretext": terms.pretext,
                                                "samples_per_s": min(n, (b + 1) * config.batch) / max(elapsed, 1e-9)})
            seconds = time.perf_counter() - started
            report = EpochReport(epoch + 1, sums["loss"] / n, sums["task"] / n, sums["pretext"] / n, lr, n,
                                 n / seconds, seconds)
            with open(out / METRICS_FILE, "a") as f:
                f.write(json.dumps(asdict(report)) + "\n")
            _save_checkpoint(out / CHECKPOINT_FILE, model, optimizer, epoch, generators)
            if epoch + 1 == first_drop:
                _warn_if_stalled(out, config, labelled_share * config.batch)
            if on_epoch is not None:
                on_epoch(report)
    except KeyboardInterrupt as exc:
        raise Interrupted(f"stopped during epoch {epoch + 1}; epochs 1-{epoch} are saved in {out}: continue with "
                          "the same command and --resume") from exc
    weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    replace_atomic(out / WEIGHTS_FILE, lambda tmp: torch.save(weights, tmp))
    return out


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
    return stalled(lines, TrainConfig.from_run_config(json.loads((run / CONFIG_FILE).read_text())))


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


def _truncate_metrics(path: Path, epochs_done: int) -> None:
    if not path.is_file():
        return
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    kept = [line for line in lines if json.loads(line)["epoch"] <= epochs_done]
    write_text_atomic(path, "".join(line + "\n" for line in kept))
