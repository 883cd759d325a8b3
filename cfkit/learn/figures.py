"""The figure each training epoch logs: a few fixed training frames over the network's position maps for them."""

from __future__ import annotations

import numpy as np
import torch

from cfkit.learn.model import STRIDE
from cfkit.learn.networks import point_to_pixels, predicts_points
from cfkit.learn.training_data import TrainingData

FIGURE_FRAMES = 4  # the labelled training frames whose position maps each epoch's figure shows


def figure_frames(data: TrainingData) -> torch.Tensor:
    """`FIGURE_FRAMES` labelled frames with the drone in view (any frames where none is), spread over the set:
    neighbouring rows are neighbouring frames of one sequence."""
    shown = np.flatnonzero(data.labelled.numpy() & np.isfinite(data.u.numpy()))
    shown = shown if len(shown) else np.arange(len(data.images))
    picked = shown[np.unique(np.linspace(0, len(shown) - 1, FIGURE_FRAMES).astype(int))]
    return data.images[torch.from_numpy(picked)]


def position_figure(model: torch.nn.Module, frames: torch.Tensor, device: torch.device,
                    memory_format: torch.memory_format = torch.contiguous_format) -> np.ndarray:
    """`frames` side by side (top) over the model's position maps for them (sigmoid, a block of pixels per output
    cell, each map stretched from its minimum to its maximum: early maps are nearly flat), uint8 `[2H, kW]`.

    The network runs in eval mode without gradients, so the training's numbers and generators are untouched; a
    point network (Frontnet) gets a bright cell at its predicted point instead of a map.
    """
    model.eval()
    with torch.inference_mode():
        x = frames.float().div(255.0)[:, None].to(device).contiguous(memory_format=memory_format)
        out = model(x).float()
    model.train()
    images = frames.numpy()
    height, width = images.shape[1:]
    if predicts_points(model):
        maps = torch.zeros(len(images), height // STRIDE, width // STRIDE)
        uv = point_to_pixels(out.cpu(), height, width).div(STRIDE).floor().long()
        for i, (col, row) in enumerate(uv.tolist()):
            if 0 <= row < maps.shape[1] and 0 <= col < maps.shape[2]:
                maps[i, row, col] = 1.0
    else:
        maps = torch.sigmoid(out[:, 0]).cpu()
    cell = height // maps.shape[1]
    low = maps.amin(dim=(1, 2), keepdim=True)
    maps = (maps - low) / (maps.amax(dim=(1, 2), keepdim=True) - low).clamp_min(1e-12)
    levels = np.rint(np.kron(maps.numpy(), np.ones((1, cell, cell))) * 255).astype(np.uint8)
    return np.concatenate([np.concatenate(list(images), axis=1), np.concatenate(list(levels), axis=1)])
