"""Target maps and the two loss terms of the paper (section III).

- Target map q: a disk of radius 4 px with a soft edge around the target point, at input resolution (whatever
  the image size: the output cells are 8 x 8 input pixels at any size), averaged down to the output grid (so
  an output cell holds the fraction of its pixels the disk covers, up to about 0.8).
- `L_task` = mean over cells of (sigmoid(q_logits) - q)^2, summed over the position-labelled samples of the
  batch.
- `L_pretext` = BCE(mean over cells of sigmoid(l_logits), l), summed over the samples whose LED state is
  known (the reference code applied cross-entropy to probabilities; this is the binary cross-entropy of the
  mean probability the paper describes).
- Each term is normalised by its own count. The paper normalises by the size of the set the term operates on
  (`|T_l|`, `|T_l u T_u|`); its mini-batch estimate divides each sum by the count a batch holds on average
  (batch size times the set's share of the training frames), which `train` passes as `task_count` and
  `pretext_count`. Dividing by the batch's actual count instead (the default, for a batch on its own) gives a
  batch with two labelled frames the weight of one with twenty: a noisier task gradient for LED-P, whose
  batches hold few labelled frames.
- `L = (1 - lambda) L_task + lambda L_pretext`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from cfkit.learn.model import STRIDE

DISK_RADIUS_PX = 4.0
DISK_EDGE_PX = 1.0  # softness of the edge (tanh scale), px at input resolution


def disk(distance_px: torch.Tensor) -> torch.Tensor:
    """The soft disk's value at a distance from its centre (px)."""
    return 0.5 * (1.0 - torch.tanh((distance_px - DISK_RADIUS_PX) / DISK_EDGE_PX))


_LUT_STEP_PX = 0.125
_LUT_REACH_PX = 16.0


@functools.lru_cache(maxsize=4)
def _cell_coverage_table(stride: int) -> torch.Tensor:
    """Mean disk value over one output cell's `stride x stride` pixels, as a function of the offset of the
    disk centre from the cell centre, tabulated every 1/8 px over +-16 px: shape `[1, 1, n, n]`."""
    offsets = torch.arange(-_LUT_REACH_PX, _LUT_REACH_PX + _LUT_STEP_PX / 2, _LUT_STEP_PX)
    pixels = torch.arange(stride, dtype=torch.float64) - (stride - 1) / 2
    dx = offsets[:, None] - pixels[None, :]  # [n, stride]: pixel x minus disk centre x, per offset
    r = torch.sqrt(dx[None, :, None, :] ** 2 + dx[:, None, :, None] ** 2)  # [n_y, n_x, stride_y, stride_x]
    return disk(r).mean(dim=(2, 3)).float()[None, None]


def target_maps(u: torch.Tensor, v: torch.Tensor, height: int, width: int, stride: int = STRIDE) -> torch.Tensor:
    """Ground-truth position maps `[B, height/stride, width/stride]` for target points `(u, v)` (px).

    Each cell holds the mean of the soft disk over its pixels, read from a precomputed table of the cell's
    offset from the disk centre (exact to the table's 1/8 px step; computing the disk at input resolution
    and pooling costs more than the network's forward pass). A NaN point gives an all-zero map.
    """
    h, w = height // stride, width // stride
    table = _cell_coverage_table(stride)
    cu = torch.arange(w, dtype=torch.float32) * stride + (stride - 1) / 2
    cv = torch.arange(h, dtype=torch.float32) * stride + (stride - 1) / 2
    # Offset of the disk centre from each cell centre, normalised to the table's [-1, 1] (align_corners=True).
    gx = ((u.float()[:, None] - cu[None, :]) / _LUT_REACH_PX)[:, None, :].expand(-1, h, -1)
    gy = ((v.float()[:, None] - cv[None, :]) / _LUT_REACH_PX)[:, :, None].expand(-1, -1, w)
    grid = torch.stack([gx, gy], dim=-1)
    maps = F.grid_sample(table.expand(len(u), -1, -1, -1), torch.nan_to_num(grid, nan=10.0), mode="bilinear",
                         padding_mode="zeros", align_corners=True)[:, 0]
    return maps


@dataclass
class LossTerms:
    """The loss of one batch and its parts (floats for logging, `total` with its graph)."""

    total: torch.Tensor
    task: float
    pretext: float
    labelled: int
    led_known: int


def losses(
    logits: torch.Tensor,
    targets: torch.Tensor,
    labelled: torch.Tensor,
    led: torch.Tensor,
    lam: float,
    task_count: float | None = None,
    pretext_count: float | None = None,
) -> LossTerms:
    """The paper's loss on a batch.

    Args:
        logits: model output `[B, 2, h, w]` (channel 0 position, channel 1 LED).
        targets: position target maps `[B, h, w]`.
        labelled: `[B]` bool, the sample's position label may be used (T_l, or everything for UB).
        led: `[B]` LED labels (1 on, 0 off, -1 unknown).
        lam: the pretext weight lambda (0: the task loss alone).
        task_count: divide the task sum by this (the labelled frames a batch holds on average); default: the
            batch's own count.
        pretext_count: the same for the pretext sum (frames with a known LED state).
    """
    logits = logits.float()
    position = torch.sigmoid(logits[:, 0])
    n_labelled = int(labelled.sum())
    if n_labelled:
        per_sample = ((position - targets) ** 2).mean(dim=(1, 2))
        task = per_sample[labelled].sum() / (task_count or n_labelled)
    else:
        task = logits.sum() * 0.0
    known = led >= 0
    n_known = int(known.sum()) if lam > 0 else 0
    if n_known:
        probability = torch.sigmoid(logits[:, 1]).mean(dim=(1, 2)).clamp(1e-6, 1 - 1e-6)
        pretext = F.binary_cross_entropy(probability[known], led[known].float(), reduction="sum") / (
            pretext_count or n_known)
    else:
        pretext = logits.sum() * 0.0
    total = (1.0 - lam) * task + lam * pretext
    return LossTerms(total, float(task.detach()), float(pretext.detach()), n_labelled, n_known)
