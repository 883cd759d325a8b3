"""The run directory contract: what `cfkit train` writes and every later stage (eval, export, replay,
fly-track) reads. This module owns every file name in it and the one reader and writer of each.

A run directory holds:
- `config.json`: everything needed to reproduce the run; at least `variant` (model variant, a key of
  `cfkit.learn.model.VARIANTS`) and `image_size` (`[height, width]` in pixels the model was trained on).
- `model.pt`: the model's state dict, loadable with `torch.load(..., weights_only=True)`.
- `metrics.jsonl`: one JSON object per epoch.
- `checkpoint.pt`: model, optimizer, last finished epoch and generator states, for `--resume`.
- `labeled_indices.npy`: the dataset rows of the `T_l` frames the run used.
- `dummy.json`: DUMMY's constant guess `{"u": ..., "v": ...}` (instead of `model.pt`).
- `eval.json` / `predictions.npz` after `cfkit eval` on the test split (`eval-<split>.json` and
  `predictions-<split>.npz` for another split; `cfkit.learn.evaluate` describes their contents).
- `eval-multi.json` after `cfkit eval --decode multi` on a multi-drone set's test split (`eval-multi-<split>.json`
  for another): the precision and recall of every drone found (`cfkit.learn.evaluate.evaluate_multi`).
- `tb/`: TensorBoard event files of the training and of every evaluation (`cfkit.learn.tracking`).
- `tracking.json`: where else the run was logged, `{"mlflow": {"tracking_uri": ..., "run_id": ...}}` (absent or
  `{}` when only TensorBoard), so that `cfkit eval` and `--resume` log to the same MLflow run.

`config.json`'s `strategies_version` says what its strategy names mean: runs written before it (version 1)
called `bas` what is now `bas-tl` (the task loss on `T_l` alone); `upgrade_run_config` reads them under
today's names.
"""

from __future__ import annotations

import io
import json
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cfkit.arrays import load_npz
from cfkit.errors import InputError
from cfkit.files import parse_json, read_json, read_text, replace_atomic, write_bytes_atomic, write_text_atomic
from cfkit.learn.model import VARIANTS, LedPretextFCN
from cfkit.learn.networks import build_network

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.pt"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_FILE = "checkpoint.pt"
LABELED_FILE = "labeled_indices.npy"
DUMMY_FILE = "dummy.json"
EVAL_FILE = "eval.json"
EVAL_MULTI_FILE = "eval-multi.json"
PREDICTIONS_FILE = "predictions.npz"
TENSORBOARD_DIR = "tb"
TRACKING_FILE = "tracking.json"
TEST_SPLIT = "Q"  # the split whose eval files carry no suffix
STRATEGIES_VERSION = 2  # 2: `bas` is LED-P's batches with lambda = 0; 1: `bas` was `T_l` alone (now `bas-tl`)
_RENAMED_IN_2 = {"bas": "bas-tl"}
# The entries of `config.json` that readers index, and the JSON type each must have where it is present.
_CONFIG_TYPES = {"variant": str, "strategy": str, "image_size": list, "train": dict, "strategies_version": int,
                 "precision": str, "dataset": str}
# What `torch.load(weights_only=True)` and `load_state_dict` raise on a file that is not the tensors cfkit saved.
_NOT_TORCH_FILE = (RuntimeError, EOFError, OSError, ValueError, KeyError, TypeError, pickle.UnpicklingError)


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


def eval_file(split: str = TEST_SPLIT) -> str:
    """The name of the eval figures of a split (a dataset split name: `Q`, `T_l`, `T_u`)."""
    return EVAL_FILE if split == TEST_SPLIT else f"eval-{split}.json"


def eval_multi_file(split: str = TEST_SPLIT) -> str:
    """The name of the multi-drone detection figures of a split."""
    return EVAL_MULTI_FILE if split == TEST_SPLIT else f"eval-multi-{split}.json"


def predictions_file(split: str = TEST_SPLIT) -> str:
    """The name of the per-frame predictions of a split."""
    return PREDICTIONS_FILE if split == TEST_SPLIT else f"predictions-{split}.npz"


def upgrade_run_config(config: dict) -> dict:
    """A copy of a run's `config.json` with the strategy named as `STRATEGIES_VERSION` names it."""
    if config.get("strategies_version", 1) >= STRATEGIES_VERSION:
        return config
    upgraded = dict(config, strategies_version=STRATEGIES_VERSION)
    strategy = config.get("strategy")
    if strategy in _RENAMED_IN_2:
        upgraded["strategy"] = _RENAMED_IN_2[strategy]
        if isinstance(config.get("train"), dict):
            upgraded["train"] = dict(config["train"], strategy=_RENAMED_IN_2[strategy])
    return upgraded


def is_run(run_dir: Path) -> bool:
    """Whether `run_dir` holds a run's `config.json` (a run begun, finished or not)."""
    return (Path(run_dir) / CONFIG_FILE).is_file()


def is_trained(run_dir: Path) -> bool:
    """Whether a run finished training: it has its weights, or DUMMY's guess."""
    return (Path(run_dir) / WEIGHTS_FILE).is_file() or (Path(run_dir) / DUMMY_FILE).is_file()


def read_config(run_dir: Path, require: tuple[str, ...] = ()) -> dict:
    """A run's `config.json` as written (`upgrade_run_config` gives today's strategy names).

    Args:
        run_dir: the run directory.
        require: entries the caller reads, which must be there (`image_size`, `strategy`, ...).

    Raises:
        InputError: there is no `config.json`, it is not a JSON object, a required entry is missing, or an entry
            readers use is of another type (`_CONFIG_TYPES`; `image_size` must be two positive integers).
    """
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise InputError(Path(run_dir), f"not a run directory: it has no {CONFIG_FILE}")
    config = read_json(path, "run config")
    if not isinstance(config, dict):
        raise InputError(path, "unreadable run config (not a JSON object)")
    for key in require:
        if key not in config:
            raise InputError(path, f"unreadable run config (no {key!r} entry)")
    for key, kind in _CONFIG_TYPES.items():
        if key in config and not isinstance(config[key], kind):
            raise InputError(path, f"unreadable run config ({key!r} is not {kind.__name__}: {config[key]!r:.40})")
    size = config.get("image_size", [1, 1])
    if len(size) != 2 or not all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in size):
        raise InputError(path, f"unreadable run config (image_size is not [height, width] in px: {size!r:.40})")
    return config


def write_config(run_dir: Path, config: dict) -> None:
    """Write a run's `config.json`."""
    write_text_atomic(Path(run_dir) / CONFIG_FILE, json.dumps(config, indent=2))


def save_weights(run_dir: Path, state_dict: dict[str, torch.Tensor]) -> None:
    """Write `model.pt`: the state dict as contiguous CPU tensors, so that any machine loads it."""
    weights = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    replace_atomic(Path(run_dir) / WEIGHTS_FILE, lambda tmp: torch.save(weights, tmp))


def save_checkpoint(run_dir: Path, state: dict) -> None:
    """Write `checkpoint.pt` (what `--resume` continues from)."""
    replace_atomic(Path(run_dir) / CHECKPOINT_FILE, lambda tmp: torch.save(state, tmp))


def load_checkpoint(run_dir: Path, device: torch.device) -> dict | None:
    """The state `save_checkpoint` wrote, its tensors on `device` (None: no checkpoint)."""
    path = Path(run_dir) / CHECKPOINT_FILE
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except _NOT_TORCH_FILE as exc:
        raise InputError(path, f"corrupt checkpoint ({exc.__class__.__name__}); cannot resume from it") from exc
    if not isinstance(state, dict):
        raise InputError(path, "corrupt checkpoint (not a training state); cannot resume from it")
    return state


def write_labeled(run_dir: Path, rows: np.ndarray) -> None:
    """Write `labeled_indices.npy`: the dataset rows of the `T_l` frames the run used."""
    np.save(Path(run_dir) / LABELED_FILE, rows)


def write_dummy(run_dir: Path, u: float, v: float) -> None:
    """Write DUMMY's constant guess, px."""
    write_text_atomic(Path(run_dir) / DUMMY_FILE, json.dumps({"u": u, "v": v}))


def read_dummy(run_dir: Path) -> tuple[float, float]:
    """DUMMY's constant guess `(u, v)`, px.

    Raises:
        InputError: the file is missing or is not two numbers `u` and `v`.
    """
    path = Path(run_dir) / DUMMY_FILE
    mean = read_json(path, "DUMMY guess")
    try:
        return float(mean["u"]), float(mean["v"])
    except (TypeError, KeyError, ValueError, OverflowError) as exc:
        raise InputError(path, "corrupt DUMMY guess (not {\"u\": number, \"v\": number})") from exc


@dataclass(frozen=True)
class TrainedModel:
    """A model loaded from a run directory, in eval mode on the CPU.

    Attributes:
        model: the network: the FCN, or an alternative's (`cfkit.learn.networks`; `is_fcn` tells).
        variant: the FCN's variant name.
        image_size: `(height, width)` it was trained on.
        config: the whole `config.json`.
        path: the run directory.
    """

    model: torch.nn.Module
    variant: str
    image_size: tuple[int, int]
    config: dict
    path: Path

    @property
    def is_fcn(self) -> bool:
        """Whether the network is the paper's FCN (what the export and the onboard app run)."""
        return isinstance(self.model, LedPretextFCN)


def load_trained(run_dir: str | Path) -> TrainedModel:
    """Load the model of a run directory.

    Raises:
        InputError: the directory, its config or its weights are missing, corrupt or do not match.
    """
    run_dir = Path(run_dir)
    config_path = run_dir / CONFIG_FILE
    weights_path = run_dir / WEIGHTS_FILE
    if not run_dir.is_dir():
        raise InputError(run_dir, "not a run directory (it does not exist)")
    config = read_config(run_dir, require=("variant", "image_size"))
    if not weights_path.is_file():
        raise InputError(run_dir, f"run directory has no {WEIGHTS_FILE} (training did not finish?)")
    variant, image_size = config["variant"], config["image_size"]
    if variant not in VARIANTS:
        raise InputError(config_path, f"unknown model variant {variant!r}")
    model = build_network(config.get("train", {"variant": variant}), image_size)
    try:
        state = torch.load(weights_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state)
    except _NOT_TORCH_FILE as exc:
        raise InputError(weights_path, f"corrupt or incompatible weights ({exc.__class__.__name__})") from exc
    model.eval()
    return TrainedModel(model, variant, (image_size[0], image_size[1]), config, run_dir)


def read_metrics(run_dir: Path) -> list[dict]:
    """The rows of a run's `metrics.jsonl`, one per epoch ([] without the file).

    Raises:
        InputError: a line is not JSON.
    """
    path = run_dir / METRICS_FILE
    if not path.is_file():
        return []
    rows = []
    for number, line in enumerate(read_text(path, "metrics").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = parse_json(line)
        except ValueError as exc:
            raise InputError(path, f"line {number} is not JSON ({exc})") from exc
        if isinstance(row, dict):
            rows.append(row)
    return rows


def append_metrics(run_dir: Path, row: dict) -> None:
    """Add one epoch's line to `metrics.jsonl`."""
    with open(Path(run_dir) / METRICS_FILE, "a") as f:
        f.write(json.dumps(row) + "\n")


def truncate_metrics(run_dir: Path, epochs_done: int) -> None:
    """Keep the lines of `metrics.jsonl` up to epoch `epochs_done` (those a checkpoint covers)."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return
    kept = [row for row in read_metrics(Path(run_dir)) if isinstance(row.get("epoch"), int)
            and row["epoch"] <= epochs_done]
    write_text_atomic(path, "".join(json.dumps(row) + "\n" for row in kept))


def write_evaluation(run_dir: Path, split: str, figures: dict, predictions: dict[str, np.ndarray]) -> None:
    """Write a split's `eval.json` and `predictions.npz` (`eval_file`, `predictions_file`)."""
    buffer = io.BytesIO()  # np.savez given the temporary path would append .npz to it
    np.savez(buffer, **predictions)
    write_bytes_atomic(Path(run_dir) / predictions_file(split), buffer.getvalue())
    write_text_atomic(Path(run_dir) / eval_file(split), json.dumps(figures, indent=2))


def write_multi_evaluation(run_dir: Path, split: str, figures: dict) -> None:
    """Write a split's `eval-multi.json` (`eval_multi_file`)."""
    write_text_atomic(Path(run_dir) / eval_multi_file(split), json.dumps(figures, indent=2))


def read_eval(run_dir: Path, split: str = TEST_SPLIT) -> dict | None:
    """A split's eval figures (None: the run was not evaluated on it).

    Raises:
        InputError: the file is not a JSON object.
    """
    path = Path(run_dir) / eval_file(split)
    if not path.is_file():
        return None
    figures = read_json(path, "eval figures")
    if not isinstance(figures, dict):
        raise InputError(path, "corrupt eval figures (not a JSON object)")
    return figures


def write_tracking(run_dir: Path, tracking: dict) -> None:
    """Write `tracking.json`: where the run was logged besides its directory."""
    write_text_atomic(Path(run_dir) / TRACKING_FILE, json.dumps(tracking, indent=2))


def read_tracking(run_dir: Path) -> dict:
    """A run's `tracking.json` ({} without the file).

    Raises:
        InputError: the file is not a JSON object.
    """
    path = Path(run_dir) / TRACKING_FILE
    if not path.is_file():
        return {}
    tracking = read_json(path, "tracking record")
    if not isinstance(tracking, dict):
        raise InputError(path, "corrupt tracking record (not a JSON object)")
    return tracking


def read_predictions(run_dir: Path, split: str = TEST_SPLIT) -> dict[str, np.ndarray] | None:
    """A split's per-frame predictions table (None: the run was not evaluated on it).

    Raises:
        InputError: the file is unreadable.
    """
    path = Path(run_dir) / predictions_file(split)
    if not path.is_file():
        return None
    return load_npz(path)
