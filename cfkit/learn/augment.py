"""Augmentations applied to whole batches on the fly, labels moving with the images (paper section IV-D).

- horizontal flip with probability 0.5;
- rotation uniform in +-9 degrees and translation uniform in +-32 px (at 320 px; scaled with the image),
  both about the image centre, in one affine warp per image, the uncovered border filled by replicating the
  edge (cfkit's default) or with zeros (the reference code's; `BatchAugmenter(padding=...)`);
- multi-frequency simplex noise: octaves of 2D simplex noise added with random amplitudes. The public
  reference code's simplex transform returns its input unchanged; this one changes the image (a test
  proves it). Noise fields are precomputed once into a bank and read at random offsets per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

_F2 = 0.5 * (math.sqrt(3.0) - 1.0)
_G2 = (3.0 - math.sqrt(3.0)) / 6.0
PADDINGS = {"replicate": cv2.BORDER_REPLICATE, "zeros": cv2.BORDER_CONSTANT}
_GRADIENTS = np.array([[1, 1], [-1, 1], [1, -1], [-1, -1], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)


def simplex2d(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """2D simplex noise (Perlin's simplex lattice, Gustavson's formulation) at points `x, y`; values in [-1, 1]."""
    perm = np.random.default_rng(seed).permutation(256)
    perm = np.concatenate([perm, perm]).astype(np.int64)
    s = (x + y) * _F2
    i = np.floor(x + s).astype(np.int64)
    j = np.floor(y + s).astype(np.int64)
    t = (i + j) * _G2
    x0 = x - (i - t)
    y0 = y - (j - t)
    i1 = (x0 > y0).astype(np.int64)
    j1 = 1 - i1
    corners = [(x0, y0, 0, 0), (x0 - i1 + _G2, y0 - j1 + _G2, i1, j1), (x0 - 1 + 2 * _G2, y0 - 1 + 2 * _G2, 1, 1)]
    ii, jj = i & 255, j & 255
    total = np.zeros_like(x, dtype=np.float64)
    for cx, cy, di, dj in corners:
        gradient = _GRADIENTS[perm[ii + di + perm[jj + dj]] % 8]
        falloff = np.maximum(0.5 - cx * cx - cy * cy, 0.0)
        total += falloff**4 * (gradient[..., 0] * cx + gradient[..., 1] * cy)
    return 70.0 * total


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation settings (the paper's, for 320 px images; translation scales with the image width).

    Attributes:
        flip_p: probability of a horizontal flip.
        rotation_deg: rotations are uniform in +-this.
        translation_px_at_320: translations are uniform in +-this (scaled by width / 320).
        noise_octaves: simplex-noise spatial frequencies, cycles per image width.
        noise_amplitude: each octave's amplitude is uniform in [0, this] (images are in [0, 1]).
        noise_bank: noise fields precomputed per octave.
    """

    flip_p: float = 0.5
    rotation_deg: float = 9.0
    translation_px_at_320: float = 32.0
    noise_octaves: tuple[float, ...] = (2.0, 4.0, 8.0, 16.0)
    noise_amplitude: float = 0.05
    noise_bank: int = 16


class SimplexNoiseBank:
    """Precomputed simplex-noise fields, twice the image size, one stack per octave."""

    def __init__(self, height: int, width: int, octaves: tuple[float, ...], fields: int, seed: int = 0):
        self.height, self.width = height, width
        yy, xx = np.mgrid[0 : 2 * height, 0 : 2 * width].astype(np.float64)
        stacks = []
        for k, cycles in enumerate(octaves):
            scale = cycles / width
            stack = [simplex2d(xx * scale, yy * scale, seed * 1009 + k * 97 + n) for n in range(fields)]
            stacks.append(torch.from_numpy(np.stack(stack).astype(np.float32)))
        self.stacks = stacks  # per octave: [fields, 2H, 2W]

    def sample(self, amplitudes: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Noise images `[B, H, W]`: for each sample and octave a random field and offset, times its amplitude.

        Args:
            amplitudes: `[B, octaves]`.
            generator: random source.
        """
        batch = amplitudes.shape[0]
        out = torch.zeros(batch, self.height, self.width)
        for o, stack in enumerate(self.stacks):
            index = torch.randint(0, stack.shape[0], (batch,), generator=generator)
            dy = torch.randint(0, self.height, (batch,), generator=generator)
            dx = torch.randint(0, self.width, (batch,), generator=generator)
            for b in range(batch):
                field = stack[index[b], dy[b]:dy[b] + self.height, dx[b]:dx[b] + self.width]
                out[b].add_(field, alpha=float(amplitudes[b, o]))
        return out


class BatchAugmenter:
    """Applies `AugmentConfig` to batches of images and their target points.

    Args:
        height: image height, px.
        width: image width, px.
        config: settings.
        seed: seeds the noise bank and the per-batch draws.
        padding: `replicate` or `zeros` (`PADDINGS`): what fills the border a rotation or shift uncovers.
    """

    def __init__(self, height: int, width: int, config: AugmentConfig | None = None, seed: int = 0,
                 padding: str = "replicate"):
        if padding not in PADDINGS:
            raise ValueError(f"unknown padding {padding!r}; choose from {', '.join(PADDINGS)}")
        self.border = PADDINGS[padding]
        self.config = config or AugmentConfig()
        self.height, self.width = height, width
        self.generator = torch.Generator().manual_seed(seed)
        self.noise = SimplexNoiseBank(height, width, self.config.noise_octaves, self.config.noise_bank, seed)

    def geometric(self, images: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                  flip: torch.Tensor, angle_rad: torch.Tensor, shift: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Flip, rotate and translate images `[B, 1, H, W]` about their centre, and the points `(u, v)` with them.

        Args:
            flip: `[B]` bool, mirror left-right first.
            angle_rad: `[B]` rotation (positive turns the image content clockwise on screen, v down).
            shift: `[B, 2]` translation in px, applied last.
        """
        b = images.shape[0]
        h, w = self.height, self.width
        cx, cy = (w - 1) / 2, (h - 1) / 2
        cos, sin = torch.cos(angle_rad), torch.sin(angle_rad)
        f = torch.where(flip, -1.0, 1.0)
        # Forward map on centred pixel coordinates: p' = R F p + t.
        forward = torch.zeros(b, 2, 2)
        forward[:, 0, 0], forward[:, 0, 1] = cos * f, -sin
        forward[:, 1, 0], forward[:, 1, 1] = sin * f, cos
        pu = u - cx
        pv = v - cy
        u_out = forward[:, 0, 0] * pu + forward[:, 0, 1] * pv + shift[:, 0] + cx
        v_out = forward[:, 1, 0] * pu + forward[:, 1, 1] * pv + shift[:, 1] + cy
        # The same map in plain pixel coordinates, for OpenCV: p' = A p + (c + t - A c). cv2.warpAffine is several
        # times faster than grid_sample on the CPU.
        centre = torch.tensor([cx, cy])
        offset = centre + shift - forward @ centre
        matrices = torch.cat([forward, offset[:, :, None]], dim=2).numpy().astype(np.float64)
        source = images.numpy()
        out = np.empty_like(source)
        for i in range(b):
            cv2.warpAffine(source[i, 0], matrices[i], (w, h), dst=out[i, 0], flags=cv2.INTER_LINEAR,
                           borderMode=self.border, borderValue=0.0)
        return torch.from_numpy(out), u_out, v_out

    def __call__(self, images: torch.Tensor, u: torch.Tensor, v: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Augment a batch: images `[B, 1, H, W]` in [0, 1] and their target points (NaN stays NaN)."""
        cfg = self.config
        g = self.generator
        b = images.shape[0]
        flip = torch.rand(b, generator=g) < cfg.flip_p
        angle = (torch.rand(b, generator=g) * 2 - 1) * math.radians(cfg.rotation_deg)
        reach = cfg.translation_px_at_320 * self.width / 320.0
        shift = (torch.rand(b, 2, generator=g) * 2 - 1) * reach
        images, u, v = self.geometric(images, u, v, flip, angle, shift)
        amplitudes = torch.rand(b, len(cfg.noise_octaves), generator=g) * cfg.noise_amplitude
        images = (images + self.noise.sample(amplitudes, g)[:, None]).clamp_(0.0, 1.0)
        return images, u, v
