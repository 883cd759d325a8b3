"""From the float FCN to the integer network: calibration, conversion, quantization-aware fine-tuning.

Scales (real value = scale x integer):
- input: the uint8 frame, scale `1/255` (the float model takes `image / 255`);
- weights: per output channel, symmetric int8, `s_w[c] = max|W[c]| / 127`;
- activations: uint8 after ReLU, `eps = range / 255`, `range` calibrated on the dataset (a high percentile
  of the float activations);
- output layer: logits in fixed point, `2^-logit_frac_bits`.

A conv + batch norm + ReLU layer computes `y = a * (s_w * eps_in * acc + b) + beta'` with the batch-norm
factor `a = gamma / sqrt(var + eps_bn)` and offset `beta' = beta - a * mean`, so with `d` chosen per layer as
large as the multipliers' 30-bit budget allows:

    k[c]      = round(a[c] * s_w[c] * eps_in / eps_out * 2^d)
    lambda[c] = round((a[c] * b[c] + beta'[c]) / eps_out * 2^d) + 2^(d-1)     (the 2^(d-1) rounds to nearest)

Quantization-aware fine-tuning (`fine_tune`) distils the float model into a copy whose weights and
activations are fake-quantized exactly as above (straight-through gradients, batch-norm statistics frozen),
on the calibration frames: it needs no labels.
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from cfkit.deploy.intmodel import (
    K_BITS,
    LOGIT_FRAC_BITS,
    MAX_ABS_LAMBDA,
    MAX_SHIFT,
    IntegerModel,
    IntLayer,
    output_size,
)
from cfkit.learn.model import VARIANTS, LedPretextFCN

log = logging.getLogger(__name__)

INPUT_SCALE = 1.0 / 255.0
DEFAULT_PERCENTILE = 99.99
_SAMPLES_PER_BATCH = 1 << 20  # activation values drawn per layer and batch for the percentile


def _blocks(model: LedPretextFCN) -> list[tuple[str, nn.Module | None, nn.Module | None]]:
    """`(kind, conv_or_pool, batch_norm)` per layer spec of the model's variant."""
    modules = list(model.layers)
    blocks, i = [], 0
    for spec in VARIANTS[model.variant]:
        if spec.kind == "maxpool":
            blocks.append(("maxpool", modules[i], None))
            i += 1
        elif spec.bn_relu:
            blocks.append(("conv_bn_relu", modules[i], modules[i + 1]))
            i += 3
        else:
            blocks.append(("conv", modules[i], None))
            i += 1
    return blocks


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 `(B, H, W)` -> float `(B, 1, H, W)` in [0, 1], as the float model takes them."""
    return torch.from_numpy(np.asarray(images, dtype=np.float32) * np.float32(INPUT_SCALE))[:, None]


@torch.no_grad()
def calibrate(model: LedPretextFCN, images: np.ndarray, percentile: float = DEFAULT_PERCENTILE,
              batch: int = 16, seed: int = 0) -> list[float]:
    """Activation range (real units) of every ReLU layer output, over `images`.

    Args:
        model: the float model (eval mode).
        images: uint8 `(N, H, W)` calibration frames.
        percentile: the range is this percentile of the activation values (the largest over batches); 100
            takes the maximum.
        batch: frames per forward pass.
        seed: seeds the subsampling of activation values.

    Returns:
        One range per conv + batch norm + ReLU layer, in order.
    """
    if len(images) == 0:
        raise ValueError("no calibration frames")
    model.eval()
    relus = [m for m in model.layers if isinstance(m, nn.ReLU)]
    ranges = [0.0] * len(relus)
    generator = torch.Generator().manual_seed(seed)
    captured: dict[int, torch.Tensor] = {}
    hooks = [relu.register_forward_hook(lambda _m, _i, out, idx=idx: captured.__setitem__(idx, out.detach()))
             for idx, relu in enumerate(relus)]
    try:
        for start in range(0, len(images), batch):
            model(images_to_tensor(images[start:start + batch]))
            for idx, values in captured.items():
                flat = values.reshape(-1)
                if flat.numel() > _SAMPLES_PER_BATCH:
                    flat = flat[torch.randint(flat.numel(), (_SAMPLES_PER_BATCH,), generator=generator)]
                value = float(flat.max()) if percentile >= 100 else float(torch.quantile(flat, percentile / 100))
                ranges[idx] = max(ranges[idx], value)
    finally:
        for hook in hooks:
            hook.remove()
    return ranges


def _choose_shift(multipliers: np.ndarray) -> int:
    """Largest shift <= MAX_SHIFT keeping every multiplier within K_BITS bits."""
    largest = float(np.max(np.abs(multipliers)))
    if largest == 0.0:
        return MAX_SHIFT
    shift = min(MAX_SHIFT, math.floor(math.log2(((1 << K_BITS) - 1) / largest)))
    if shift < 0:
        raise ValueError(f"a requantization multiplier ({largest:.3g}) does not fit {K_BITS} bits")
    return shift


def _requant_params(multiplier: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    shift = _choose_shift(multiplier)
    k = np.round(multiplier * 2.0**shift).astype(np.int64)
    lam = np.round(offset * 2.0**shift).astype(np.int64) + ((1 << shift) >> 1)
    lam = np.clip(lam, -MAX_ABS_LAMBDA, MAX_ABS_LAMBDA)  # a saturated offset clips the output all the same
    return k.astype(np.int32), lam, shift


def quantize_weights(weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-output-channel symmetric int8 of float weights `[out, in, k, k]`: `(int8 [out, k, k, in], scales)`."""
    w = np.asarray(weight, dtype=np.float64)
    scale = np.abs(w).reshape(len(w), -1).max(axis=1) / 127.0
    scale = np.where(scale > 0, scale, 1.0)
    q = np.clip(np.round(w / scale[:, None, None, None]), -127, 127).astype(np.int8)
    return np.ascontiguousarray(q.transpose(0, 2, 3, 1)), scale


def to_integer(model: LedPretextFCN, image_size: tuple[int, int], ranges: list[float],
               logit_frac_bits: int = LOGIT_FRAC_BITS) -> IntegerModel:
    """The integer network of a float model and its calibrated activation ranges.

    Args:
        model: the float model.
        image_size: `(height, width)` of the input frames.
        ranges: activation range of every ReLU layer (from `calibrate`).
        logit_frac_bits: fixed-point fraction bits of the output logits.
    """
    h, w = image_size
    eps_in = INPUT_SCALE
    range_iter = iter(ranges)
    layers, scales = [], []
    in_channels = 1
    for kind, module, bn in _blocks(model):
        if kind == "maxpool":
            kernel, stride = module.kernel_size, module.stride
            oh, ow = output_size(h, kernel, stride, 0), output_size(w, kernel, stride, 0)
            layers.append(IntLayer("maxpool", kernel, stride, 0, in_channels, in_channels, (h, w), (oh, ow)))
            h, w = oh, ow
            continue
        weight = module.weight.detach().double().numpy()
        bias = module.bias.detach().double().numpy()
        kernel, stride, pad = module.kernel_size[0], module.stride[0], module.padding[0]
        out_channels = weight.shape[0]
        w_q, s_w = quantize_weights(weight)
        if kind == "conv_bn_relu":
            a = (bn.weight.detach().double() / torch.sqrt(bn.running_var.double() + bn.eps)).numpy()
            beta = bn.bias.detach().double().numpy() - a * bn.running_mean.double().numpy()
            act_range = next(range_iter)
            # A layer that never fires on the calibration set outputs zeros; any positive scale keeps it so.
            eps_out = (act_range if act_range > 0 else 1.0) / 255.0
            k, lam, shift = _requant_params(a * s_w * eps_in / eps_out, (a * bias + beta) / eps_out)
            out_int32 = False
            eps_in = eps_out
            scales.append(eps_out)
        else:
            unit = float(1 << logit_frac_bits)
            k, lam, shift = _requant_params(s_w * eps_in * unit, bias * unit)
            out_int32 = True
        oh, ow = output_size(h, kernel, stride, pad), output_size(w, kernel, stride, pad)
        layers.append(IntLayer("conv", kernel, stride, pad, in_channels, out_channels, (h, w), (oh, ow),
                               w_q, k, lam, shift, out_int32))
        in_channels, h, w = out_channels, oh, ow
    return IntegerModel(model.variant, tuple(layers), logit_frac_bits, tuple(scales))


class _RoundSTE(torch.autograd.Function):
    """Rounding with a straight-through gradient."""

    @staticmethod
    def forward(ctx, x):
        return torch.round(x)

    @staticmethod
    def backward(ctx, grad):
        return grad


class FakeQuantFCN(nn.Module):
    """The float model with int8 per-channel weights and uint8 activations simulated in float."""

    def __init__(self, model: LedPretextFCN, ranges: list[float]):
        super().__init__()
        self.inner = model
        self.blocks = _blocks(model)
        self.ranges = [r if r > 0 else 1.0 for r in ranges]

    def train(self, mode: bool = True) -> FakeQuantFCN:
        super().train(mode)
        for module in self.inner.modules():  # batch-norm statistics stay frozen: the integer model uses them
            if isinstance(module, nn.BatchNorm2d):
                module.eval()
        return self

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Logits of images in [0, 1] (already multiples of 1/255)."""
        x = image
        ranges = iter(self.ranges)
        for kind, module, bn in self.blocks:
            if kind == "maxpool":
                x = module(x)
                continue
            w = module.weight
            scale = w.detach().abs().amax(dim=(1, 2, 3), keepdim=True).clamp_min(1e-12) / 127.0
            w_q = torch.clamp(_RoundSTE.apply(w / scale), -127, 127) * scale
            x = nn.functional.conv2d(x, w_q, module.bias, module.stride, module.padding)
            if kind == "conv_bn_relu":
                eps = next(ranges) / 255.0
                x = torch.clamp(bn(x), 0.0, 255.0 * eps)
                x = _RoundSTE.apply(x / eps) * eps
        return x


def fine_tune(model: LedPretextFCN, ranges: list[float], images: np.ndarray, epochs: int, lr: float = 1e-4,
              batch: int = 16, seed: int = 0,
              on_epoch: Callable[[int, float], None] | None = None) -> LedPretextFCN:
    """Quantization-aware fine-tuning by distillation from the float model.

    Args:
        model: the float model (left unchanged).
        ranges: calibrated activation ranges (kept fixed).
        images: uint8 `(N, H, W)` frames to fine-tune on.
        epochs: passes over `images`.
        lr: Adam learning rate.
        batch: frames per step.
        seed: shuffling seed.
        on_epoch: called with `(epoch, mean loss)` after each epoch.

    Returns:
        A fine-tuned copy of `model`, to be converted with `to_integer` and the same `ranges`.
    """
    teacher = model.eval()
    student = FakeQuantFCN(copy.deepcopy(model), ranges)
    optimizer = torch.optim.Adam(student.inner.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    for epoch in range(epochs):
        student.train()
        order = rng.permutation(len(images))
        losses = []
        for start in range(0, len(order), batch):
            x = images_to_tensor(images[np.sort(order[start:start + batch])])
            with torch.no_grad():
                target = torch.sigmoid(teacher(x))
            loss = nn.functional.mse_loss(torch.sigmoid(student(x)), target)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        mean = float(np.mean(losses))
        log.debug("QAT epoch %d: distillation loss %.3g", epoch + 1, mean)
        if on_epoch is not None:
            on_epoch(epoch + 1, mean)
    return student.inner.eval()
