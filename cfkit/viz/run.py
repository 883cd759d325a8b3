"""`cfkit viz run`: where a trained model fails and where it works, on its dataset's test set.

Reads the run directory (`config.json`, `model.pt`, `metrics.jsonl`, and after `cfkit eval` `eval.json` and
`predictions.npz`) and the dataset directory it was evaluated on. The predictions shown are those of
`predictions.npz` (the numbers the metrics were computed from); without it the model is run on the test
frames (`Q`) with argmax decoding. The position maps always come from the model.

Layout (timeline `rank`: 0 is the worst frame on `/worst`, the best on `/best`; timeline `epoch`):

```
/worst/image, /best/image          Image of the k-th worst / best test frame
.../image/truth, .../prediction    Points2D: label and prediction
.../image/position_map             SegmentationImage: the position map as a heat map
/notes/worst, /notes/best          TextDocument: error, frame, sequence, LED label and probability
/errors/histogram                  BarChart (static): test-set error distribution, px
/metrics/loss/{total,task,pretext} Scalars per epoch
/metrics/lr                        Scalars per epoch
/metrics/extra/<key>               any other number in metrics.jsonl
/summary                           TextDocument (static): eval.json and the run's config
```
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cfkit.dataset.format import DatasetDir, open_dataset
from cfkit.errors import ConfigError, InputError
from cfkit.learn.predict import FloatPredictor
from cfkit.learn.run import (
    EVAL_FILE,
    PREDICTIONS_FILE,
    TrainedModel,
    load_trained,
    read_eval,
    read_metrics,
    read_predictions,
)
from cfkit.viz import entities as E
from cfkit.viz import import_rerun

TIMELINE_RANK = "rank"
TIMELINE_EPOCH = "epoch"
WORST = "/worst"
BEST = "/best"
WORST_NOTE = "/notes/worst"
BEST_NOTE = "/notes/best"
ERROR_HISTOGRAM = "/errors/histogram"
METRICS_LOSS = "/metrics/loss"
METRICS_LR = "/metrics/lr"
METRICS_EXTRA = "/metrics/extra"
SUMMARY = "/summary"
PREDICTION_KEYS = ("u", "v", "u_hat", "v_hat", "led", "led_prob", "sequence", "index")
_LOSS_KEYS = {"loss": "total", "loss_task": "task", "loss_pretext": "pretext"}


@dataclass
class RunStats:
    """What was logged.

    Attributes:
        run: the run directory.
        test_frames: test frames with an error (label and prediction both known).
        shown: frames shown per side (worst, best).
        epochs: rows of metrics.jsonl.
        median_error_px: median test error.
        from_predictions_file: predictions came from `predictions.npz` (else the model was run here).
        seconds: wall-clock time.
    """

    run: Path
    test_frames: int
    shown: int
    epochs: int
    median_error_px: float
    from_predictions_file: bool
    seconds: float


def load_predictions(run_dir: Path, dataset: DatasetDir) -> dict[str, np.ndarray] | None:
    """`predictions.npz` checked against the dataset, or None when the run has not been evaluated.

    Raises:
        InputError: the file is unreadable, lacks keys, or its frames are not this dataset's.
    """
    data = read_predictions(run_dir)
    if data is None:
        return None
    path = run_dir / PREDICTIONS_FILE
    missing = [k for k in PREDICTION_KEYS if k not in data]
    if missing:
        raise InputError(path, f"lacks {', '.join(missing)}")
    index = data["index"].astype(np.int64)
    if len(index) and (index.min() < 0 or index.max() >= len(dataset.images)):
        raise InputError(path, f"frame indices up to {index.max()} but {dataset.path} has {len(dataset.images)} "
                               "frames: evaluated on another dataset?")
    known = np.isfinite(data["u"]) & np.isfinite(dataset.labels["u"][index])
    if np.any(np.abs(data["u"][known] - dataset.labels["u"][index][known]) > 0.01):
        raise InputError(path, f"its labels differ from those of {dataset.path}: evaluated on another dataset?")
    return data


def _predict_test_set(predictor: FloatPredictor, dataset: DatasetDir, batch_frames: int) -> dict[str, np.ndarray]:
    """What `predictions.npz` would hold, computed here (argmax decoding) on the test split."""
    index = dataset.indices("Q")
    if len(index) == 0:
        raise InputError(dataset.path, "has no test frames (split Q is empty)")
    u_hat, v_hat, led_prob = [], [], []
    for start in range(0, len(index), batch_frames):
        p = predictor(np.asarray(dataset.images[index[start:start + batch_frames]]))
        u_hat.append(p.u)
        v_hat.append(p.v)
        led_prob.append(p.led_prob)
    labels = dataset.labels
    return {"u": labels["u"][index], "v": labels["v"][index], "u_hat": np.concatenate(u_hat),
            "v_hat": np.concatenate(v_hat), "led": labels["led"][index], "led_prob": np.concatenate(led_prob),
            "sequence": labels["sequence"][index], "index": index}


def log_run(run_dir: str | Path, dataset_dir: str | Path, rec, count: int = 16, batch_frames: int = 32) -> RunStats:
    """Log a run's worst and best test frames, its error distribution and its metrics per epoch.

    Args:
        run_dir: the run directory.
        dataset_dir: the dataset it was evaluated on.
        rec: an `rr.RecordingStream` with its sinks set.
        count: frames shown on each side.
        batch_frames: frames per model batch.

    Raises:
        InputError: a missing or broken run or dataset, predictions of another dataset, or a model whose
            image size cannot be mapped onto the dataset's frames.
        ConfigError: `count` below 1.
    """
    started = time.perf_counter()
    if count < 1:
        raise ConfigError(f"--count must be at least 1, got {count}")
    run_dir = Path(run_dir)
    trained = load_trained(run_dir)
    dataset = open_dataset(dataset_dir)
    predictor = FloatPredictor(trained, dataset.image_size)
    predictions = load_predictions(run_dir, dataset)
    from_file = predictions is not None
    if predictions is None:
        predictions = _predict_test_set(predictor, dataset, batch_frames)
    error = np.hypot(predictions["u_hat"] - predictions["u"], predictions["v_hat"] - predictions["v"])
    known = np.flatnonzero(np.isfinite(error))
    if len(known) == 0:
        raise InputError(run_dir, "no test frame has both a label and a prediction")
    order = known[np.argsort(error[known], kind="stable")]
    shown = min(count, len(order))
    rr = import_rerun()
    _log_histogram(rec, error[known])
    for side, picks, note in ((WORST, order[::-1][:shown], WORST_NOTE), (BEST, order[:shown], BEST_NOTE)):
        rec.log(f"{side}/image/position_map", rr.AnnotationContext(
            [rr.AnnotationInfo(i, f"p={i / 255:.2f}", tuple(int(c) for c in color))
             for i, color in enumerate(E.heatmap_colors())]), static=True)
        _log_side(rec, side, note, picks, predictions, error, dataset, predictor, batch_frames)
    metrics = read_metrics(run_dir)
    _log_metrics(rec, metrics)
    _log_summary(rec, trained, run_dir, dataset, error[known], from_file)
    return RunStats(run_dir, len(known), shown, len(metrics), float(np.median(error[known])), from_file,
                    time.perf_counter() - started)


def _log_side(rec, side: str, note: str, picks: np.ndarray, predictions: dict, error: np.ndarray,
              dataset: DatasetDir, predictor: FloatPredictor, batch_frames: int) -> None:
    rr = import_rerun()
    sources = dataset.manifest.get("sources", [])
    for start in range(0, len(picks), batch_frames):
        chunk = picks[start:start + batch_frames]
        frames = np.asarray(dataset.images[predictions["index"][chunk]])
        maps = predictor(frames).position_prob
        for k, (j, image, position_prob) in enumerate(zip(chunk, frames, maps, strict=True)):
            rank = start + k
            rec.set_time(TIMELINE_RANK, sequence=rank)
            rec.log(f"{side}/image", rr.Image(image))
            truth = (float(predictions["u"][j]), float(predictions["v"][j]))
            guess = (float(predictions["u_hat"][j]), float(predictions["v_hat"][j]))
            rec.log(f"{side}/image/truth", *E.marker(rr, truth, E.TRUTH_COLOR, "true", image.shape[1]))
            rec.log(f"{side}/image/prediction", *E.marker(rr, guess, E.PREDICTION_COLOR, "predicted", image.shape[1]))
            levels = E.heatmap_levels(position_prob, image.shape[0], image.shape[1])
            rec.log(f"{side}/image/position_map", rr.SegmentationImage(levels, opacity=1.0))
            sequence = int(predictions["sequence"][j])
            name = sources[sequence].get("sequence_id", str(sequence)) if sequence < len(sources) else str(sequence)
            rec.log(note, rr.TextDocument(
                f"**rank {rank}**: error **{error[j]:.1f} px**\n\n"
                f"- dataset frame {int(predictions['index'][j])}, sequence {name}\n"
                f"- true ({truth[0]:.1f}, {truth[1]:.1f}), predicted ({guess[0]:.1f}, {guess[1]:.1f})\n"
                f"- LED label {int(predictions['led'][j])}, predicted P(on) {float(predictions['led_prob'][j]):.2f}",
                media_type=rr.MediaType.MARKDOWN))


def _log_histogram(rec, error: np.ndarray) -> None:
    rr = import_rerun()
    top = max(60.0, float(np.percentile(error, 99)))
    edges = np.arange(0.0, top + 2.0, 2.0)
    counts, _ = np.histogram(np.minimum(error, edges[-1] - 1e-9), bins=edges)  # the last bin holds the tail
    rec.log(ERROR_HISTOGRAM, rr.BarChart(counts, abscissa=(edges[:-1] + edges[1:]) / 2), static=True)


def _log_metrics(rec, rows: list[dict]) -> None:
    rr = import_rerun()
    if not rows:
        return
    epochs = np.array([int(row.get("epoch", i)) for i, row in enumerate(rows)], np.int64)
    keys = sorted({k for row in rows for k, v in row.items() if k != "epoch" and isinstance(v, int | float)
                   and not isinstance(v, bool)})
    for key in keys:
        values = np.array([float(row.get(key, np.nan)) if isinstance(row.get(key), int | float) else np.nan
                           for row in rows])
        ok = np.isfinite(values)
        if not ok.any():
            continue
        path = (f"{METRICS_LOSS}/{_LOSS_KEYS[key]}" if key in _LOSS_KEYS else METRICS_LR if key == "lr"
                else f"{METRICS_EXTRA}/{key}")
        rec.log(path, rr.SeriesLines(names=[key]), static=True)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE_EPOCH, sequence=epochs[ok])],
                         columns=rr.Scalars.columns(scalars=values[ok]))


def _log_summary(rec, trained: TrainedModel, run_dir: Path, dataset: DatasetDir, error: np.ndarray,
                 from_file: bool) -> None:
    rr = import_rerun()
    lines = [f"# {run_dir.name}", "", f"model {trained.variant}, {trained.image_size[1]}x{trained.image_size[0]}, "
             f"strategy {trained.config.get('strategy', '?')}; dataset {dataset.path.name} "
             f"({len(dataset.indices('Q'))} test frames)", ""]
    evaluation = read_eval(run_dir)
    if evaluation is not None:
        lines += ["| metric | value |", "|---|---|"]
        for key, value in evaluation.items():
            if isinstance(value, int | float):
                lines.append(f"| {key} | {value:.4g} |")
    else:
        lines.append(f"no {EVAL_FILE}: run `cfkit eval` for the metrics")
    source = PREDICTIONS_FILE if from_file else f"the model, run here (no {PREDICTIONS_FILE})"
    lines += ["", f"Errors from {source}: median {np.median(error):.1f} px, P30 {np.mean(error < 30):.1%}, "
              f"worst {error.max():.1f} px over {len(error)} frames."]
    rec.log(SUMMARY, rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)


def default_output(run_dir: str | Path) -> Path:
    """`RUN.rrd` next to the run directory."""
    path = Path(run_dir).resolve()
    return path.with_name(f"{path.name}.rrd")

