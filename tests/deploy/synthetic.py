"""Small synthetic data and models for the deploy tests: a dataset directory in the project's format (blobs
standing in for the drone, a bright or dim centre for its LEDs) and a run directory with a briefly trained FCN."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from cfkit.learn.model import LedPretextFCN
from cfkit.learn.run import save_weights, write_config


def synthetic_frames(count: int, size: int, seed: int) -> dict[str, np.ndarray]:
    """Frames with a dark disk (the drone, radius size/13) whose centre is bright when its LEDs are on; about
    one in eight frames has no drone. Returns `images` and the label arrays of the dataset format."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    images = np.empty((count, size, size), np.uint8)
    radius = size / 12.8  # 5 px at 64 px
    u = rng.uniform(radius + 1, size - radius - 1, count)
    v = rng.uniform(radius + 1, size - radius - 1, count)
    visible = rng.random(count) > 0.125
    led = rng.random(count) > 0.5
    for i in range(count):
        background = rng.normal(rng.uniform(80, 170), 18, (size, size))
        background += 30 * np.sin(xx / rng.uniform(5, 15) + rng.uniform(0, 6))  # clutter
        if visible[i]:
            r2 = (xx - u[i]) ** 2 + (yy - v[i]) ** 2
            background[r2 < radius**2] = 25
            background[r2 < (0.4 * radius) ** 2] = 250 if led[i] else 70
        images[i] = np.clip(background, 0, 255).astype(np.uint8)
    return {"images": images, "u": u, "v": v, "visible": visible, "led": led.astype(np.uint8)}


def write_dataset(path: Path, size: int, counts: tuple[int, int, int] = (48, 48, 64), seed: int = 0) -> Path:
    """A dataset directory (`images.npy`, `labels.npz`, `manifest.json`) with `counts` frames in T_l, T_u, Q."""
    path.mkdir(parents=True)
    data = synthetic_frames(sum(counts), size, seed)
    split = np.repeat(np.arange(3, dtype=np.uint8), counts)
    np.save(path / "images.npy", data.pop("images"))
    np.savez(path / "labels.npz", split=split, **data)
    (path / "manifest.json").write_text(json.dumps({"format_version": 1, "image_size": [size, size],
                                                    "counts": dict(zip(("T_l", "T_u", "Q"), counts, strict=True))}))
    return path


def _target_maps(u: np.ndarray, v: np.ndarray, visible: np.ndarray, size: int) -> np.ndarray:
    """Soft disk of radius size/16 around each target (4 px at 64 px), averaged down to the stride-8 grid."""
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    r2 = (size / 16) ** 2
    disks = ((xx[None] - u[:, None, None]) ** 2 + (yy[None] - v[:, None, None]) ** 2 < r2).astype(np.float32)
    disks *= visible[:, None, None]
    return disks.reshape(len(u), size // 8, 8, size // 8, 8).mean(axis=(2, 4))


def train_model(variant: str, size: int, steps: int, seed: int = 0) -> LedPretextFCN:
    """A model trained for `steps` mini-batches on fresh synthetic frames (position and LED losses)."""
    torch.manual_seed(seed)
    model = LedPretextFCN(variant)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    data = synthetic_frames(512, size, seed + 1000)
    targets = torch.from_numpy(_target_maps(data["u"], data["v"], data["visible"], size))
    images = torch.from_numpy(data["images"].astype(np.float32) / 255.0)[:, None]
    led = torch.from_numpy(data["led"].astype(np.float32))
    rng = np.random.default_rng(seed)
    model.train()
    for _ in range(steps):
        idx = torch.from_numpy(rng.choice(len(images), 16, replace=False))
        out = model(images[idx])
        task = nn.functional.mse_loss(torch.sigmoid(out[:, 0]), targets[idx] / targets[idx].amax(dim=(1, 2),
                                                                                              keepdim=True).clamp(min=1e-6))
        visible = torch.from_numpy(data["visible"])[idx]
        pretext = nn.functional.binary_cross_entropy(torch.sigmoid(out[:, 1]).mean(dim=(1, 2))[visible],
                                                     led[idx][visible])
        loss = task + 0.1 * pretext
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return model.eval()


def write_run(path: Path, model: nn.Module, variant: str, size: int, extra: dict | None = None) -> Path:
    """A run directory in the contract of `cfkit.learn.run` (`config.json`, `model.pt`)."""
    path.mkdir(parents=True)
    write_config(path, {"variant": variant, "image_size": [size, size], **(extra or {})})
    save_weights(path, model.state_dict())
    return path


def randomize_batch_norm(model: LedPretextFCN, seed: int) -> LedPretextFCN:
    """Random batch-norm statistics and affine terms (some negative scales), so that every requantization
    path of an untrained model is exercised."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, nn.BatchNorm2d):
                n = module.num_features
                module.running_mean.copy_(torch.rand(n, generator=generator) * 0.4 - 0.2)
                module.running_var.copy_(torch.rand(n, generator=generator) * 1.5 + 0.5)
                module.weight.copy_(torch.rand(n, generator=generator) * 2.0 - 0.5)
                module.bias.copy_(torch.rand(n, generator=generator) * 0.4 - 0.1)
    return model.eval()


def structured_frames(size: int) -> np.ndarray:
    """Edge cases for the C core: black, white, checkerboards, gradients, a hot pixel, bright borders."""
    yy, xx = np.mgrid[0:size, 0:size]
    frames = [
        np.zeros((size, size)), np.full((size, size), 255), ((xx + yy) % 2) * 255, ((xx // 4 + yy // 4) % 2) * 255,
        xx * 255 // (size - 1), yy * 255 // (size - 1), np.where((xx == size // 2) & (yy == size // 3), 255, 0),
        np.where((xx == 0) | (yy == 0) | (xx == size - 1) | (yy == size - 1), 255, 0), (xx * yy) % 256,
    ]
    return np.stack(frames).astype(np.uint8)
