"""The trained float network on frames: the one owner of how a frame becomes the network's input
(`camera_input`, the same pixels the GAP8's integer network gets), of the fp32 forward pass (`float_logits`),
and of mapping a predicted point back into the frame's pixels (`to_frame`). `FloatPredictor` puts them
together for eval, viz, tracking and the export's float-vs-int8 comparison; the integer network beside it is
`cfkit.deploy.intmodel`, fed by the same `camera_input`.

A frame of another size than the network's input is shrunk with `cv2.INTER_AREA` or enlarged with
`cv2.INTER_LINEAR`, and the point is mapped back with the pixel-centre convention of `cv2.resize`,
`u = (u' + 0.5) W / w - 0.5`. torch and cv2 are imported when used, not with this module (the int8 path
runs without torch).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cfkit.errors import InputError

if TYPE_CHECKING:
    from cfkit.learn.run import TrainedModel  # imports torch: not with this module


def camera_input(frame: np.ndarray, in_size: tuple[int, int]) -> np.ndarray:
    """A camera frame as the network takes it: the frame itself at the network's size, else resized.

    An integer shrink factor (a 160 x 160 network on 320 x 320 frames) is a box average, what the HM01B0's
    2 x 2 binning delivers; `cv2.INTER_AREA` computes it (rounded to the nearest uint8), for the float path and
    the integer one alike, so that both see the same pixels.

    Raises:
        ValueError: the frame has another aspect ratio than the network's input.
    """
    frame = np.asarray(frame, dtype=np.uint8)
    height, width = in_size
    if frame.shape == (height, width):
        return frame
    if frame.shape[0] * width != frame.shape[1] * height:
        raise ValueError(f"a {frame.shape[1]}x{frame.shape[0]} frame cannot be resized onto the network's "
                         f"{width}x{height} input (another aspect ratio)")
    import cv2

    shrink = frame.shape[0] > height
    return cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def check_aspect(where: Path | str, frame_size: tuple[int, int], model_size: tuple[int, int],
                 frames: str = "the frames are") -> None:
    """Raise InputError (about `where`) if frames of `frame_size` cannot be resized onto `model_size`."""
    (frame_h, frame_w), (model_h, model_w) = frame_size, model_size
    if frame_h * model_w != frame_w * model_h:
        raise InputError(Path(where), f"the model takes {model_w}x{model_h} images but {frames} "
                                      f"{frame_w}x{frame_h}: another aspect ratio, so they cannot be resized onto "
                                      "the model's input")


def to_frame(value: np.ndarray | float, frame_side: int, model_side: int) -> np.ndarray | float:
    """A coordinate in the network's input, px, in the frame's pixels (`cv2.resize`'s pixel centres)."""
    return (value + 0.5) * (frame_side / model_side) - 0.5


def float_logits(model, images: np.ndarray, batch: int | None = None) -> np.ndarray:
    """The network's logits `[N, 2, h, w]` (float32) for uint8 images `[N, H, W]` at its input size.

    fp32, inference mode, through `inference_network`; `batch` frames at a time (None: all at once). The batch
    size is the caller's: the CPU kernels round differently for different batch shapes. `images` is anything
    sliceable into uint8 batches (an array, a `FrameReader`).
    """
    import torch

    network, memory_format = inference_network(model)
    batch = batch or max(1, len(images))
    out = []
    with torch.inference_mode():
        for start in range(0, len(images), batch):
            x = torch.from_numpy(np.asarray(images[start:start + batch], dtype=np.float32) / 255.0)[:, None]
            out.append(network(x.contiguous(memory_format=memory_format)).float().numpy())
    return np.concatenate(out) if out else np.zeros((0, 2, 0, 0), np.float32)


# model -> (its parameters' and buffers' versions, the network inference runs, its layout)
_INFERENCE_NETWORKS = weakref.WeakKeyDictionary()


def inference_network(model):
    """What `float_logits` runs for `model`, and in which memory layout.

    An FCN in eval mode runs with its batch norms folded into its convolutions (`folded_for_inference`), channels-
    last where training would use that layout (`cfkit.learn.runtime.channels_last`): 1.8x the frames/s at 320x320,
    batch 64, on a 2-core AVX512 CPU (docs/speed.md). The copy is remade when the model's weights change. Any
    other network, or a model in training mode, runs as it is.
    """
    import torch

    from cfkit.learn.model import LedPretextFCN, folded_for_inference
    from cfkit.learn.runtime import channels_last

    if not isinstance(model, LedPretextFCN) or model.training or next(model.parameters()).device.type != "cpu":
        return model, torch.contiguous_format
    versions = tuple(t._version for t in (*model.parameters(), *model.buffers()))
    cached = _INFERENCE_NETWORKS.get(model)
    if cached is None or cached[0] != versions:
        memory_format = torch.channels_last if channels_last("fp32", torch.device("cpu")) else torch.contiguous_format
        cached = (versions, folded_for_inference(model).to(memory_format=memory_format), memory_format)
        _INFERENCE_NETWORKS[model] = cached
    return cached[1], cached[2]


@dataclass
class Predictions:
    """The model's output for a batch of frames.

    Attributes:
        u: predicted target point `(B,)`, px of the input frames (not of the model's input): the argmax cell's
            centre.
        v: predicted target point `(B,)`, px of the input frames.
        confidence: sigmoid of each position map's maximum `(B,)` (the servo's "seen" test).
        position_prob: position maps `(B, h, w)` (sigmoid of channel 0).
        led_prob: LED-on probability `(B,)` (mean sigmoid of channel 1).
    """

    u: np.ndarray
    v: np.ndarray
    confidence: np.ndarray
    position_prob: np.ndarray
    led_prob: np.ndarray


class FloatPredictor:
    """Runs a trained model on frames of one size (torch on the CPU, inference mode).

    Args:
        trained: the loaded run (`cfkit.learn.run.load_trained`).
        frame_size: `(height, width)` of the frames it will see.
        frames: how an aspect-ratio error names them ("the camera sends", ...).

    Raises:
        InputError: the frames cannot be mapped onto the model's input (another aspect ratio), or the run's network
            regresses a point (Frontnet).
    """

    def __init__(self, trained: TrainedModel, frame_size: tuple[int, int], frames: str = "the frames are"):
        if not trained.is_fcn and getattr(trained.model, "predicts", "maps") == "point":
            raise InputError(trained.path, f"a {trained.config.get('strategy')} run regresses a point, not position "
                                           "maps: viz and fly-track take a run of a map network (the FCN's strategies, "
                                           "aep, clip)")
        self.trained = trained
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.model_size = trained.image_size
        check_aspect(trained.path, self.frame_size, self.model_size, frames)

    def __call__(self, frames: np.ndarray) -> Predictions:
        """Predict on uint8 frames `(B, H, W)` (one batch: the caller chooses its size)."""
        from cfkit.learn.decode import decode_argmax, led_probability, sigmoid

        frames = np.asarray(frames)
        if frames.shape[1:] != self.frame_size:
            raise ValueError(f"frames must be {self.frame_size}, got {frames.shape[1:]}")
        if self.frame_size != self.model_size:
            frames = np.stack([camera_input(f, self.model_size) for f in frames])
        logits = float_logits(self.trained.model, frames)
        position = logits[:, 0]
        u, v = decode_argmax(position)
        (frame_h, frame_w), (model_h, model_w) = self.frame_size, self.model_size
        return Predictions(
            u=to_frame(np.asarray(u, float), frame_w, model_w), v=to_frame(np.asarray(v, float), frame_h, model_h),
            confidence=sigmoid(position.reshape(len(position), -1).max(axis=1)),
            position_prob=sigmoid(position).astype(np.float32), led_prob=np.atleast_1d(led_probability(logits[:, 1])))
