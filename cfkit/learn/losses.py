"""Target maps and the two loss terms of the paper (section III), in cfkit's form and in the reference code's.

- Target map q: a soft disk around the target point at input resolution (whatever the image size: the output
  cells are 8 x 8 input pixels at any size), averaged down to the output grid, so an output cell holds the mean
  of the disk over its pixels. `TARGET_PROFILES`: `disk` (cfkit's: radius 4 px, 1 px edge, up to about 0.8 a
  cell) and `reference` (the public reference code's `(1 - tanh((d - 5) * 0.2)) / 2`: radius 5 px with tails
  to about 15 px).
- `L_task` = mean over cells of (sigmoid(q_logits) - q)^2, summed over the position-labelled samples of the
  batch.
- `L_pretext`, summed over the samples whose LED state is known, on the mean LED probability p of the map
  (`PRETEXT_LOSSES`): `bce` (cfkit's: the binary cross-entropy of p that the paper describes) or `ce-prob`
  (the reference code's `F.cross_entropy` applied to the probabilities `[1 - p, p]` as if they were logits:
  bounded between 0.31 and 1.31, nearly linear in p, half the BCE's gradient at p = 0.5).
- Each term is normalised by its own count. The paper normalises by the size of the set the term operates on
  (`|T_l|`, `|T_l u T_u|`); its mini-batch estimate divides each sum by the count a batch holds on average
  (batch size times the set's share of the training frames), which `train` passes as `task_count` and
  `pretext_count` (the reference code's `frac_pos`, `frac_led`). Dividing by the batch's actual count instead
  (the default, for a batch on its own) gives a batch with two labelled frames the weight of one with twenty.
- `L = (1 - lambda) L_task + lambda L_pretext`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from cfkit.learn.model import STRIDE


@dataclass(frozen=True)
class TargetProfile:
    """A radial target `(1 - tanh((d - radius) / edge)) / 2` of the distance d (px) from the target point.

    Attributes:
        radius_px: where the profile is 0.5.
        edge_px: tanh scale of the edge.
    """

    radius_px: float
    edge_px: float

    def __call__(self, distance_px: torch.Tensor) -> torch.Tensor:
        return 0.5 * (1.0 - torch.tanh((distance_px - self.radius_px) / self.edge_px))

    @property
    def reach_px(self) -> float:
        """Beyond this distance the profile is below 1e-4 of its peak: the extent of the lookup table."""
        return self.radius_px + 5.0 * self.edge_px


TARGET_PROFILES = {"disk": TargetProfile(4.0, 1.0), "reference": TargetProfile(5.0, 5.0)}
PRETEXT_LOSSES = ("bce", "ce-prob")
_LUT_STEP_PX = 0.125


@functools.lru_cache(maxsize=8)
def _cell_coverage_table(stride: int, profile: TargetProfile) -> tuple[torch.Tensor, float]:
    """Mean profile value over one output cell's `stride x stride` pixels, as a function of the offset of the
    target point from the cell centre, tabulated every 1/8 px over +-reach: (`[1, 1, n, n]`, reach in px)."""
    reach = float(np.ceil(profile.reach_px + stride / 2))
    steps_per_px = round(1 / _LUT_STEP_PX)
    n = 2 * round(reach * steps_per_px) + 1
    pad = (stride - 1) * steps_per_px // 2  # half a cell's pixel spread, in table steps
    grid = (torch.arange(n + 2 * pad, dtype=torch.float64) - (n - 1) / 2 - pad) * _LUT_STEP_PX
    value = profile(torch.sqrt(grid[:, None] ** 2 + grid[None, :] ** 2))
    # The cell mean is the profile summed over the cell's pixel centres, 1 px (steps_per_px table steps) apart.
    shifts = [pad + (k - (stride - 1) / 2) * steps_per_px for k in range(stride)]
    table = sum(value[round(sy):round(sy) + n, round(sx):round(sx) + n] for sy in shifts for sx in shifts)
    return (table / stride**2).float()[None, None], reach


def target_maps(u: torch.Tensor, v: torch.Tensor, height: int, width: int, stride: int = STRIDE,
                profile: str = "disk") -> torch.Tensor:
    """Ground-truth position maps `[B, height/stride, width/stride]` for target points `(u, v)` (px).

    Each cell holds the mean of the target profile (a key of `TARGET_PROFILES`) over its pixels, read from a
    precomputed table of the cell's offset from the target point (exact to the table's 1/8 px step; computing
    the profile at input resolution and pooling costs more than the network's forward pass). A NaN point
    gives an all-zero map.
    """
    h, w = height // stride, width // stride
    table, reach = _cell_coverage_table(stride, TARGET_PROFILES[profile])
    cu = torch.arange(w, dtype=torch.float32) * stride + (stride - 1) / 2
    cv = torch.arange(h, dtype=torch.float32) * stride + (stride - 1) / 2
    # Offset of the target point from each cell centre, normalised to the table's [-1, 1] (align_corners=True).
    gx = ((u.float()[:, None] - cu[None, :]) / reach)[:, None, :].expand(-1, h, -1)
    gy = ((v.float()[:, None] - cv[None, :]) / reach)[:, :, None].expand(-1, -1, w)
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
    pretext_loss: str = "bce",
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
        pretext_loss: `bce` or `ce-prob` (`PRETEXT_LOSSES`).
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
        probability = torch.sigmoid(logits[:, 1]).mean(dim=(1, 2))
        if pretext_loss == "bce":
            per_sample = F.binary_cross_entropy(probability[known].clamp(1e-6, 1 - 1e-6), led[known].float(),
                                                reduction="none")
        else:
            two_class = torch.stack([1.0 - probability[known], probability[known]], dim=1)
            per_sample = F.cross_entropy(two_class, led[known], reduction="none")
        pretext = per_sample.sum() / (pretext_count or n_known)
    else:
        pretext = logits.sum() * 0.0
    total = (1.0 - lam) * task + lam * pretext
    return LossTerms(total, float(task.detach()), float(pretext.detach()), n_labelled, n_known)


def position_prior(height: int, width: int) -> float:
    """Mean cell value of a target map: one disk's mass spread over the output grid."""
    one = target_maps(torch.tensor([width / 2]), torch.tensor([height / 2]), height, width)
    return float(one.sum()) / one[0].numel()
