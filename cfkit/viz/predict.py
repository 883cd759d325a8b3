"""The trained model on recorded frames: resize to the run's image size, batch, decode, scale back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfkit.errors import InputError
from cfkit.learn.decode import decode_argmax, led_probability, sigmoid
from cfkit.learn.run import TrainedModel


@dataclass
class Predictions:
    """The model's output for a batch of frames.

    Attributes:
        u: predicted target point `(B,)`, px of the input frames (not of the model's input).
        v: predicted target point `(B,)`, px of the input frames.
        position_prob: position maps `(B, h, w)` (sigmoid of channel 0).
        led_prob: LED-on probability `(B,)` (mean sigmoid of channel 1).
    """

    u: np.ndarray
    v: np.ndarray
    position_prob: np.ndarray
    led_prob: np.ndarray


class Predictor:
    """Runs a trained model on frames of one size (torch on the CPU, inference mode).

    Frames of another size than the run's `image_size` are resized with `cv2.INTER_AREA` (shrinking) or
    `cv2.INTER_LINEAR` (enlarging) and the predicted point is mapped back with the pixel-centre convention
    of `cv2.resize`, `u = (u' + 0.5) * W / w - 0.5`.

    Args:
        trained: the loaded run (`cfkit.learn.run.load_trained`).
        frame_size: `(height, width)` of the frames it will see.

    Raises:
        InputError: the frames cannot be mapped onto the model's input (another aspect ratio).
    """

    def __init__(self, trained: TrainedModel, frame_size: tuple[int, int]):
        self.trained = trained
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.model_size = trained.image_size
        (frame_h, frame_w), (model_h, model_w) = self.frame_size, self.model_size
        if frame_h * model_w != frame_w * model_h:
            raise InputError(trained.path, f"the model takes {model_w}x{model_h} images but the frames are "
                                           f"{frame_w}x{frame_h}: another aspect ratio, so they cannot be resized "
                                           "onto the model's input")
        self.resize = self.frame_size != self.model_size
        self.shrink = frame_h > model_h

    def _prepare(self, frames: np.ndarray) -> np.ndarray:
        import cv2

        if not self.resize:
            return frames
        h, w = self.model_size
        interpolation = cv2.INTER_AREA if self.shrink else cv2.INTER_LINEAR
        return np.stack([cv2.resize(f, (w, h), interpolation=interpolation) for f in frames])

    def __call__(self, frames: np.ndarray) -> Predictions:
        """Predict on uint8 frames `(B, H, W)` (one batch: the caller chooses its size)."""
        import torch

        frames = np.asarray(frames)
        if frames.shape[1:] != self.frame_size:
            raise ValueError(f"frames must be {self.frame_size}, got {frames.shape[1:]}")
        batch = self._prepare(frames)
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(batch, dtype=np.float32) / 255.0).unsqueeze(1)
            logits = self.trained.model(x).numpy()
        u, v = decode_argmax(logits[:, 0])
        (frame_h, frame_w), (model_h, model_w) = self.frame_size, self.model_size
        u = (np.asarray(u, float) + 0.5) * (frame_w / model_w) - 0.5
        v = (np.asarray(v, float) + 0.5) * (frame_h / model_h) - 0.5
        return Predictions(u, v, sigmoid(logits[:, 0]).astype(np.float32), np.atleast_1d(led_probability(logits[:, 1])))
