"""The integer network and its numpy reference implementation: the specification of the C core.

Data types, as in the PULP-NN / DORY kernels: uint8 activations (post-ReLU, zero point 0; the input image is
the camera's uint8 frame itself), int8 weights with one scale per output channel, int32 accumulators, and
per-channel requantization with a 64-bit intermediate:

    acc[c]  = sum_{ky, kx, ci} w[c, ky, kx, ci] * x[y*s - p + ky, x*s - p + kx, ci]     (int32; zero padding)
    y[c]    = clip_u8(floor((k[c] * acc[c] + lambda[c]) / 2^d))                          (conv + BN + ReLU)
    o[c]    = clip_i32(floor((k[c] * acc[c] + lambda[c]) / 2^d))                         (output layer: logits)

`k` is int32, `lambda` int64, `d` one shift per layer. The output layer's int32 maps are the logits in fixed
point, `logit = o / 2^logit_frac_bits`. Max pooling takes the maximum of uint8 values (it commutes with the
monotonic requantization). Activations are laid out height x width x channels (HWC), weights
`[out][ky][kx][in]`, the output maps `[channel][row][column]`.

Decoding, integer only (what the GAP8 sends): the argmax cell of the position map (first in row-major order
among equal maxima), its centre in 1/16 px, the LED probability as the mean of the LED map's sigmoid and the
confidence as the sigmoid of the position map's maximum, both in 1/65535 (a 513-entry sigmoid table over
[-16, 16] with linear interpolation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Bounds every layer satisfies, checked by the blob reader and by the C loader, so that the 64-bit
# intermediate `k * acc + lambda` can never overflow: |acc| < 2^31 (reduction length <= 4096 of
# 127 * 255 products), |k| < 2^31, |lambda| <= 2^60, so |k * acc + lambda| < 2^62 + 2^60.
MAX_SHIFT = 40
MAX_ABS_LAMBDA = 1 << 60
MAX_REDUCTION = 4096
# The requantization multipliers use at most this many bits, which leaves 2^-30 relative precision.
K_BITS = 30

LOGIT_FRAC_BITS = 10
SIGMOID_RANGE = 16  # the table covers logits in [-16, 16]; beyond it the sigmoid is constant to 1e-7
SIGMOID_STEPS_PER_UNIT = 16
SIGMOID_TABLE_SIZE = 2 * SIGMOID_RANGE * SIGMOID_STEPS_PER_UNIT + 1  # 513
Q16_ONE = 65535
POSITION_FRAC = 16  # positions are sent in 1/16 px


@dataclass(frozen=True)
class IntLayer:
    """One layer of the integer network.

    Attributes:
        kind: `conv` or `maxpool`.
        kernel: kernel size (square).
        stride: stride.
        pad: zero padding on each side.
        in_channels: input channels.
        out_channels: output channels (= `in_channels` for pooling).
        in_size: `(height, width)` of the input.
        out_size: `(height, width)` of the output.
        weights: int8 `[out, k, k, in]` (conv only).
        k: int32 `[out]` requantization multipliers (conv only).
        lam: int64 `[out]` requantization offsets, rounding included (conv only).
        shift: the right shift `d` (conv only).
        out_int32: True for the output layer (int32 logits, no ReLU), False for uint8 activations.
    """

    kind: str
    kernel: int
    stride: int
    pad: int
    in_channels: int
    out_channels: int
    in_size: tuple[int, int]
    out_size: tuple[int, int]
    weights: np.ndarray | None = None
    k: np.ndarray | None = None
    lam: np.ndarray | None = None
    shift: int = 0
    out_int32: bool = False


@dataclass(frozen=True)
class IntegerModel:
    """The whole integer network.

    Attributes:
        variant: the float model's variant name.
        layers: the layers in order; the last one is a conv with int32 output.
        logit_frac_bits: the output maps hold `logit * 2^logit_frac_bits`.
        activation_scales: real value of one uint8 step at each layer's output (uint8 layers), for the record.
    """

    variant: str
    layers: tuple[IntLayer, ...]
    logit_frac_bits: int = LOGIT_FRAC_BITS
    activation_scales: tuple[float, ...] = ()

    @property
    def in_size(self) -> tuple[int, int]:
        return self.layers[0].in_size

    @property
    def out_size(self) -> tuple[int, int]:
        return self.layers[-1].out_size

    @property
    def out_channels(self) -> int:
        return self.layers[-1].out_channels

    @property
    def stride(self) -> int:
        """Input pixels per output cell."""
        return self.in_size[0] // self.out_size[0]


def output_size(size: int, kernel: int, stride: int, pad: int) -> int:
    """Output length of a convolution or pooling along one axis (PyTorch's floor convention)."""
    return (size + 2 * pad - kernel) // stride + 1


def requantize_u8(acc: np.ndarray, k: np.ndarray, lam: np.ndarray, shift: int) -> np.ndarray:
    """`clip_u8(floor((k * acc + lam) / 2^shift))` with int64 intermediates; `k`, `lam` broadcast on the last axis."""
    value = acc.astype(np.int64) * k.astype(np.int64) + lam.astype(np.int64)
    return np.clip(value >> shift, 0, 255).astype(np.uint8)  # >> on int64 is an arithmetic (floor) shift


def requantize_i32(acc: np.ndarray, k: np.ndarray, lam: np.ndarray, shift: int) -> np.ndarray:
    """`clip_i32(floor((k * acc + lam) / 2^shift))` with int64 intermediates."""
    value = acc.astype(np.int64) * k.astype(np.int64) + lam.astype(np.int64)
    return np.clip(value >> shift, -(1 << 31), (1 << 31) - 1).astype(np.int32)


def _im2col(x: np.ndarray, kernel: int, stride: int, pad: int, out_size: tuple[int, int]) -> np.ndarray:
    """`(B, H, W, C)` -> `(B, Ho, Wo, k*k*C)` patches in `[ky][kx][c]` order, zero padded."""
    if pad:
        x = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    ho, wo = out_size
    patches = [x[:, ky:ky + stride * (ho - 1) + 1:stride, kx:kx + stride * (wo - 1) + 1:stride, :]
               for ky in range(kernel) for kx in range(kernel)]
    return np.concatenate(patches, axis=-1)


def conv_accumulate(x: np.ndarray, layer: IntLayer) -> np.ndarray:
    """int32 accumulators `(B, Ho, Wo, out)` of a conv layer on uint8 `(B, H, W, in)`."""
    cols = _im2col(x, layer.kernel, layer.stride, layer.pad, layer.out_size)
    weights = layer.weights.reshape(layer.out_channels, -1)
    # float64 products of int8 and uint8 summed over <= 4096 terms stay below 2^27: every partial sum is an
    # exactly representable integer, so BLAS gives the exact integer result, much faster than integer matmul.
    acc = cols.astype(np.float64) @ weights.T.astype(np.float64)
    return acc.astype(np.int32)


def run_layer(x: np.ndarray, layer: IntLayer) -> np.ndarray:
    """One layer on a batch `(B, H, W, C)` (uint8); uint8 or int32 `(B, Ho, Wo, out)`."""
    if layer.kind == "maxpool":
        ho, wo = layer.out_size
        s, kk = layer.stride, layer.kernel
        windows = [x[:, ky:ky + s * (ho - 1) + 1:s, kx:kx + s * (wo - 1) + 1:s, :]
                   for ky in range(kk) for kx in range(kk)]
        return np.maximum.reduce(windows)
    acc = conv_accumulate(x, layer)
    if layer.out_int32:
        return requantize_i32(acc, layer.k, layer.lam, layer.shift)
    return requantize_u8(acc, layer.k, layer.lam, layer.shift)


def run_integer(model: IntegerModel, images: np.ndarray, batch: int = 8) -> np.ndarray:
    """The integer network on uint8 images.

    Args:
        model: the integer network.
        images: uint8 `(B, H, W)` or `(H, W)`, the camera frames as they are.
        batch: frames per numpy batch (memory: about 15 MB per 320x320 frame).

    Returns:
        int32 maps `(B, C, h, w)` (or `(C, h, w)` for one image): logits times `2^logit_frac_bits`.
    """
    images = np.asarray(images)
    if images.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {images.dtype}")
    single = images.ndim == 2
    images = images.reshape(-1, *images.shape[-2:])
    if images.shape[1:] != model.in_size:
        raise ValueError(f"images are {images.shape[2]}x{images.shape[1]}, the model takes "
                         f"{model.in_size[1]}x{model.in_size[0]}")
    outputs = []
    for start in range(0, len(images), batch):
        x = images[start:start + batch, :, :, None]
        for layer in model.layers:
            x = run_layer(x, layer)
        outputs.append(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))
    maps = np.concatenate(outputs) if outputs else np.zeros((0, model.out_channels, *model.out_size), np.int32)
    return maps[0] if single else maps


def sigmoid_table() -> np.ndarray:
    """uint16 `round(65535 * sigmoid(x))` at x = -16, -16 + 1/16, ..., 16 (513 entries; the C core's copy
    in `cfk_sigmoid_lut.h` is generated from this)."""
    x = np.arange(SIGMOID_TABLE_SIZE, dtype=np.float64) / SIGMOID_STEPS_PER_UNIT - SIGMOID_RANGE
    return np.round(Q16_ONE / (1.0 + np.exp(-x))).astype(np.uint16)


_SIGMOID_TABLE = sigmoid_table()


def sigmoid_q16(logits: np.ndarray, frac_bits: int = LOGIT_FRAC_BITS) -> np.ndarray:
    """Integer sigmoid of fixed-point logits (`logit * 2^frac_bits`), in 1/65535, by table and interpolation."""
    shift = frac_bits - 4  # 2^4 = SIGMOID_STEPS_PER_UNIT table steps per logit unit
    limit = SIGMOID_RANGE << frac_bits
    t = np.clip(np.asarray(logits, dtype=np.int64), -limit, limit) + limit
    index = np.minimum(t >> shift, SIGMOID_TABLE_SIZE - 2)
    frac = t - (index << shift)
    low = _SIGMOID_TABLE[index].astype(np.int64)
    high = _SIGMOID_TABLE[index + 1].astype(np.int64)
    return (low + (((high - low) * frac) >> shift)).astype(np.int64)


@dataclass(frozen=True)
class FrameResult:
    """What the GAP8 computes from one frame's maps (integers, as sent to the STM32).

    Attributes:
        u_q4: horizontal image position of the argmax cell's centre, 1/16 px.
        v_q4: vertical position, 1/16 px.
        led_q16: LED-on probability (mean sigmoid of the LED map), 1/65535.
        confidence_q16: sigmoid of the position map's maximum, 1/65535.
    """

    u_q4: int
    v_q4: int
    led_q16: int
    confidence_q16: int

    @property
    def u_px(self) -> float:
        return self.u_q4 / POSITION_FRAC

    @property
    def v_px(self) -> float:
        return self.v_q4 / POSITION_FRAC


def decode_integer(maps: np.ndarray, stride: int, frac_bits: int = LOGIT_FRAC_BITS) -> FrameResult:
    """Integer decoding of one frame's int32 maps `(2, h, w)` (see the module docstring)."""
    position, led = maps[0], maps[1]
    flat = int(np.argmax(position))  # first maximum in row-major order, as the C loop
    row, col = divmod(flat, position.shape[1])
    centre_q4 = (stride - 1) * POSITION_FRAC // 2  # (stride - 1) / 2 px, exact in 1/16 px for even strides
    return FrameResult(
        u_q4=col * stride * POSITION_FRAC + centre_q4,
        v_q4=row * stride * POSITION_FRAC + centre_q4,
        led_q16=int(sigmoid_q16(led, frac_bits).sum() // led.size),
        confidence_q16=int(sigmoid_q16(position.reshape(-1)[flat], frac_bits)),
    )


def dequantize_logits(maps: np.ndarray, frac_bits: int = LOGIT_FRAC_BITS) -> np.ndarray:
    """Float logits of int32 maps."""
    return np.asarray(maps, dtype=np.float64) / (1 << frac_bits)
