"""`cfkit viz dataset`: a dataset directory in Rerun, frame by frame, with its statistics.

Layout:

```
/dataset/frame                 Image per frame (timelines `index`: dataset row, `capture_time`)
/dataset/frame/label           Points2D: the label position (empty when the target is not in view), coloured by split
/dataset/series/led            Scalars: LED label (1 on, 0 off, -1 unknown)
/dataset/series/split          Scalars: 0 T_l, 1 T_u, 2 Q
/dataset/series/exposure       Scalars: exposure index (manifest `exposures`)
/dataset/series/sequence       Scalars: sequence index (manifest `sources`)
/dataset/series/distance       Scalars: camera to target, m
/dataset/sequences             TextLog: one entry where each sequence starts (click to jump)
/stats/positions               Points2D (static): every label position, class id = split
/stats/histogram/*             BarChart (static): u, v, distance, LED, exposure, split counts
/stats/summary                 TextDocument (static): the manifest's counts
```

Frames are read from the memory-mapped `images.npy` one at a time, so memory does not grow with the set.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cfkit.dataset.format import SPLIT_CODES, DatasetDir, open_dataset, summary_lines
from cfkit.dataset.splits import split_name
from cfkit.viz import import_rerun

TIMELINE_INDEX = "index"
TIMELINE_TIME = "capture_time"
FRAME = "/dataset/frame"
LABEL = f"{FRAME}/label"
SERIES = "/dataset/series"
SEQUENCES = "/dataset/sequences"
SCATTER = "/stats/positions"
HISTOGRAMS = "/stats/histogram"
SUMMARY = "/stats/summary"
HISTOGRAM_TITLES = (("u", "u [px]"), ("v", "v [px]"), ("distance", "distance [m]"), ("led", "LED label"),
                    ("exposure", "exposure"), ("split", "split"))
SPLIT_COLORS = {"T_l": (40, 230, 40), "T_u": (70, 130, 255), "Q": (255, 150, 0)}
SPLIT_NAMES = {code: name for name, code in SPLIT_CODES.items()}


@dataclass
class DatasetStats:
    """What was logged."""

    path: Path
    frames: int
    seconds: float


def _split_context(rr):
    return rr.AnnotationContext([rr.AnnotationInfo(code, name, SPLIT_COLORS[name])
                                 for name, code in SPLIT_CODES.items()])


def _histogram(values: np.ndarray, bins: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Counts and bin centres of the finite values."""
    values = values[np.isfinite(values)]
    counts, edges = np.histogram(values, bins=bins)
    return counts, (edges[:-1] + edges[1:]) / 2


def log_dataset(
    path: str | Path,
    rec,
    split: str | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> DatasetStats:
    """Log a dataset directory (all frames, or those of one split) to a Rerun stream.

    Raises:
        InputError: not a complete dataset directory.
        ConfigError: an unknown split name.
    """
    started = time.perf_counter()
    split = split_name(split) if split is not None else None
    dataset = open_dataset(path)
    rows = dataset.indices(split) if split is not None else np.arange(len(dataset.images))
    rr = import_rerun()
    _log_statistics(rec, dataset, rows)
    rec.log(FRAME, _split_context(rr), static=True)
    for name, color in (("led", (250, 200, 0)), ("split", (200, 200, 200)), ("exposure", (160, 100, 255)),
                        ("sequence", (120, 220, 220)), ("distance", (255, 110, 110))):
        rec.log(f"{SERIES}/{name}", rr.SeriesLines(colors=[color], names=[name], interpolation_mode="StepAfter"),
                static=True)
    labels = dataset.labels
    sources = dataset.manifest.get("sources", [])
    exposures = dataset.manifest.get("exposures", [])
    previous_sequence = None
    for done, i in enumerate(rows):
        i = int(i)
        rec.set_time(TIMELINE_INDEX, sequence=i)
        rec.set_time(TIMELINE_TIME, timestamp=np.datetime64(int(labels["timestamp"][i]), "ns"))
        sequence = int(labels["sequence"][i])
        code = int(labels["split"][i])
        if sequence != previous_sequence:
            source = sources[sequence] if sequence < len(sources) else {}
            rec.log(SEQUENCES, rr.TextLog(
                f"sequence {sequence}: {source.get('sequence_id', '?')} ({source.get('environment', '') or 'lab'}, "
                f"exposure {source.get('exposure', '?')}, split {SPLIT_NAMES.get(code, '?')})", level="INFO"))
            previous_sequence = sequence
        rec.log(FRAME, rr.Image(np.asarray(dataset.images[i])))
        if labels["visible"][i] and np.isfinite(labels["u"][i]):
            exposure = int(labels["exposure"][i])
            exposure_name = exposures[exposure] if exposure < len(exposures) else exposure
            text = (f"{SPLIT_NAMES.get(code, '?')} led={int(labels['led'][i])} "
                    f"d={float(labels['distance'][i]):.2f}m exposure={exposure_name}")
            uv = [float(labels["u"][i]), float(labels["v"][i])]
            half = max(6.0, 0.035 * dataset.image_size[1])
            rec.log(LABEL, rr.Points2D([uv], class_ids=[code], radii=[1.5], labels=[text], show_labels=False),
                    rr.Boxes2D(centers=[uv], half_sizes=[[half, half]], class_ids=[code], radii=[0.75]))
        else:
            rec.log(LABEL, rr.Points2D(np.zeros((0, 2))),
                    rr.Boxes2D(centers=np.zeros((0, 2)), half_sizes=np.zeros((0, 2))))
        rec.log(f"{SERIES}/led", rr.Scalars(float(labels["led"][i])))
        rec.log(f"{SERIES}/split", rr.Scalars(float(code)))
        rec.log(f"{SERIES}/exposure", rr.Scalars(float(labels["exposure"][i])))
        rec.log(f"{SERIES}/sequence", rr.Scalars(float(sequence)))
        rec.log(f"{SERIES}/distance", rr.Scalars(float(labels["distance"][i])))
        if on_progress is not None and (done + 1) % 64 == 0:
            on_progress(done + 1, len(rows))
    return DatasetStats(dataset.path, len(rows), time.perf_counter() - started)


def _log_statistics(rec, dataset: DatasetDir, rows: np.ndarray) -> None:
    rr = import_rerun()
    labels = {k: v[rows] for k, v in dataset.labels.items()}
    height, width = dataset.image_size
    visible = labels["visible"] & np.isfinite(labels["u"])
    rec.log(SCATTER, _split_context(rr), static=True)
    rec.log(SCATTER, rr.Points2D(np.column_stack([labels["u"][visible], labels["v"][visible]]),
                                 class_ids=labels["split"][visible].astype(np.uint16), radii=[1.5]), static=True)
    # The image outline, so the scatter is seen against the frame it lives in.
    rec.log(f"{SCATTER}/frame", rr.Boxes2D(mins=[[-0.5, -0.5]], sizes=[[width, height]], colors=[(128, 128, 128)]),
            static=True)
    histograms = {
        "u": _histogram(labels["u"][visible], np.linspace(-0.5, width - 0.5, 33)),
        "v": _histogram(labels["v"][visible], np.linspace(-0.5, height - 0.5, 33)),
        "distance": _histogram(labels["distance"][visible], 30),
        "led": _histogram(labels["led"].astype(float), np.array([-1.5, -0.5, 0.5, 1.5])),
        "exposure": _histogram(labels["exposure"].astype(float),
                               np.arange(max(len(dataset.manifest.get("exposures", [])), 1) + 1) - 0.5),
        "split": _histogram(labels["split"].astype(float), np.arange(len(SPLIT_CODES) + 1) - 0.5),
    }
    for name, (counts, centres) in histograms.items():
        rec.log(f"{HISTOGRAMS}/{name}", rr.BarChart(counts, abscissa=centres), static=True)
    text = "\n".join(["```", *summary_lines(dataset), "```"])
    rec.log(SUMMARY, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def default_output(path: str | Path, split: str | None = None) -> Path:
    """`DIR.rrd` (or `DIR-SPLIT.rrd`) next to the dataset directory."""
    path = Path(path).resolve()
    return path.with_name(f"{path.name}{'-' + split if split else ''}.rrd")
