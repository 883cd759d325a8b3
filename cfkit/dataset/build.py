"""`cfkit split`: recordings in, a dataset directory out; and `write_frames`, generated frames in (the synthetic
set `T_s`, multi-drone test sets), a dataset directory out.

The partition is by sequence, never by frame: a fraction of the sequences becomes the test set `Q` (or, with
`test_environment`, every sequence of that room, so the network is tested in a room it never trained in); `T_l`
is `labeled` frames with the target in view drawn from the training sequences; `T_u` is every other
training frame (its position labels are kept, flagged by `split == 1`, so the UB strategy can use them).
Everything derives from the inputs and the seed: same inputs and seed, same dataset.

The directory is written under a temporary name and renamed at the end, so a failed or interrupted split
(or write) never leaves a half-written dataset where a complete one is expected.

Over 400 lines: the split of recordings and the writer of generated frames share the one locked, atomic way
a dataset directory is written; apart, one would import the other's privates.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cfkit import __version__
from cfkit.dataset.format import (
    FORMAT_VERSION,
    IMAGES_FILE,
    LABEL_KEYS,
    LABELS_FILE,
    MANIFEST_FILE,
    SPLIT_CODES,
    TARGET_KEYS,
    TARGETS_FILE,
    NpyFrameWriter,
    coverage_png,
)
from cfkit.dataset.labels import EXCLUDED_BAD_IMAGE, label_frames, read_sequence, sequence_metadata
from cfkit.dataset.recipe import SplitConfig
from cfkit.dataset.splits import split_name
from cfkit.errors import ConfigError, InputError, OutputError, OutputExists
from cfkit.files import exclusive_lock
from cfkit.geometry.camera import CameraCalibration
from cfkit.io.recording_reader import open_recording

log = logging.getLogger(__name__)

# A simulated recording's labels are the motion-capture poses interpolated to each frame's capture time, so
# frames between two 100 Hz samples carry the interpolation error: on sim-mini (2026-12-24) at most 0.18 px at
# p99 in a file, at the recorded 320x320. Beyond this the labelling, the timestamps or the poses are off.
GROUND_TRUTH_P99_PX = 0.25


def find_recordings(inputs: list[str | Path]) -> list[Path]:
    """Recordings named directly or found in directories (sorted, each once).

    Raises:
        InputError: an input does not exist, or nothing was found.
    """
    found: list[Path] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            found += sorted(path.glob("*.mcap"))
        elif path.is_file():
            found.append(path)
        else:
            raise InputError(path, "no such file or directory")
    unique = list(dict.fromkeys(p.resolve() for p in found))
    if not unique:
        raise InputError(Path(inputs[0]) if inputs else Path("."), "no .mcap recordings found")
    return unique


@dataclass
class SplitResult:
    """What `build_dataset` made."""

    path: Path
    manifest: dict
    seconds: float


def build_dataset(
    inputs: list[str | Path],
    config: SplitConfig,
    out: str | Path,
    force: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> SplitResult:
    """Build a dataset directory from recordings.

    Args:
        inputs: recordings or directories of recordings.
        config: the recipe (with command-line overrides applied).
        out: the dataset directory to write.
        force: replace an existing `out`.
        on_progress: called as `(recordings done, recordings total)`.

    Raises:
        InputError: unreadable or unsuitable recordings (missing topics, different image sizes, ...).
        ConfigError: impossible counts (more labelled frames than the training sequences hold, too few
            sequences for a test set).
        OutputExists: `out` exists and `force` is not set.
        OutputError: another process is writing `out`, or it cannot be written.
    """
    started = time.perf_counter()
    out = Path(out)
    with _locked_output(out, force):
        files = find_recordings(inputs)
        if len(files) < 2:
            raise ConfigError(f"need at least 2 recordings to hold sequences out for testing, got {len(files)}")
        if config.train_sequences or config.test_environment is not None:
            metadata = [sequence_metadata(open_recording(path)) for path in files]
            ids = [_sequence_id(path, m) for path, m in zip(files, metadata, strict=True)]
            if config.train_sequences:
                _check_train_sequences(ids, config.train_sequences)
            if config.test_environment is not None:
                _check_test_environment(ids, [m.get("environment", "") for m in metadata], config)
        manifest = _write_atomically(out, lambda tmp: _build(files, config, tmp, on_progress))
    return SplitResult(out, manifest, time.perf_counter() - started)


def write_frames(
    out: str | Path,
    images: np.ndarray,
    labels: dict[str, np.ndarray],
    split: str,
    manifest: dict,
    calibration: CameraCalibration,
    targets: dict[str, np.ndarray] | None = None,
    force: bool = False,
) -> SplitResult:
    """Write generated frames, every one in one split, as a dataset directory (as `build_dataset` writes one:
    under a lock, into a temporary directory renamed at the end).

    Args:
        out: the dataset directory to write.
        images: uint8 `[N, H, W]`.
        labels: per frame, in `cfkit.dataset.format`'s types: `u`, `v`, `visible`, `led`, `exposure`, `distance`,
            `pose`, `sequence`; `split` is set here, and `timestamp` (0: no capture time) and `frame_id` (the
            row) where absent.
        split: the split of every frame (`T_l`, `T_u`, `Q`; `test` for `Q`).
        manifest: the generator's entries: `name`, `description`, `seed`, `sources`, `exposures`, and whatever
            else it records (`synthetic`, `generator`); the counts, image size and calibration are added here.
        calibration: the camera calibration of `images`.
        targets: every target's `u`, `v` and `visible`, `[N, K]` each (`TARGETS_FILE`), for a multi-drone set.
        force: replace an existing `out`.

    Raises:
        ConfigError: an unknown split.
        OutputExists: `out` exists and `force` is not set.
        OutputError: another process is writing `out`, or it cannot be written.
        ValueError: labels or targets missing or of another length than `images`.
    """
    started = time.perf_counter()
    out = Path(out)
    count = len(images)
    arrays = {"timestamp": np.zeros(count, np.int64), "frame_id": np.arange(count, dtype=np.int64), **labels,
              "split": np.full(count, SPLIT_CODES[split_name(split)], np.uint8)}
    missing = [key for key in LABEL_KEYS if key not in arrays]
    if missing or any(len(value) != count for value in arrays.values()):
        raise ValueError(f"labels must hold {', '.join(LABEL_KEYS)} for each of the {count} frames; missing: "
                         f"{', '.join(missing) or 'none'}")
    if targets is not None and (set(targets) != set(TARGET_KEYS)
                                or any(np.shape(value)[:1] != (count,) or np.ndim(value) != 2
                                       for value in targets.values())):
        raise ValueError(f"targets must be {', '.join(TARGET_KEYS)}, each [{count}, K]")

    def write(tmp: Path) -> dict:
        writer = NpyFrameWriter(tmp / IMAGES_FILE, images.shape[1:])
        for image in images:
            writer.append(image)
        writer.close()
        if targets is not None:
            np.savez(tmp / TARGETS_FILE, **targets)
        everything = {"format_version": FORMAT_VERSION, "cfkit_version": __version__, **manifest,
                      "image_size": [calibration.height, calibration.width], "calibration": calibration.to_dict(),
                      "counts": _counts(arrays, list(manifest["exposures"])), "frames": count, "excluded": {},
                      "ground_truth_check": None}
        if targets is not None:
            everything["targets"] = int(np.shape(targets["u"])[1])
        _write_tables(tmp, arrays, everything, calibration)
        return everything

    with _locked_output(out, force):
        result = _write_atomically(out, write)
    return SplitResult(out, result, time.perf_counter() - started)



def write_generated(out: str | Path, frames, split: str, description: str, seed: int,
                    force: bool = False) -> SplitResult:
    """A generated set (`cfkit.sim.synthetic.GeneratedFrames`: `cfkit sim synthetic`, `cfkit sim multi`) written
    by `write_frames`, every frame in `split`, its manifest naming the generator's settings and seed.

    Raises:
        OutputExists, OutputError: as `write_frames`.
    """
    out = Path(out)
    manifest = {"name": out.name, "description": description, "seed": seed, "synthetic": frames.synthetic,
                "generator": frames.settings, "sources": frames.sources, "exposures": list(frames.exposures)}
    return write_frames(out, frames.images, frames.labels, split, manifest, frames.calibration, frames.targets,
                        force)


@contextmanager
def _locked_output(out: Path, force: bool) -> Iterator[None]:
    """Hold the lock of dataset directory `out`, which must not exist unless `force`.

    Raises:
        OutputExists: `out` exists and `force` is not set.
        OutputError: another process is writing `out`.
    """
    if out.exists() and not force:  # before the lock, which writes beside `out` (and again under it, below)
        raise OutputExists(out)
    with exclusive_lock(out):  # a second writer of this dataset fails at once, before touching its files
        if out.exists() and not force:
            raise OutputExists(out)
        yield


def _write_atomically(out: Path, write: Callable[[Path], dict]) -> dict:
    """`write(tmp)` into `out.partial`, renamed to `out` (replacing it) once complete; removed on any failure,
    Ctrl-C included, so that no half-written directory stands where a dataset is expected."""
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        tmp.mkdir(parents=True)
    except OSError as exc:
        raise OutputError(out, exc.strerror or str(exc)) from exc
    try:
        manifest = write(tmp)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def _build(files: list[Path], config: SplitConfig, out: Path, on_progress) -> dict:
    columns: dict[str, list[np.ndarray]] = {k: [] for k in
                                            ("u", "v", "visible", "led", "sequence", "exposure", "distance", "pose",
                                             "timestamp", "frame_id")}
    sources, exclusions, checks = [], {}, []
    exposures: list[str] = []
    calibration = recorded_size = writer = None
    for index, (path, seq) in enumerate(zip(files, _prefetch(read_sequence, files), strict=True)):
        if recorded_size is None:
            recorded_size = seq.image_size
            size = (config.size, config.size) if config.size else recorded_size
            calibration = seq.calibration.scaled(size[1], size[0]) if config.size else seq.calibration
            writer = NpyFrameWriter(out / IMAGES_FILE, size)
        elif seq.image_size != recorded_size:
            raise InputError(path, f"frames are {seq.image_size[1]}x{seq.image_size[0]} but {files[0].name} has "
                                   f"{recorded_size[1]}x{recorded_size[0]}: split recordings of one image size")
        if seq.truncated:
            log.warning("%s is cut off: using its %d frames before the break", path, len(seq.images))
        scaled = seq.calibration.scaled(calibration.width, calibration.height) if config.size else seq.calibration
        labels = label_frames(seq, scaled, config.max_mocap_gap_s, config.led_guard_s, config.visible_range_m)
        keep = np.flatnonzero(labels.keep)
        for i in keep:
            image = seq.images[i]
            if image.shape != (calibration.height, calibration.width):
                image = cv2.resize(image, (calibration.width, calibration.height), interpolation=cv2.INTER_AREA)
            writer.append(image)
        exposure = seq.metadata.get("exposure", "unknown")
        if exposure not in exposures:
            exposures.append(exposure)
        n = len(keep)
        columns["u"].append(labels.u[keep])
        columns["v"].append(labels.v[keep])
        columns["visible"].append(labels.visible[keep])
        columns["led"].append(labels.led[keep])
        columns["sequence"].append(np.full(n, index, np.int32))
        columns["exposure"].append(np.full(n, exposures.index(exposure), np.int8))
        columns["distance"].append(labels.distance[keep])
        columns["pose"].append(labels.pose[keep])
        columns["timestamp"].append(seq.capture_ns[keep])
        columns["frame_id"].append(seq.frame_ids[keep])
        excluded = {reason: count for reason, count in labels.excluded.items() if count}
        if seq.bad_images:
            excluded[EXCLUDED_BAD_IMAGE] = seq.bad_images
        if excluded:
            exclusions[str(path)] = excluded
        if seq.ground_truth:
            checks.append(_check_against_ground_truth(seq, labels, config))
            _warn_if_off(checks[-1])
        sources.append({
            "path": str(path), "sha256": seq.sha256, "sequence": index, "frames": len(seq.images),
            "kept": n, "truncated": seq.truncated, "sequence_id": _sequence_id(path, seq.metadata),
            "exposure": exposure, "led_mode": seq.metadata.get("led_mode", ""),
            "environment": seq.metadata.get("environment", ""), "simulated": seq.metadata.get("simulated") == "true",
        })
        del seq
        if on_progress is not None:
            on_progress(index + 1, len(files))
    writer.close()
    arrays = {k: np.concatenate(v) for k, v in columns.items()}
    arrays["u"] = arrays["u"].astype(np.float32)
    arrays["v"] = arrays["v"].astype(np.float32)
    arrays["distance"] = arrays["distance"].astype(np.float32)
    arrays["pose"] = arrays["pose"].astype(np.float32)
    arrays["split"] = _partition(arrays, sources, config)
    manifest = _manifest(config, sources, exclusions, checks, arrays, calibration, exposures)
    _write_tables(out, arrays, manifest, calibration)
    return manifest


def _write_tables(out: Path, arrays: dict[str, np.ndarray], manifest: dict, calibration) -> None:
    """labels.npz, manifest.json and coverage.png of a dataset directory."""
    np.savez(out / LABELS_FILE, **arrays)
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2))
    coverage_png(arrays, calibration, out / "coverage.png", manifest["name"])


def _prefetch(function, items: list, ahead: int = 2):
    """`map(function, items)` computed `ahead` items in advance on threads: decompression and hashing release
    the GIL, so reading the next recording overlaps labelling this one (without holding all of them in memory)."""
    with ThreadPoolExecutor(max_workers=ahead) as pool:
        pending = [pool.submit(function, item) for item in items[:ahead]]
        for i in range(len(items)):
            result = pending.pop(0).result()
            if i + ahead < len(items):
                pending.append(pool.submit(function, items[i + ahead]))
            yield result


def _sequence_id(path: Path, metadata: dict[str, str]) -> str:
    """A recording's sequence id: its `cfkit.sequence` metadata's, else its file name."""
    return metadata.get("sequence_id", path.stem)


def _check_train_sequences(sequence_ids: list[str], train_sequences: tuple[str, ...]) -> None:
    """Reject pins that no recording has, or that leave no sequence for Q, before any recording is labelled."""
    unknown = sorted(set(train_sequences) - set(sequence_ids))
    if unknown:
        known = ", ".join(sequence_ids[:4]) + (f" and {len(sequence_ids) - 4} more" if len(sequence_ids) > 4 else "")
        raise ConfigError(f"train_sequences names {', '.join(unknown)}, which no recording is (their sequence ids: "
                          f"{known})")
    if set(sequence_ids) <= set(train_sequences):
        raise ConfigError("train_sequences names every recording: none is left for the test set")


def _check_test_environment(sequence_ids: list[str], environments: list[str], config: SplitConfig) -> None:
    """Reject a held-out room that no recording is in, that every recording is in, or that holds a sequence
    `train_sequences` pins to training, before any recording is labelled."""
    room = config.test_environment
    present = sorted({e for e in environments if e})
    if room not in present:
        rooms = f"rooms present: {', '.join(present)}" if present else "none of them records its room"
        raise ConfigError(f"test_environment {room!r} is no room of these recordings ({rooms})")
    if set(present) == {room} and all(environments):
        raise ConfigError(f"every recording is in {room}: none is left to train on with test_environment {room!r}")
    pinned = [s for s, e in zip(sequence_ids, environments, strict=True) if e == room and s in config.train_sequences]
    if pinned:
        raise ConfigError(f"train_sequences pins {', '.join(pinned)} to training, but it is in the held-out room "
                          f"{room}")


def _partition(arrays: dict[str, np.ndarray], sources: list[dict], config: SplitConfig) -> np.ndarray:
    """Split codes per frame: `test_fraction` of the sequences, drawn by the seed from those not named in
    `train_sequences` (checked by `_check_train_sequences`), form Q, or with `test_environment` every sequence of
    that room (checked by `_check_test_environment`); `labeled` frames with the target in view, drawn from the
    rest, form T_l."""
    sequences = len(sources)
    rng = np.random.default_rng(config.seed)
    # The same draw with or without pinned sequences, which are skipped in it: a recipe without them splits
    # as before they existed. A held-out room draws it too, so T_l comes from the same state of the generator.
    order = [s for s in rng.permutation(sequences).tolist() if sources[s]["sequence_id"] not in config.train_sequences]
    if config.test_environment is None:
        test = set(order[:max(1, min(len(order), sequences - 1, round(sequences * config.test_fraction)))])
    else:
        test = {s for s, source in enumerate(sources) if source["environment"] == config.test_environment}
    is_test = np.isin(arrays["sequence"], list(test))
    split = np.where(is_test, SPLIT_CODES["Q"], SPLIT_CODES["T_u"]).astype(np.uint8)
    candidates = np.flatnonzero(~is_test & arrays["visible"])
    if config.labeled > len(candidates):
        raise ConfigError(f"labeled = {config.labeled} but the {sequences - len(test)} training sequences hold only "
                          f"{len(candidates)} frames with the target in view; lower --labeled or add recordings")
    split[rng.choice(candidates, config.labeled, replace=False)] = SPLIT_CODES["T_l"]
    return split


def _check_against_ground_truth(seq, labels, config: SplitConfig) -> dict:
    """Label error against the simulator's own projection (at the recorded resolution) and LED agreement."""
    gt = seq.ground_truth
    errors, led_agree, led_total = [], 0, 0
    calibration = seq.calibration
    recorded = label_frames(seq, calibration, config.max_mocap_gap_s, config.led_guard_s, config.visible_range_m) \
        if config.size else labels
    for i, frame_id in enumerate(seq.frame_ids):
        if int(frame_id) not in gt or not recorded.keep[i]:
            continue
        u, v, visible, led = gt[int(frame_id)]
        if visible and recorded.visible[i]:
            errors.append(float(np.hypot(recorded.u[i] - u, recorded.v[i] - v)))
        if recorded.led[i] != -1:
            led_total += 1
            led_agree += int(recorded.led[i] == led)
    errors = np.array(errors)
    return {
        "path": str(seq.path), "frames": len(errors),
        "median_error_px": float(np.median(errors)) if errors.size else None,
        "p99_error_px": float(np.percentile(errors, 99)) if errors.size else None,
        "led_agreement": led_agree / led_total if led_total else None,
    }


def _warn_if_off(check: dict) -> None:
    """Warn when a file's labels stray from the simulator's ground truth by more than `GROUND_TRUTH_P99_PX`."""
    if check["p99_error_px"] is not None and check["p99_error_px"] > GROUND_TRUTH_P99_PX:
        log.warning("%s: labels differ from the simulator's ground truth by %.3f px at p99 (expected below %g px); "
                    "check the motion-capture rate and the timestamps", Path(check["path"]).name,
                    check["p99_error_px"], GROUND_TRUTH_P99_PX)


def _counts(arrays: dict[str, np.ndarray], exposures: list[str]) -> dict:
    """The manifest's counts per split: frames, in view, per LED state and exposure, and the sequences."""
    split = arrays["split"]
    counts = {}
    for name, code in SPLIT_CODES.items():
        mask = split == code
        counts[name] = {
            "frames": int(mask.sum()),
            "visible": int((mask & arrays["visible"]).sum()),
            "led_on": int((mask & (arrays["led"] == 1)).sum()),
            "led_off": int((mask & (arrays["led"] == 0)).sum()),
            "led_unknown": int((mask & (arrays["led"] == -1)).sum()),
            "by_exposure": {e: int((mask & (arrays["exposure"] == i)).sum()) for i, e in enumerate(exposures)},
            "sequences": sorted({int(s) for s in arrays["sequence"][mask]}),
        }
    return counts


def _manifest(config, sources, exclusions, checks, arrays, calibration, exposures) -> dict:
    check = None
    if checks:
        medians = [c["median_error_px"] for c in checks if c["median_error_px"] is not None]
        p99 = [c["p99_error_px"] for c in checks if c["p99_error_px"] is not None]
        agreement = [c["led_agreement"] for c in checks if c["led_agreement"] is not None]
        check = {"per_file": checks, "median_error_px": float(np.median(medians)) if medians else None,
                 "worst_p99_error_px": float(max(p99)) if p99 else None,
                 "min_led_agreement": float(min(agreement)) if agreement else None}
    return {
        "format_version": FORMAT_VERSION,
        "cfkit_version": __version__,
        "name": config.name,
        "description": config.description,
        "recipe": config.to_dict(),
        "seed": config.seed,
        "image_size": [calibration.height, calibration.width],
        "calibration": calibration.to_dict(),
        "exposures": exposures,
        "sources": sources,
        "counts": _counts(arrays, exposures),
        "frames": len(arrays["split"]),
        "excluded": exclusions,
        "ground_truth_check": check,
    }
