"""Target maps and the two loss terms of the paper (section III).

- Target map q: a disk of radius 4 px with a soft edge around the target point, at input resolution (whatever
  the image size: the output cells are 8 x 8 input pixels at any size), averaged down to the output grid (so
  an output cell holds the fraction of its pixels the disk covers, up to about 0.8).
- `L_task` = mean over cells of (sigmoid(q_logits) - q)^2, over the position-labelled samples of the batch,
  normalised by their count.
- `L_pretext` = BCE(mean over cells of sigmoid(l_logits), l), over the samples whose LED state is known,
  normalised by their count (the reference code applied cross-entropy to probabilities; this is the
  binary cross-entropy of the mean probability the paper describes).
- `L = (1 - lambda) L_task + lambda L_pretext`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from cfkit.learn.model import STRIDE

DISK_RADIUS_PX = 4.0
DISK_EDGE_PX = 1.0  # softness of the edge (tanh scale), px at input resolution


def target_maps(u: torch.Tensor, v: torch.Tensor, height: int, width: int, stride: int = STRIDE) -> torch.Tensor:
    """Ground-truth position maps `[B, height/stride, width/stride]` for target points `(u, v)` (px).

    A NaN point (target position unknown or absent) gives an all-zero map.
    """
    radius = DISK_RADIUS_PX
    ys = torch.arange(height, dtype=torch.float32)
    xs = torch.arange(width, dtype=torch.float32)
    du = (xs[None, None, :] - u[:, None, None].float()) ** 2
    dv = (ys[None, :, None] - v[:, None, None].float()) ** 2
    distance = torch.sqrt(du + dv)
    disk = 0.5 * (1.0 - torch.tanh((distance - radius) / DISK_EDGE_PX))
    disk = torch.nan_to_num(disk, nan=0.0)
    return F.avg_pool2d(disk[:, None], stride)[:, 0]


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
) -> LossTerms:
    """The paper's loss on a batch.

    Args:
        logits: model output `[B, 2, h, w]` (channel 0 position, channel 1 LED).
        targets: position target maps `[B, h, w]`.
        labelled: `[B]` bool, the sample's position label may be used (T_l, or everything for UB).
        led: `[B]` LED labels (1 on, 0 off, -1 unknown).
        lam: the pretext weight lambda (0: the task loss alone).
    """
    logits = logits.float()
    position = torch.sigmoid(logits[:, 0])
    n_labelled = int(labelled.sum())
    if n_labelled:
        per_sample = ((position - targets) ** 2).mean(dim=(1, 2))
        task = per_sample[labelled].sum() / n_labelled
    else:
        task = logits.sum() * 0.0
    known = led >= 0
    n_known = int(known.sum()) if lam > 0 else 0
    if n_known:
        probability = torch.sigmoid(logits[:, 1]).mean(dim=(1, 2)).clamp(1e-6, 1 - 1e-6)
        pretext = F.binary_cross_entropy(probability[known], led[known].float(), reduction="sum") / n_known
    else:
        pretext = logits.sum() * 0.0
    total = (1.0 - lam) * task + lam * pretext
    return LossTerms(total, float(task.detach()), float(pretext.detach()), n_labelled, n_known)
