"""Data gauges of how readable the LED state is from pixels alone, without a trained network.

The predictor is a fixed 5x5 top-hat filter: each pixel minus the maximum of the 16 pixels of the ring around
it in its 5x5 window (zero where the pixel is no brighter than its ring), so a bright dot one to three pixels
wide gives a high response and flat or smoothly shaded areas none. Its maximum is the score:

- `whole_image_auc`: the maximum over the whole image. If this alone tells a lit LED from an unlit one, the
  LED state can be read without finding the drone, and a pretext task on it teaches nothing about where the
  drone is. Target: at most 0.70 (the real paper's networks reach 74 % LED AUC after training).
- `local_auc`: the maximum within a disk around the true target point. A lit LED must still show on the
  drone itself. Target: at least 0.85.

The disk's radius is `max(8 px * width / 320, fx * half_span / distance + 2 px)`, with `fx` the calibration's
focal length scaled to the image width and `half_span` the Crazyflie 2.1's horizontal half-span to its
propeller tips (`HALF_SPAN_M`: half the 92 mm motor diagonal plus a 45 mm propeller's radius). 8 px at 320 px
alone would be 2.4 px at 96 px, smaller than the drone, whose LEDs sit at the arm tips 10-20 px from its centre
at 0.15-0.6 m; the 2 px cover the glow's spread.

Both are computed on the frames of a split with a known LED state (`led` 0 or 1) and the target visible.
`cfkit split` and `cfkit info DATASET` print them for `Q` (`gauge_line`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cfkit.dataset.format import DatasetDir, FrameReader, open_dataset
from cfkit.learn.metrics import roc_auc

HALF_SPAN_M = 0.092 / 2 + 0.045 / 2  # the Crazyflie 2.1 from its centre to a propeller tip, m
WHOLE_IMAGE_AUC_MAX = 0.70
LOCAL_AUC_MIN = 0.85

_RING = np.ones((5, 5), np.uint8)
_RING[1:4, 1:4] = 0


@dataclass(frozen=True)
class LedGauges:
    """LED readability of one split.

    Attributes:
        split: the split measured.
        frames: frames with a known LED state and the target visible.
        lit: how many of them have the LEDs on.
        whole_image_auc: ROC AUC of the whole-image top-hat maximum for LED on vs off.
        local_auc: the same, the maximum taken only near the true target point.
    """

    split: str
    frames: int
    lit: int
    whole_image_auc: float
    local_auc: float

    @property
    def passed(self) -> bool:
        """Both gauges meet their targets."""
        return self.whole_image_auc <= WHOLE_IMAGE_AUC_MAX and self.local_auc >= LOCAL_AUC_MIN


def top_hat(image: np.ndarray) -> np.ndarray:
    """5x5 top-hat response of a 2D image: each pixel minus the maximum of its 16-pixel ring, at least 0."""
    image = np.asarray(image, np.float32)
    ring_max = cv2.dilate(image, _RING, borderType=cv2.BORDER_REPLICATE)
    return np.maximum(image - ring_max, 0.0)


def top_hat_score(image: np.ndarray, centre: tuple[float, float] | None = None, radius: float = np.inf) -> float:
    """Maximum top-hat response over the image, or over the pixels within `radius` of `centre` = (u, v)."""
    response = top_hat(image)
    if centre is None:
        return float(response.max())
    h, w = response.shape
    vv, uu = np.ogrid[:h, :w]
    inside = (uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 <= radius**2
    return float(response[inside].max()) if inside.any() else 0.0


def neighbourhood_radius_px(width: int, fx_px: float, distance_m: float) -> float:
    """Radius of the local gauge's disk: the drone's projected half-span plus 2 px, at least 8 px at 320 px."""
    return max(8.0 * width / 320.0, fx_px * HALF_SPAN_M / max(distance_m, 1e-3) + 2.0)


def led_gauges(dataset: DatasetDir | str | Path, split: str = "Q") -> LedGauges:
    """Whole-image and local top-hat AUC of the LED state on one split of a dataset directory."""
    if not isinstance(dataset, DatasetDir):
        dataset = open_dataset(dataset)
    labels = dataset.labels
    rows = dataset.indices(split)
    rows = rows[(labels["led"][rows] >= 0) & labels["visible"][rows] & np.isfinite(labels["u"][rows])]
    calibration = dataset.calibration
    fx = calibration.fx * dataset.images.shape[2] / calibration.width
    return frame_gauges(FrameReader(dataset.images, rows), labels["u"][rows], labels["v"][rows],
                        labels["distance"][rows], labels["led"][rows] == 1, fx, split)


def frame_gauges(images: np.ndarray | FrameReader, u: np.ndarray, v: np.ndarray, distance_m: np.ndarray,
                 lit: np.ndarray, fx_px: float, split: str = "frames") -> LedGauges:
    """The gauges of frames `[N, H, W]` with the target visible at `(u, v)`, `distance_m` away, LEDs `lit` or not.

    `fx_px` is the focal length at the frames' width; `split` only names the result.
    """
    width = images.shape[2]
    whole, local = np.empty(len(images)), np.empty(len(images))
    for i, image in enumerate(images):
        radius = neighbourhood_radius_px(width, fx_px, float(distance_m[i]))
        whole[i] = top_hat_score(image)
        local[i] = top_hat_score(image, (float(u[i]), float(v[i])), radius)
    lit = np.asarray(lit, bool)
    return LedGauges(split, len(images), int(lit.sum()), roc_auc(lit, whole), roc_auc(lit, local))


def verdict(ok: bool) -> str:
    """`pass` or `FAIL`, as the gauges and the realism benchmark print a target."""
    return "pass" if ok else "FAIL"


def describe_gauges(g: LedGauges) -> str:
    """Both gauges against their targets, in one line."""
    if not (np.isfinite(g.whole_image_auc) and np.isfinite(g.local_auc)):
        return f"LED gauges on {g.split}: n/a ({g.frames} frames with a known LED state, {g.lit} lit: needs both)"
    return (f"LED gauges on {g.split} ({g.frames} frames): whole-image top-hat AUC {g.whole_image_auc:.3f} (at most "
            f"{WHOLE_IMAGE_AUC_MAX:.2f}: {verdict(g.whole_image_auc <= WHOLE_IMAGE_AUC_MAX)}), on the drone "
            f"{g.local_auc:.3f} (at least {LOCAL_AUC_MIN:.2f}: {verdict(g.local_auc >= LOCAL_AUC_MIN)})")


def gauge_line(dataset: DatasetDir, split: str = "Q") -> str:
    """The gauges of a split as `cfkit split` and `cfkit info` print them (indented under the counts)."""
    return "  " + describe_gauges(led_gauges(dataset, split))
