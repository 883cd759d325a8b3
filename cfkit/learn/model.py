"""The tiny fully convolutional network of the paper, in both published variants.

Input: `[B, 1, H, W]` grayscale in [0, 1]. Output: `[B, 2, H/8, W/8]` logits; channel 0 is the position map
q (sigmoid: 1 = drone in this cell), channel 1 the LED map l (sigmoid: 1 = LEDs on, about 0.5 where there
is no drone). The sigmoid is applied by the losses and the decoders, so the integer export can keep the
head's int32 logits.

Variants (`VARIANTS`):
- `reference`: the public reference code's `MkModel_led` (idsia-robotics/leds-as-pretext): 3x3 convolutions
  with stride 2 in place of pooling, two 1x1 convolutions at the end; 21,802 parameters, 105 M MACs per
  320x320 frame.
- `paper`: the paper's text: 8, 8 | max-pool | 16, 16, 16 | max-pool | 32, 32, 32 | max-pool | 2, all 3x3;
  30,506 parameters, 362 M MACs per frame (3.5x the reference).

Every block but the last is convolution + batch norm + ReLU; the last is a bare convolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

STRIDE = 8  # input pixels per output cell


@dataclass(frozen=True)
class LayerSpec:
    """One layer of a variant.

    Attributes:
        kind: `conv` or `maxpool`.
        in_channels: input channels (conv only).
        out_channels: output channels (conv only).
        kernel: kernel size.
        stride: stride.
        bn_relu: batch norm and ReLU follow (conv only; False for the output layer).
    """

    kind: str
    in_channels: int = 0
    out_channels: int = 0
    kernel: int = 3
    stride: int = 1
    bn_relu: bool = True


def _conv(cin: int, cout: int, kernel: int = 3, stride: int = 1, bn_relu: bool = True) -> LayerSpec:
    return LayerSpec("conv", cin, cout, kernel, stride, bn_relu)


_POOL = LayerSpec("maxpool", kernel=2, stride=2)

VARIANTS: dict[str, tuple[LayerSpec, ...]] = {
    "reference": (
        _conv(1, 8), _conv(8, 8, stride=2),
        _conv(8, 16), _conv(16, 16, stride=2),
        _conv(16, 16), _conv(16, 32, stride=2),
        _conv(32, 32), _conv(32, 32, kernel=1), _conv(32, 2, kernel=1, bn_relu=False),
    ),
    "paper": (
        _conv(1, 8), _conv(8, 8), _POOL,
        _conv(8, 16), _conv(16, 16), _conv(16, 16), _POOL,
        _conv(16, 32), _conv(32, 32), _conv(32, 32), _POOL,
        _conv(32, 2, bn_relu=False),
    ),
}
DEFAULT_VARIANT = "reference"


class LedPretextFCN(nn.Module):
    """The network; `variant` is a key of `VARIANTS`."""

    def __init__(self, variant: str = DEFAULT_VARIANT):
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"unknown model variant {variant!r}; choose from {', '.join(VARIANTS)}")
        self.variant = variant
        layers: list[nn.Module] = []
        for spec in VARIANTS[variant]:
            if spec.kind == "maxpool":
                layers.append(nn.MaxPool2d(spec.kernel, spec.stride))
                continue
            layers.append(nn.Conv2d(spec.in_channels, spec.out_channels, spec.kernel, spec.stride,
                                    padding=spec.kernel // 2, bias=True))
            if spec.bn_relu:
                layers += [nn.BatchNorm2d(spec.out_channels), nn.ReLU(inplace=True)]
        self.layers = nn.Sequential(*layers)

    def init_position_prior(self, probability: float) -> None:
        """Start the position head at `probability` everywhere (the target maps' mean cell value).

        With the bias at 0 the maps start at 0.5, and the sigmoid + squared-error loss spends hundreds of steps
        pushing every cell to ~0 before it learns where the drone is; starting at the prior (as detectors with
        sparse targets do, e.g. RetinaNet) skips that plateau.
        """
        head = self.layers[-1]
        with torch.no_grad():
            head.bias[0] = float(torch.logit(torch.tensor(probability)))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Logits `[B, 2, H/8, W/8]` of images `[B, 1, H, W]` in [0, 1]."""
        return self.layers(image)


def parameter_count(model: nn.Module) -> int:
    """Trainable parameters (batch-norm affine terms included)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def macs_per_frame(variant: str, height: int, width: int) -> int:
    """Multiply-accumulates of the convolutions for one `height` x `width` frame."""
    total = 0
    h, w = height, width
    for spec in VARIANTS[variant]:
        h, w = -(-h // spec.stride), -(-w // spec.stride)
        if spec.kind == "conv":
            total += h * w * spec.out_channels * spec.in_channels * spec.kernel * spec.kernel
    return total


def check_input_size(height: int, width: int) -> None:
    """The network needs sides divisible by its stride; raises ValueError otherwise."""
    if height % STRIDE or width % STRIDE or height < 2 * STRIDE or width < 2 * STRIDE:
        raise ValueError(f"the model takes images whose sides are multiples of {STRIDE} px (at least "
                         f"{2 * STRIDE}), got {width}x{height}")


def folded_for_inference(model: LedPretextFCN) -> LedPretextFCN:
    """An eval-mode copy of `model` with each batch norm folded into the convolution before it.

    The same function up to float rounding (about 1e-7 of the logits), in half the passes over the activations:
    inference's batch norms are affine maps of memory-bound size at 320x320.
    """
    import copy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    folded = copy.deepcopy(model).eval()
    layers, kept = list(folded.layers), []
    for layer in layers:
        if isinstance(layer, nn.BatchNorm2d) and kept and isinstance(kept[-1], nn.Conv2d):
            kept[-1] = fuse_conv_bn_eval(kept[-1], layer)
        else:
            kept.append(layer)
    folded.layers = nn.Sequential(*kept)
    return folded
