"""`cfkit export`: a trained run -> the integer network for the GAP8, its C header, ONNX, and a report.

Writes into the output directory:
- `model_int8.bin`: the blob (`cfkit.deploy.blob`), `model_int8.h`: the same bytes as a C array with macros;
- `model.onnx`: the float model, checked with onnxruntime against PyTorch;
- `export.json`: float vs int8 accuracy on the test split Q, MACs per frame, the memory plan, the GAP8
  frame-rate estimate, calibration details and the files' CRC-32 / SHA-256.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cfkit import __version__
from cfkit.deploy import blob as blob_format
from cfkit.deploy.cycles import PAPER_FPS, PORTABLE, PULP_NN, estimate
from cfkit.deploy.dataset import SPLIT_LABELED, SPLIT_TEST, SPLIT_UNLABELED, Dataset, open_dataset
from cfkit.deploy.intmodel import IntegerModel, dequantize_logits, run_integer
from cfkit.deploy.memplan import check_band_rows, memory_plan
from cfkit.deploy.onnx_export import OPSET, check_onnx, export_onnx
from cfkit.deploy.quantize import DEFAULT_PERCENTILE, calibrate, fine_tune, to_integer
from cfkit.errors import ConfigError, InputError
from cfkit.files import replace_atomic, write_bytes_atomic
from cfkit.learn.decode import decode_argmax, led_probability
from cfkit.learn.metrics import localization_metrics, roc_auc
from cfkit.learn.model import VARIANTS, LedPretextFCN, macs_per_frame, parameter_count
from cfkit.learn.networks import OWN_NETWORKS
from cfkit.learn.predict import float_logits
from cfkit.learn.run import CONFIG_FILE, WEIGHTS_FILE, TrainedModel, load_trained, read_config

log = logging.getLogger(__name__)

BLOB_FILE = "model_int8.bin"
HEADER_FILE = "model_int8.h"
ONNX_FILE = "model.onnx"
REPORT_FILE = "export.json"
REPORT_VERSION = 1
MAX_P30_DROP_POINTS = 1.0  # the target: int8 loses at most 1 point of P30


@dataclass(frozen=True, kw_only=True)
class ExportConfig:
    """What `cfkit export` does.

    Attributes:
        run_dir: the trained run (`cfkit.learn.run` contract).
        out_dir: an existing, empty directory to write into.
        calib: dataset directory for calibration (T_l and T_u frames) and the accuracy figure (Q); None uses
            the run config's `dataset` entry.
        qat_epochs: epochs of quantization-aware fine-tuning (0: post-training quantization only).
        calib_frames: at most this many calibration frames, drawn at random from T_l and T_u.
        percentile: activation range = this percentile of the calibration activations (100 = maximum).
        band_rows: row-band height of the C core (memory plan and header).
        max_test_frames: evaluate on at most this many Q frames (None: all).
        seed: seeds the calibration draw and the fine-tuning.
    """

    run_dir: Path
    out_dir: Path
    calib: Path | None = None
    qat_epochs: int = 0
    calib_frames: int = 256
    percentile: float = DEFAULT_PERCENTILE
    band_rows: int = 1
    max_test_frames: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.qat_epochs < 0:
            raise ConfigError(f"--qat-epochs must be >= 0, got {self.qat_epochs}")
        if self.calib_frames < 1:
            raise ConfigError(f"calibration frames must be >= 1, got {self.calib_frames}")
        if not 50.0 < self.percentile <= 100.0:
            raise ConfigError(f"calibration percentile must be in (50, 100], got {self.percentile}")
        if self.band_rows < 1:
            raise ConfigError(f"--band-rows must be >= 1, got {self.band_rows}")
        if self.max_test_frames is not None and self.max_test_frames < 1:
            raise ConfigError(f"max test frames must be >= 1, got {self.max_test_frames}")


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote.

    Attributes:
        files: name -> path of every file written.
        report: the content of `export.json`.
        integer_model: the integer network.
    """

    files: dict[str, Path]
    report: dict
    integer_model: IntegerModel = field(repr=False)


def check_architecture(run_dir: Path) -> None:
    """Raises InputError if the run's weights are not those of an LED-pretext FCN variant."""
    config_path, weights_path = run_dir / CONFIG_FILE, run_dir / WEIGHTS_FILE
    config = read_config(run_dir)
    if config.get("strategy") in OWN_NETWORKS:
        raise InputError(config_path, f"a {config['strategy']} run has a network of its own, not the LED-pretext "
                                      "FCN; cfkit export converts the FCN's runs (ledp, bas, ub, ednn, ...)")
    variant = config.get("variant")
    if variant not in VARIANTS:
        raise InputError(config_path, f"model {variant!r} is not an LED-pretext FCN variant "
                                      f"({', '.join(VARIANTS)}); cfkit export converts only those")
    try:
        state = torch.load(weights_path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError):
        return
    expected = {k: tuple(v.shape) for k, v in LedPretextFCN(variant).state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state.items()} if isinstance(state, dict) else {}
    if got != expected:
        missing = sorted(set(expected) - set(got))
        unexpected = sorted(set(got) - set(expected))
        shapes = sorted(k for k in set(got) & set(expected) if got[k] != expected[k])
        detail = "; ".join(f"{what}: {', '.join(names[:3])}{' ...' if len(names) > 3 else ''}"
                           for what, names in (("missing", missing), ("unexpected", unexpected),
                                               ("other shape", shapes)) if names)
        raise InputError(weights_path, f"weights are not the {variant!r} FCN of the config, another "
                                       f"architecture ({detail})")


def _dataset_for(cfg: ExportConfig, trained: TrainedModel) -> Dataset:
    path = cfg.calib
    if path is None:
        configured = trained.config.get("dataset")
        if not configured:
            raise ConfigError("no calibration set: pass --calib DATASET (the run's config names none)")
        path = Path(configured)
    dataset = open_dataset(path)
    if dataset.image_size != trained.image_size:
        raise InputError(dataset.path, f"images are {dataset.image_size[1]}x{dataset.image_size[0]} px, the run "
                                       f"was trained on {trained.image_size[1]}x{trained.image_size[0]}")
    return dataset


def _calibration_frames(dataset: Dataset, count: int, seed: int) -> np.ndarray:
    indices = dataset.indices(SPLIT_LABELED, SPLIT_UNLABELED)
    if len(indices) == 0:
        raise InputError(dataset.path, "no training frames (T_l, T_u) to calibrate on")
    if len(indices) > count:
        indices = np.sort(np.random.default_rng(seed).choice(indices, count, replace=False))
    return np.asarray(dataset.images[indices])


def _clean(value):
    """JSON-safe: NaN -> None, numpy scalars -> Python."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def evaluate(model: LedPretextFCN, integer_model: IntegerModel, dataset: Dataset, indices: np.ndarray,
             batch: int = 16) -> dict:
    """Float vs int8 on the frames `indices`: position metrics on visible frames, LED AUC, agreement.

    Returns:
        `frames`, `visible`, `float` and `int8` (each `localization_metrics` plus `led_auc`), `p30_drop_points`,
        `argmax_agreement` (share of frames whose argmax cell is the same) and `logit_rmse`.
    """
    float_maps, int_maps = [], []
    for start in range(0, len(indices), batch):
        images = np.asarray(dataset.images[indices[start:start + batch]])
        float_maps.append(float_logits(model, images).astype(np.float64))  # as `cfkit eval` computes them
        int_maps.append(dequantize_logits(run_integer(integer_model, images), integer_model.logit_frac_bits))
    if not float_maps:
        return {"frames": 0}
    float_maps, int_maps = np.concatenate(float_maps), np.concatenate(int_maps)
    labels = {k: np.asarray(v)[indices] for k, v in dataset.labels.items()}
    visible = labels["visible"].astype(bool)
    width = dataset.image_size[1]
    result = {"frames": len(indices), "visible": int(visible.sum())}
    for name, maps in (("float", float_maps), ("int8", int_maps)):
        u_hat, v_hat = decode_argmax(maps[:, 0])
        metrics = localization_metrics(labels["u"][visible], labels["v"][visible], u_hat[visible], v_hat[visible],
                                       width)
        metrics["led_auc"] = roc_auc(labels["led"][visible] > 0, led_probability(maps[visible, 1]))
        result[name] = metrics
    flat_f = float_maps[:, 0].reshape(len(indices), -1).argmax(axis=1)
    flat_i = int_maps[:, 0].reshape(len(indices), -1).argmax(axis=1)
    result["argmax_agreement"] = float(np.mean(flat_f == flat_i))
    result["logit_rmse"] = float(np.sqrt(np.mean((float_maps - int_maps) ** 2)))
    result["p30_drop_points"] = 100.0 * (result["float"]["p30"] - result["int8"]["p30"])
    result["max_p30_drop_points"] = MAX_P30_DROP_POINTS
    drop = result["p30_drop_points"]
    result["meets_target"] = bool(drop <= MAX_P30_DROP_POINTS) if math.isfinite(drop) else None
    return result


@dataclass(frozen=True)
class ExportInputs:
    """The run and the dataset of an export, opened and checked."""

    trained: TrainedModel
    dataset: Dataset


def open_inputs(cfg: ExportConfig) -> ExportInputs:
    """Open and check the run and the dataset, before anything is written.

    Raises:
        InputError: the run or the dataset is missing, of another architecture or image size.
        ConfigError: no calibration set is given or configured.
    """
    check_architecture(Path(cfg.run_dir))
    trained = load_trained(cfg.run_dir)
    return ExportInputs(trained, _dataset_for(cfg, trained))


def export_run(cfg: ExportConfig, inputs: ExportInputs | None = None) -> ExportResult:
    """Export a trained run (see the module docstring) into the existing directory `cfg.out_dir`.

    Args:
        cfg: what to do.
        inputs: from `open_inputs(cfg)` if the caller opened them already.

    Raises:
        InputError: the run or the dataset is missing, of another architecture or image size.
        ConfigError: no calibration set is given or configured; bad options.
    """
    inputs = inputs or open_inputs(cfg)
    trained, dataset = inputs.trained, inputs.dataset
    if not Path(cfg.out_dir).is_dir():
        raise InputError(cfg.out_dir, "output directory does not exist")
    model, size = trained.model, trained.image_size

    log.info("calibrating activation ranges")
    calib_images = _calibration_frames(dataset, cfg.calib_frames, cfg.seed)
    ranges = calibrate(model, calib_images, cfg.percentile, seed=cfg.seed)
    qat_losses: list[float] = []
    deployed = model
    if cfg.qat_epochs:
        log.info("quantization-aware fine-tuning, %d epochs", cfg.qat_epochs)
        deployed = fine_tune(model, ranges, calib_images, cfg.qat_epochs, seed=cfg.seed,
                             on_epoch=lambda _epoch, loss: qat_losses.append(loss))
    integer_model = to_integer(deployed, size, ranges)
    try:
        check_band_rows(integer_model, cfg.band_rows)
    except ValueError as exc:
        raise ConfigError(f"--band-rows: {exc}") from exc

    log.info("writing the blob, the C header and ONNX")
    out = Path(cfg.out_dir)
    files = {"blob": out / BLOB_FILE, "header": out / HEADER_FILE, "onnx": out / ONNX_FILE,
             "report": out / REPORT_FILE}
    blob = blob_format.write_blob(integer_model)
    plan = memory_plan(integer_model, cfg.band_rows, len(blob))
    write_bytes_atomic(files["blob"], blob)
    header = blob_format.c_header(blob, integer_model, cfg.band_rows, plan.arena_bytes)
    write_bytes_atomic(files["header"], header.encode())
    replace_atomic(files["onnx"], lambda tmp: export_onnx(model, size, tmp))
    onnx_diff = check_onnx(files["onnx"], model, calib_images[:4])

    test = dataset.indices(SPLIT_TEST)
    if cfg.max_test_frames is not None:
        test = test[:cfg.max_test_frames]
    log.info("float vs int8 on %d test frames", len(test))
    accuracy = evaluate(model, integer_model, dataset, test)
    gap8 = estimate(integer_model, cfg.band_rows, PULP_NN)
    portable = estimate(integer_model, cfg.band_rows, PORTABLE)
    report = {
        "report_version": REPORT_VERSION,
        "cfkit_version": __version__,
        "run": str(trained.path),
        "variant": trained.variant,
        "image_size": list(size),
        "parameters": parameter_count(model),
        "macs_per_frame": macs_per_frame(trained.variant, *size),
        "calibration": {"dataset": str(dataset.path), "frames": len(calib_images), "percentile": cfg.percentile,
                        "activation_ranges": ranges, "qat_epochs": cfg.qat_epochs, "qat_losses": qat_losses,
                        "seed": cfg.seed},
        "blob": {"file": BLOB_FILE, "format_version": blob_format.FORMAT_VERSION, "bytes": len(blob),
                 "crc32": f"0x{int.from_bytes(blob[12:16], 'little'):08X}",
                 "sha256": hashlib.sha256(blob).hexdigest(), "logit_frac_bits": integer_model.logit_frac_bits,
                 "shifts": [layer.shift for layer in integer_model.layers if layer.kind == "conv"]},
        "header": {"file": HEADER_FILE},
        "onnx": {"file": ONNX_FILE, "opset": OPSET, "max_abs_diff_vs_torch": onnx_diff},
        "accuracy": {"dataset": str(dataset.path), "split": "Q", **accuracy},
        "memory_plan": plan.to_dict(),
        "gap8_estimate": {"fps": gap8["fps"], "ms_per_frame": gap8["ms_per_frame"], "cycles": gap8["cycles"],
                          "macs_per_cycle": gap8["macs_per_cycle"], "assumptions": gap8["assumptions"],
                          "portable_core_fps": portable["fps"], "paper_measured_fps": PAPER_FPS},
    }
    report = _clean(report)
    write_bytes_atomic(files["report"], (json.dumps(report, indent=2) + "\n").encode())
    return ExportResult(files, report, integer_model)
