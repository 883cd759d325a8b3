"""`cfkit eval`: the paper's metrics on a split of a dataset, and the per-frame predictions behind them.

Writes into the run directory `eval.json` (for the test split; `eval-<split>.json` for another) with
`rho_u`, `rho_v`, `p30` (fraction; the threshold scaled by width / 320), `median_error_px`, `led_auc`,
`count`, and the same under `subsets` for `led_on`, `led_off` and each exposure, all with the decoder asked
for (`decode`); `decoders`, the headline position figures (`DECODER_FIGURES`) of every decoder, argmax and
barycenter, side by side; and `predictions.npz` (per frame, with the decoder asked for: `u`, `v`, `u_hat`,
`v_hat`, `led`, `led_prob`, `visible`, `exposure`, `sequence`, `index` into the dataset) from which every
figure of that decoder can be recomputed. Position metrics use the frames with the target in view;
the LED AUC those with the target in view and a known LED state. The figures also go to the run's tracking
sinks (`cfkit.learn.tracking.log_evaluation`: `RUN/tb/`, and the MLflow run the training logged to), at the
last epoch trained.

On a multi-drone set (`targets.npz`), `decode="multi"` finds every drone of a frame's position map instead
(`decode_multi`; DUMMY: its one constant guess; Frontnet: its one point) and matches them to the targets in view:
`eval-multi.json` holds the precision, recall and F1 at 30 px (scaled by width / 320) and their counts
(`detection_metrics`), logged under `eval/<split>/multi/`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cfkit.dataset.format import DatasetDir, FrameReader, open_dataset, read_targets
from cfkit.dataset.splits import split_name
from cfkit.errors import ConfigError, InputError
from cfkit.learn.decode import decode_argmax, decode_barycenter, decode_multi, led_probability, sigmoid
from cfkit.learn.metrics import detection_metrics, localization_metrics, p_threshold_px, roc_auc
from cfkit.learn.networks import point_to_pixels, predicts_points
from cfkit.learn.predict import float_logits
from cfkit.learn.run import (
    load_trained,
    read_config,
    read_dummy,
    read_metrics,
    upgrade_run_config,
    write_evaluation,
    write_multi_evaluation,
)
from cfkit.learn.tracking import log_evaluation

POINT_DECODERS = ("argmax", "barycenter")  # one point a frame: eval.json's figures, and its `decoders` block
DECODERS = (*POINT_DECODERS, "multi")
# eval.json's `decoders` block: these figures on every frame in view, for each decoder
DECODER_FIGURES = ("p10", "p20", "p30", "gross_error_rate", "median_error_px", "rho_u", "rho_v", "count")
EVAL_BATCH = 128  # frames per forward pass


def metrics_of(predictions: dict[str, np.ndarray], width: int, exposures: list[str]) -> dict:
    """eval.json's figures from a predictions table (also used to recompute them from predictions.npz)."""
    def block(mask: np.ndarray) -> dict:
        visible = mask & predictions["visible"]
        figures = localization_metrics(predictions["u"][visible], predictions["v"][visible],
                                       predictions["u_hat"][visible], predictions["v_hat"][visible], width)
        known = visible & (predictions["led"] >= 0)
        figures["led_auc"] = roc_auc(predictions["led"][known] == 1, predictions["led_prob"][known])
        return figures

    everything = np.ones(len(predictions["u"]), bool)
    result = block(everything)
    result["subsets"] = {"led_on": block(predictions["led"] == 1), "led_off": block(predictions["led"] == 0)}
    for index, name in enumerate(exposures):
        result["subsets"][f"exposure_{name}"] = block(predictions["exposure"] == index)
    return result


def _check_decoder(decode: str, decoders: tuple[str, ...] = DECODERS) -> None:
    if decode not in decoders:
        raise ConfigError(f"unknown decoder {decode!r}; choose from {', '.join(DECODERS)}")


def split_rows(dataset: DatasetDir, split: str) -> np.ndarray:
    """The dataset rows of a split (`T_l`, `T_u`, `Q`; `test` for `Q`).

    Raises:
        ConfigError: unknown split.
        InputError: the split is empty.
    """
    rows = dataset.indices(split)
    if len(rows) == 0:
        raise InputError(dataset.path, f"split {split} is empty")
    return rows


def prediction_table(dataset: DatasetDir, rows: np.ndarray, u_hat: np.ndarray, v_hat: np.ndarray,
                     led_prob: np.ndarray) -> dict[str, np.ndarray]:
    """predictions.npz's table: the labels of `rows` beside the predictions for them."""
    labels = dataset.labels
    return {
        "u": labels["u"][rows].astype(np.float64), "v": labels["v"][rows].astype(np.float64),
        "u_hat": np.asarray(u_hat, np.float64), "v_hat": np.asarray(v_hat, np.float64),
        "led": labels["led"][rows], "led_prob": np.asarray(led_prob, np.float64),
        "visible": labels["visible"][rows], "exposure": labels["exposure"][rows],
        "sequence": labels["sequence"][rows], "index": rows,
    }


def model_predictions(model: torch.nn.Module, dataset: DatasetDir, rows: np.ndarray,
                      decode: str = "argmax") -> dict[str, np.ndarray]:
    """The prediction table of a network (in eval mode, on the CPU) for `rows` of a dataset."""
    return predictions_by_decoder(model, dataset, rows, (decode,))[decode]


def predictions_by_decoder(model: torch.nn.Module, dataset: DatasetDir, rows: np.ndarray,
                           decoders: tuple[str, ...] = POINT_DECODERS) -> dict[str, dict[str, np.ndarray]]:
    """The prediction table of each decoder, from one forward pass of the network over `rows`."""
    for decode in decoders:
        _check_decoder(decode, POINT_DECODERS)
    output = float_logits(model, FrameReader(dataset.images, rows), batch=EVAL_BATCH)
    if predicts_points(model):  # Frontnet: the point itself, whatever the decoder; no LED estimate
        height, width = dataset.image_size
        uv = point_to_pixels(torch.from_numpy(output), height, width).numpy()
        table = prediction_table(dataset, rows, uv[:, 0], uv[:, 1], np.full(len(rows), 0.5))
        return dict.fromkeys(decoders, table)
    position, led = output[:, 0], led_probability(output[:, 1])
    points = {"argmax": lambda: decode_argmax(position), "barycenter": lambda: decode_barycenter(sigmoid(position))}
    return {d: prediction_table(dataset, rows, *points[d](), led) for d in decoders}


def evaluate(run_dir: str | Path, dataset: str | Path | DatasetDir, split: str = "Q",
             decode: str = "argmax") -> dict:
    """Evaluate a run on a split; writes eval.json and predictions.npz into the run directory (with
    `decode="multi"`: eval-multi.json, see `evaluate_multi`).

    Raises:
        InputError: not a run, corrupt weights, a dataset of another image size, an empty split; for `multi`, a
            dataset without targets.npz.
        ConfigError: unknown split or decoder.
    """
    run_dir = Path(run_dir)
    name = split_name(split)
    _check_decoder(decode)
    config = upgrade_run_config(read_config(run_dir, require=("image_size", "strategy")))
    dataset = dataset if isinstance(dataset, DatasetDir) else open_dataset(dataset)
    height, width = dataset.image_size
    if list(config["image_size"]) != [height, width]:
        raise InputError(dataset.path, f"has {width}x{height} frames but the run was trained on "
                                       f"{config['image_size'][1]}x{config['image_size'][0]}")
    if decode == "multi":  # before the split's rows: a set without targets is the error to report
        targets = read_targets(dataset)
        return evaluate_multi(run_dir, config, dataset, targets, name, split_rows(dataset, split))
    rows = split_rows(dataset, split)
    if config["strategy"] == "dummy":
        u, v = read_dummy(run_dir)
        constant = prediction_table(dataset, rows, np.full(len(rows), u), np.full(len(rows), v),
                                    np.full(len(rows), 0.5))
        by_decoder = dict.fromkeys(POINT_DECODERS, constant)  # a constant point: no map to decode
    else:
        # Every decoder from one forward pass; the one asked for is what eval.json's figures and predictions.npz hold.
        by_decoder = predictions_by_decoder(load_trained(run_dir).model, dataset, rows)
    figures = {d: metrics_of(table, width, dataset.manifest.get("exposures", [])) for d, table in by_decoder.items()}
    predictions, result = by_decoder[decode], figures[decode]
    result["decoders"] = {d: {k: f[k] for k in DECODER_FIGURES} for d, f in figures.items()}
    result.update({"split": name, "decode": decode, "strategy": config["strategy"],
                   "dataset": str(dataset.path), "dataset_manifest_sha256": dataset.sha256})
    write_evaluation(run_dir, name, result, predictions)
    log_evaluation(run_dir, name, result, step=len(read_metrics(run_dir)))
    return result


def evaluate_multi(run_dir: Path, config: dict, dataset: DatasetDir, targets: dict[str, np.ndarray], split: str,
                   rows: np.ndarray) -> dict:
    """Every drone of each frame of a multi-drone set against its targets in view; writes eval-multi.json.

    Args:
        run_dir: the run directory.
        config: its config (today's strategy names).
        dataset: a multi-drone set.
        targets: its targets (`read_targets`).
        split: the split's name.
        rows: its rows.

    Raises:
        InputError: the run's weights are missing or corrupt.
    """
    if config["strategy"] == "dummy":
        detections = [np.array([read_dummy(run_dir)])] * len(rows)
    else:
        model = load_trained(run_dir).model
        output = float_logits(model, FrameReader(dataset.images, rows), batch=EVAL_BATCH)
        if predicts_points(model):  # Frontnet finds one drone a frame
            height, width = dataset.image_size
            detections = list(point_to_pixels(torch.from_numpy(output), height, width).numpy()[:, None, :])
        else:
            detections = [np.array(decode_multi(sigmoid(position))).reshape(-1, 2) for position in output[:, 0]]
    width = dataset.image_size[1]
    result = detection_metrics(detections, targets["u"][rows], targets["v"][rows], targets["visible"][rows],
                               p_threshold_px(width))
    result.update({"split": split, "decode": "multi", "strategy": config["strategy"], "dataset": str(dataset.path),
                   "dataset_manifest_sha256": dataset.sha256})
    write_multi_evaluation(run_dir, split, result)
    log_evaluation(run_dir, f"{split}/multi", result, step=len(read_metrics(run_dir)))
    return result
