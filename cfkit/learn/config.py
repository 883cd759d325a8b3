"""What a training run is: `TrainConfig` (saved in `config.json`), the strategies and training modes it
chooses from, and the paper's learning-rate schedule. `cfkit.learn.train` runs it.

Strategies (`STRATEGIES`), as the paper and its reference code train them:
- `ledp`: LED-P, `L = (1 - lambda) L_task + lambda L_pretext`; mini-batches from `T_l` (or its subsample) joined
  with `T_u`; `L_task` on the `T_l` samples of each batch, `L_pretext` on every sample with a known LED state.
- `bas`: the paper's baseline: LED-P's loader, batches and steps with lambda = 0 (the reference code's
  `--weight-pos 1.0`), so for one seed BAS and LED-P see the same batches and differ only in the pretext.
- `bas-tl`: `L_task` on `T_l` (or its subsample) alone, one pass over it an epoch (cfkit's `bas` before
  `strategies_version` 2).
- `bas-tl-steps`: `bas-tl` with as many batches an epoch as LED-P (passes over `T_l` repeated).
- `ub`: the upper bound, `L_task` on the joined loader (`T_l` and `T_u`) with every frame's position label.
- `dummy`: no network, always the mean `T_l` position.

The alternatives of Table I (`cfkit.learn.alternatives` trains them, `cfkit.learn.networks` holds their networks),
each on `T_l` (or its subsample) for its task:
- `aep`: AE-P, an autoencoder (bottleneck `bottleneck`) trained on `T_l` and `T_u` to minimise 1 - MS-SSIM for
  `pretext_epochs`, then a position head on its bottleneck with `L_task` on `T_l`, the encoder fine-tuned at
  1/100 of the head's learning rate (the reference code's `position_mode`).
- `ednn`: EDNN, the FCN pre-trained on the synthetic set `synthetic` (`cfkit sim synthetic`) with a focal loss
  for `pretext_epochs`, then fine-tuned with `L_task` on `T_l`.
- `frontnet`: Frontnet, direct regression of `(u, v)` with an L1 loss on the frames with the drone in view.
- `clip`: a head of `head_width` neurons on the frozen CLIP image encoder in `encoder_weights`, with `L_task`.

`--labeled N` / `--labeled-fraction F` subsample `T_l` with `--subset-seed` (default: the run's `--seed`); the
frames of `T_l` left out are not used at all, as in the paper's "30% T_l u T_u". The reference code fixes one
labelled subset for every replica and varies only the training seed: give one `--subset-seed` for that.

Training modes (`TRAINING_MODES`): `cfkit` (BCE pretext loss, a 4 px target disk, the position head started at
the target maps' mean, augmentation borders replicated) and `reference` (the reference code's cross-entropy on
`[1 - p, p]`, its tanh target with 15 px tails, PyTorch's default initialisation, zero-filled borders).

Adam, learning rate 1e-2 divided by 5 at 25, 50 and 75 % of the epochs (the paper's 200 epochs: 1e-2 to 8e-5).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from cfkit.errors import ConfigError
from cfkit.learn.augment import AugmentConfig
from cfkit.learn.model import VARIANTS
from cfkit.learn.run import upgrade_run_config

FCN_STRATEGIES = ("ledp", "bas", "bas-tl", "bas-tl-steps", "ub", "dummy")  # the paper's FCN (or none)
ALTERNATIVES = ("aep", "ednn", "frontnet", "clip")  # Table I's alternatives (`cfkit.learn.alternatives`)
STRATEGIES = FCN_STRATEGIES + ALTERNATIVES
TWO_PHASES = ("aep", "ednn")  # a pre-training phase of `pretext_epochs`, then the task's `epochs`
# What each strategy trains on, in words (config.json's `strategy_meaning`).
STRATEGY_MEANING = {
    "ledp": "LED-P: T_l (subsample) joined with T_u, task loss on T_l, pretext loss on every known LED state",
    "bas": "BAS (the paper's): LED-P's batches and steps with lambda = 0",
    "bas-tl": "BAS on T_l (subsample) alone, one pass over it an epoch",
    "bas-tl-steps": "BAS on T_l (subsample) alone, as many batches an epoch as LED-P",
    "ub": "UB: T_l joined with T_u, every frame position-labelled",
    "dummy": "DUMMY: the mean T_l position, no network",
    "aep": "AE-P: an autoencoder on T_l and T_u (MS-SSIM), then a position head on its bottleneck on T_l",
    "ednn": "EDNN: the FCN pre-trained on the synthetic T_s (focal loss), then fine-tuned on T_l",
    "frontnet": "Frontnet: direct regression of (u, v) on T_l",
    "clip": "CLIP: a head on frozen CLIP image features, trained on T_l",
}
JOINED = ("ledp", "bas")  # strategies on LED-P's loader: T_l (subsample) and T_u, position labels on T_l only
PRECISIONS = ("auto", "bf16", "fp32")
DEFAULT_LAMBDA = 0.001  # the paper's best for 100 and 300 labels (0.0005 for 1000)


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
        pretext_epochs: epochs of `aep`'s autoencoder and `ednn`'s synthetic pre-training (None: `epochs`).
        bottleneck: `aep`'s bottleneck neurons (the paper: 512 or 1024).
        synthetic: `ednn`'s synthetic dataset directory (`cfkit sim synthetic`).
        encoder_weights: `clip`'s local CLIP weights folder (Hugging Face layout).
        head_width: `clip`'s hidden neurons (the paper's CLIP-16 and CLIP-512).
        nproc: processes that train the run data-parallel (`cfkit.learn.distributed`), or `auto`; like `device`,
            it may change on `--resume`.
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
    pretext_epochs: int | None = None
    bottleneck: int = 512
    synthetic: str | None = None
    encoder_weights: str | None = None
    head_width: int = 16
    nproc: int | str = 1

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
        self._check_alternative()

    def _check_alternative(self) -> None:
        """The options of Table I's alternatives: each for its strategy alone, and present where needed."""
        own = {"pretext_epochs": TWO_PHASES, "synthetic": ("ednn",), "encoder_weights": ("clip",)}
        for name, strategies in own.items():
            if getattr(self, name) is not None and self.strategy not in strategies:
                raise ConfigError(f"--{name.replace('_', '-')} applies to {' and '.join(strategies)} only")
        if self.strategy == "ednn" and not self.synthetic:
            raise ConfigError("ednn pre-trains on a synthetic set: give --synthetic DIR (build it with "
                              "`cfkit sim synthetic --out DIR --count 800`)")
        if self.pretext_epochs is not None and self.pretext_epochs < 1:
            raise ConfigError(f"--pretext-epochs must be at least 1, got {self.pretext_epochs}")
        if self.bottleneck < 1 or self.head_width < 1:
            raise ConfigError("--bottleneck and --head-width must be at least 1")
        if self.nproc != "auto" and (isinstance(self.nproc, bool) or not isinstance(self.nproc, int)
                                     or self.nproc < 1):
            raise ConfigError(f"--nproc must be a count of at least 1 or auto, got {self.nproc!r}")
        if self.nproc not in (1, "auto") and (self.strategy in ALTERNATIVES or self.compile):
            raise ConfigError("--nproc above 1 trains the FCN's strategies, without --compile")

    @property
    def total_epochs(self) -> int:
        """Epochs the run trains: the pre-training phase's (`aep`, `ednn`) and the task's."""
        if self.strategy in TWO_PHASES:
            return (self.pretext_epochs or self.epochs) + self.epochs
        return self.epochs

    def to_dict(self) -> dict:
        """The config as `config.json`'s `train` entry holds it."""
        return asdict(self)

    @classmethod
    def from_run_config(cls, run_config: dict) -> TrainConfig:
        """The training config of a run directory's `config.json` (older runs' strategy names upgraded)."""
        return cls.from_dict(upgrade_run_config(run_config)["train"])

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        """The config of a `to_dict` (unknown keys ignored)."""
        data = dict(data)
        data["augment"] = AugmentConfig(**{k: tuple(v) if isinstance(v, list) else v
                                           for k, v in data.get("augment", {}).items()})
        return cls(**{k: v for k, v in data.items() if k in cls.__dataclass_fields__})


def learning_rate(config: TrainConfig, epoch: int) -> float:
    """The paper's schedule: divide by 5 at 25, 50 and 75 % of the epochs (epoch counts from 0)."""
    return step_rate(config.lr, epoch, config.epochs)


def step_rate(lr: float, epoch: int, epochs: int) -> float:
    """`lr` divided by 5 at 25, 50 and 75 % of `epochs` (epoch counts from 0)."""
    quarter = min(3, math.floor(4 * epoch / epochs))
    return lr / 5**quarter


def first_drop_epoch(config: TrainConfig) -> int | None:
    """The number of epochs trained at the initial learning rate (None: it never drops)."""
    return next((e for e in range(1, config.epochs) if learning_rate(config, e) < config.lr), None)
