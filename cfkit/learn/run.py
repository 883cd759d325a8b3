"""The run directory contract: what `cfkit train` writes and every later stage (eval, export, replay,
fly-track) reads.

A run directory holds:
- `config.json`: everything needed to reproduce the run; at least `variant` (model variant, a key of
  `cfkit.learn.model.VARIANTS`) and `image_size` (`[height, width]` in pixels the model was trained on).
- `model.pt`: the model's state dict, loadable with `torch.load(..., weights_only=True)`.
- `metrics.jsonl`: one JSON object per epoch.

`config.json`'s `strategies_version` says what its strategy names mean: runs written before it (version 1)
called `bas` what is now `bas-tl` (the task loss on `T_l` alone); `upgrade_run_config` reads them under
today's names.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path

import torch

from cfkit.errors import InputError
from cfkit.learn.model import VARIANTS, LedPretextFCN

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.pt"
METRICS_FILE = "metrics.jsonl"
STRATEGIES_VERSION = 2  # 2: `bas` is LED-P's batches with lambda = 0; 1: `bas` was `T_l` alone (now `bas-tl`)
_RENAMED_IN_2 = {"bas": "bas-tl"}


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


@dataclass(frozen=True)
class TrainedModel:
    """A model loaded from a run directory, in eval mode on the CPU.

    Attributes:
        model: the network.
        variant: its variant name.
        image_size: `(height, width)` it was trained on.
        config: the whole `config.json`.
        path: the run directory.
    """

    model: LedPretextFCN
    variant: str
    image_size: tuple[int, int]
    config: dict
    path: Path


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
    if not config_path.is_file():
        raise InputError(run_dir, f"not a run directory: it has no {CONFIG_FILE}")
    if not weights_path.is_file():
        raise InputError(run_dir, f"run directory has no {WEIGHTS_FILE} (training did not finish?)")
    try:
        config = json.loads(config_path.read_text())
        variant = config["variant"]
        image_size = tuple(int(s) for s in config["image_size"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(config_path, f"unreadable run config ({exc.__class__.__name__}: {exc})") from exc
    if variant not in VARIANTS:
        raise InputError(config_path, f"unknown model variant {variant!r}")
    model = LedPretextFCN(variant)
    try:
        state = torch.load(weights_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state)
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, pickle.UnpicklingError) as exc:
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
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(path, f"line {number} is not JSON ({exc.msg})") from exc
        if isinstance(row, dict):
            rows.append(row)
    return rows
