"""The dataset directory contract (written by `cfkit split`, readable with numpy alone).

- `images.npy`: uint8 `[N, H, W]`, opened memory-mapped.
- `labels.npz`: one row per frame: `u`, `v` (float32, px; NaN where the pose is unknown), `visible` (bool),
  `led` (int8: 1 on, 0 off, -1 unknown), `split` (uint8: 0 `T_l`, 1 `T_u`, 2 `Q`), `sequence` (int32, index
  into the manifest's `sources`), `exposure` (int8, index into the manifest's `exposures`), `distance`
  (float32, m), `pose` (float32 `[N, 7]`: the target's position (m) and quaternion `(x, y, z, w)` in the
  camera frame), `timestamp` (int64, capture time, ns), `frame_id` (int64, the camera's frame counter).
- `manifest.json`: format version, recipe, seed, each source file with its sha256, counts per split and
  per exposure / LED state, image size, calibration, what was excluded and why, and (for simulated data)
  how the labels compare with the simulator's ground truth.
- `coverage.png`: where the labelled targets are in the image.
- `targets.npz` (multi-drone sets only, `cfkit sim multi`): every target's `u`, `v` (float32, px) and `visible`
  (bool), each `[N, K]`; the labels above are the first target's. `read_targets` reads it.

A generated set (`cfkit sim synthetic`, `cfkit sim multi`) has one split for all its frames, and its manifest
says `synthetic` (backgrounds that are no room's scene) and holds the `generator`'s settings.
"""

from __future__ import annotations

import os
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cfkit.arrays import load_npy, load_npz
from cfkit.dataset.splits import SPLITS, split_name
from cfkit.errors import ConfigError, InputError
from cfkit.files import read_json
from cfkit.geometry.camera import CameraCalibration
from cfkit.text import plural

FORMAT_VERSION = 1
IMAGES_FILE = "images.npy"
LABELS_FILE = "labels.npz"
MANIFEST_FILE = "manifest.json"
SPLIT_CODES = {name: code for code, name in enumerate(SPLITS)}
LABEL_KEYS = ("u", "v", "visible", "led", "split", "sequence", "exposure", "distance", "pose", "timestamp",
              "frame_id")
TARGETS_FILE = "targets.npz"
TARGET_KEYS = ("u", "v", "visible")


class NpyFrameWriter:
    """Appends uint8 frames to an `.npy` file whose length is only known at the end.

    The header is written with room to spare and rewritten with the final shape on `close()`, so frames
    stream to disk without being held in memory and without a second copy.
    """

    _HEADER_BYTES = 128

    def __init__(self, path: Path, frame_shape: tuple[int, int]):
        self.path = Path(path)
        self.frame_shape = tuple(int(s) for s in frame_shape)
        self.count = 0
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._file.write(self._header(0))

    def _header(self, count: int) -> bytes:
        shape = (count, *self.frame_shape)
        text = f"{{'descr': '|u1', 'fortran_order': False, 'shape': {shape}, }}"
        body = text.ljust(self._HEADER_BYTES - 10 - 1) + "\n"
        return b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body.encode("latin1")

    def append(self, frame: np.ndarray) -> None:
        if frame.shape != self.frame_shape or frame.dtype != np.uint8:
            raise ValueError(f"frame must be uint8 {self.frame_shape}, got {frame.dtype} {frame.shape}")
        self._file.write(np.ascontiguousarray(frame).tobytes())
        self.count += 1

    def close(self) -> None:
        if self._file.closed:
            return
        self._file.seek(0)
        self._file.write(self._header(self.count))
        self._file.close()


@dataclass
class DatasetDir:
    """An opened dataset directory: memory-mapped images, labels in memory, the manifest.

    Attributes:
        path: the directory.
        images: uint8 `[N, H, W]` memory map.
        labels: name -> array (`LABEL_KEYS`).
        manifest: the parsed `manifest.json`.
    """

    path: Path
    images: np.ndarray
    labels: dict[str, np.ndarray]
    manifest: dict

    @property
    def image_size(self) -> tuple[int, int]:
        return self.images.shape[1], self.images.shape[2]

    @property
    def calibration(self) -> CameraCalibration:
        """The camera calibration of the frames as recorded (`InputError` if the manifest's is missing or bad)."""
        try:
            return CameraCalibration.from_dict(self.manifest["calibration"])
        except (KeyError, ConfigError, TypeError, ValueError, OverflowError) as exc:
            raise InputError(self.path / MANIFEST_FILE, f"bad calibration ({_problem(exc)})") from exc

    def indices(self, split: str) -> np.ndarray:
        """Frame indices of `T_l`, `T_u` or `Q` (or `test`, for `Q`).

        Raises:
            ConfigError: an unknown split name.
        """
        return np.flatnonzero(self.labels["split"] == SPLIT_CODES[split_name(split)])

    @property
    def sha256(self) -> str:
        """Hash of the manifest (which holds the hashes of the source recordings): identifies the dataset."""
        import hashlib

        return hashlib.sha256((self.path / MANIFEST_FILE).read_bytes()).hexdigest()


class FrameReader:
    """Chosen frames of a dataset, read batch by batch with positional reads of `images.npy`.

    `reader[i]` is frame `rows[i]` (an index array or slice gives a `[B, H, W]` batch, a copy). What it reads
    is not mapped into the process, so a training run's resident memory does not grow with the dataset (the
    kernel's page cache keeps the file); indexing the memory map would leave every frame read resident. An
    in-memory array (not a memory map) is indexed directly.
    """

    def __init__(self, images: np.ndarray, rows: np.ndarray):
        self.rows = np.asarray(rows, dtype=np.int64)
        self.shape = (len(self.rows), *images.shape[1:])
        self._images = images
        self._fd: int | None = None
        if (isinstance(images, np.memmap) and images.filename is not None and images.flags.c_contiguous
                and hasattr(os, "preadv")):  # not on Windows: there the memory map is indexed
            self._fd = os.open(images.filename, os.O_RDONLY)
            self._offset = int(images.offset)
            self._frame_bytes = int(np.prod(images.shape[1:])) * images.dtype.itemsize
            weakref.finalize(self, os.close, self._fd)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index: slice | np.ndarray) -> np.ndarray:
        rows = self.rows[index]
        if self._fd is None:
            return np.asarray(self._images[rows])
        rows = np.atleast_1d(rows)
        out = np.empty((len(rows), *self.shape[1:]), dtype=self._images.dtype)
        for frame, row in zip(out, rows, strict=True):
            position = self._offset + int(row) * self._frame_bytes
            if os.preadv(self._fd, [frame], position) != self._frame_bytes:
                raise InputError(Path(self._images.filename), f"cut off: frame {row} could not be read whole")
        return out if np.ndim(index) or isinstance(index, slice) else out[0]


def open_dataset(path: str | Path) -> DatasetDir:
    """Open a dataset directory, checking that it is complete and of this format version.

    Raises:
        InputError: missing files, another format version, inconsistent arrays.
    """
    path = Path(path)
    if not path.is_dir():
        raise InputError(path, "not a dataset directory (no such directory)")
    for name in (MANIFEST_FILE, IMAGES_FILE, LABELS_FILE):
        if not (path / name).is_file():
            raise InputError(path, f"not a complete dataset directory: {name} is missing")
    manifest = read_json(path / MANIFEST_FILE, "manifest")
    if not isinstance(manifest, dict):
        raise InputError(path / MANIFEST_FILE, f"corrupt manifest: a JSON object expected, not {_json_kind(manifest)}")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise InputError(path, f"dataset format version {version} but this cfkit reads version {FORMAT_VERSION}; "
                               "re-run cfkit split")
    images = load_npy(path / IMAGES_FILE, mmap=True)
    labels = load_npz(path / LABELS_FILE)
    missing = [k for k in LABEL_KEYS if k not in labels]
    if missing:
        raise InputError(path / LABELS_FILE, f"lacks {', '.join(missing)}")
    if images.ndim != 3 or images.dtype != np.uint8 or any(len(v) != len(images) for v in labels.values()):
        raise InputError(path, f"images.npy ({images.dtype} {images.shape}) and labels.npz do not match")
    return DatasetDir(path, images, labels, manifest)


def read_targets(dataset: DatasetDir) -> dict[str, np.ndarray]:
    """Every target's image point in every frame of a multi-drone set: `u`, `v` (px), `visible`, each `[N, K]`.

    Raises:
        InputError: the dataset has no `targets.npz` (it is not a multi-drone set), or its arrays are missing or of
            another shape.
    """
    path = dataset.path / TARGETS_FILE
    if not path.is_file():
        raise InputError(dataset.path, f"has no {TARGETS_FILE}: not a multi-drone set (make one with cfkit sim multi)")
    targets = load_npz(path)
    missing = [k for k in TARGET_KEYS if k not in targets]
    if missing:
        raise InputError(path, f"lacks {', '.join(missing)}")
    shape = targets["u"].shape
    if len(shape) != 2 or shape[0] != len(dataset.images) or any(targets[k].shape != shape for k in TARGET_KEYS):
        raise InputError(path, f"arrays of shapes {', '.join(str(targets[k].shape) for k in TARGET_KEYS)} do not "
                               f"match the dataset's {len(dataset.images)} frames")
    return {"u": targets["u"].astype(np.float64), "v": targets["v"].astype(np.float64),
            "visible": targets["visible"].astype(bool)}


def coverage_png(labels: dict[str, np.ndarray], calibration: CameraCalibration, path: Path, title: str) -> None:
    """Scatter of the labelled positions per split over the image."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.12, top=0.85, wspace=0.25)
    for ax, (name, code) in zip(axes, SPLIT_CODES.items(), strict=True):
        mask = (labels["split"] == code) & labels["visible"]
        ax.scatter(labels["u"][mask], labels["v"][mask], s=2, alpha=0.4,
                   c=np.where(labels["led"][mask] == 1, "tab:orange", "tab:blue"))
        ax.set_xlim(0, calibration.width)
        ax.set_ylim(calibration.height, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{name}: {int(mask.sum())} frames with the target in view")
        ax.set_xlabel("u [px]")
    axes[0].set_ylabel("v [px]")
    fig.suptitle(f"{title}: labelled target positions (orange: LEDs on, blue: off or unknown)")
    fig.savefig(path, dpi=72)
    plt.close(fig)


def summary_lines(dataset: DatasetDir) -> list[str]:
    """The counts `cfkit split --summary` and `cfkit info DIR` print: what was built, never the recipe's description
    (options and the recordings given may have changed what it says; it stays in manifest.json).

    Raises:
        InputError: the manifest lacks a count or holds one of another shape (a manifest edited by hand).
    """
    try:
        return _summary_lines(dataset.path, dataset.manifest)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(dataset.path / MANIFEST_FILE, f"corrupt manifest ({_problem(exc)})") from exc


def _problem(exc: Exception) -> str:
    """What is wrong with a manifest entry, from the error its reading raised."""
    return f"no {exc.args[0]!r} entry" if isinstance(exc, KeyError) else f"{exc.__class__.__name__}: {exc}"


def _json_kind(value: object) -> str:
    return {list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(type(value), "a number")


def _summary_lines(path: Path, m: dict) -> list[str]:
    lines = [f"{path}: {m['name']} (format {m['format_version']}), {m['frames']} frames of "
             f"{m['image_size'][1]}x{m['image_size'][0]}, {plural(len(m['sources']), 'sequence')}, seed {m['seed']}"]
    if m.get("recipe", {}).get("test_environment"):
        lines.append(f"  Q holds every sequence of the room {m['recipe']['test_environment']} (held out of training)")
    if "generator" in m:
        backgrounds = "synthetic backgrounds" if m.get("synthetic") else "the simulated rooms"
        targets = f", {m['targets']} targets a frame ({TARGETS_FILE})" if "targets" in m else ""
        lines.append(f"  generated by {m['generator']['command']} over {backgrounds}{targets}")
    for name, c in m["counts"].items():
        exposures = ", ".join(f"{k} {v}" for k, v in c["by_exposure"].items())
        lines.append(f"  {name:4s} {c['frames']:6d} frames ({c['visible']} with the target in view) in "
                     f"{plural(len(c['sequences']), 'sequence')}; LEDs on {c['led_on']}, off {c['led_off']}, unknown "
                     f"{c['led_unknown']}; exposure {exposures}")
    excluded = sum(sum(v.values()) for v in m["excluded"].values())
    lines.append(f"  excluded {excluded} frames" + (
        ": " + "; ".join(f"{Path(k).name}: " + ", ".join(f"{n} {r}" for r, n in v.items())
                        for k, v in m["excluded"].items()) if excluded else ""))
    check = m.get("ground_truth_check")
    if check and check["median_error_px"] is not None:
        agreement = check["min_led_agreement"]  # the worst sequence's; floored: 99.996% is not "100.00%"
        leds = "all agree" if agreement >= 1 else f"agree on at least {int(agreement * 1e4) / 100:.2f}%"
        lines.append(f"  labels vs simulator ground truth: median {check['median_error_px']:.3f} px, worst p99 "
                     f"{check['worst_p99_error_px']:.3f} px, LED states {leds}")
    return lines
