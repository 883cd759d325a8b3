"""The network on the observer's frames, for the ground-mode tracking loop: tracking's glue over the shared
float predictor (`cfkit.learn.predict`) and the int8 reference (`cfkit.deploy.intmodel`, bit-exact with the
GAP8 core), both answering with what the GAP8 sends.

A `FramePredictor` takes one uint8 camera frame and returns a `FramePrediction` in the frame's pixels:
the argmax cell's centre, the confidence (sigmoid of the position map's maximum: the servo's "seen" test),
the LED probability (mean of the sigmoid LED map), and the map's highest local peaks (`decode_peaks`), from
which the tracker takes the one that continues its track (the GAP8 sends the argmax alone). Both networks get
the frame as the GAP8 does (`cfkit.learn.predict.camera_input`) and map the point back with `to_frame`.

torch is imported when a float predictor is built, not with this module.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from cfkit.deploy.intmodel import POSITION_FRAC, Q16_ONE, IntegerModel, decode_integer, run_integer, sigmoid_q16
from cfkit.errors import ConfigError, InputError
from cfkit.learn.decode import decode_peaks
from cfkit.learn.model import STRIDE
from cfkit.learn.predict import FloatPredictor, camera_input, check_aspect, to_frame

CAMERA_FRAMES = "the camera sends"  # how an aspect-ratio error names the frames


@dataclass(frozen=True)
class FramePrediction:
    """The network's answer for one frame.

    Attributes:
        u_px: predicted target point, px of the camera frame.
        v_px: predicted target point, px of the camera frame.
        confidence: sigmoid of the position map's maximum, 0-1.
        led_probability: LED-on probability, 0-1.
        inference_s: time the prediction took on this host, s.
        position_prob: the position map (sigmoid, `(h, w)` cells) for viewers, or None.
        peaks: the map's highest local peaks `(u_px, v_px, confidence)`, highest first (the first is the argmax);
            empty where the predictor has no map.
    """

    u_px: float
    v_px: float
    confidence: float
    led_probability: float
    inference_s: float = 0.0
    position_prob: np.ndarray | None = None
    peaks: tuple[tuple[float, float, float], ...] = ()


def frame_peaks(position_prob: np.ndarray, frame_size: tuple[int, int], model_size: tuple[int, int],
                stride: int = STRIDE) -> tuple[tuple[float, float, float], ...]:
    """`decode_peaks` of a position map (probabilities) in the frame's pixels."""
    (frame_h, frame_w), (model_h, model_w) = frame_size, model_size
    return tuple((to_frame(u, frame_w, model_w), to_frame(v, frame_h, model_h), p)
                 for u, v, p in decode_peaks(position_prob, stride=stride))


class FramePredictor(Protocol):
    """Predicts the target's image position in one camera frame."""

    name: str  # "float", "int8", or another label for the recording

    def __call__(self, frame: np.ndarray) -> FramePrediction: ...


class FloatFramePredictor:
    """The trained PyTorch model (`cfkit.learn.predict.FloatPredictor`) one frame at a time.

    Args:
        run_dir: a run directory of `cfkit train`.
        frame_size: `(height, width)` of the camera frames.

    Raises:
        InputError: not a run directory, corrupt weights, or a network for another aspect ratio.
    """

    name = "float"

    def __init__(self, run_dir: str | Path, frame_size: tuple[int, int]):
        from cfkit.learn.run import load_trained

        self.predictor = FloatPredictor(load_trained(run_dir), frame_size, frames=CAMERA_FRAMES)

    def __call__(self, frame: np.ndarray) -> FramePrediction:
        began = time.perf_counter()
        p = self.predictor(np.asarray(frame)[None])
        return FramePrediction(u_px=float(p.u[0]), v_px=float(p.v[0]), confidence=float(p.confidence[0]),
                               led_probability=float(p.led_prob[0]), inference_s=time.perf_counter() - began,
                               position_prob=p.position_prob[0],
                               peaks=frame_peaks(p.position_prob[0], self.predictor.frame_size,
                                                 self.predictor.model_size))


class Int8Predictor:
    """The integer network (numpy reference, bit-exact with the GAP8's C core), decoded with integers.

    Args:
        model: the integer network.
        frame_size: `(height, width)` of the camera frames.

    Raises:
        InputError: a network for another aspect ratio.
    """

    name = "int8"

    def __init__(self, model: IntegerModel, frame_size: tuple[int, int]):
        self.model = model
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.model_size = model.in_size
        check_aspect(Path(f"<{model.variant} int8 network>"), self.frame_size, self.model_size, CAMERA_FRAMES)

    def __call__(self, frame: np.ndarray) -> FramePrediction:
        began = time.perf_counter()
        maps = run_integer(self.model, camera_input(frame, self.model_size))
        result = decode_integer(maps, self.model.stride, self.model.logit_frac_bits)
        (frame_h, frame_w), (model_h, model_w) = self.frame_size, self.model_size
        prob = sigmoid_q16(maps[0], self.model.logit_frac_bits) / Q16_ONE
        return FramePrediction(
            u_px=to_frame(result.u_q4 / POSITION_FRAC, frame_w, model_w),
            v_px=to_frame(result.v_q4 / POSITION_FRAC, frame_h, model_h),
            confidence=result.confidence_q16 / Q16_ONE, led_probability=result.led_q16 / Q16_ONE,
            inference_s=time.perf_counter() - began, position_prob=prob.astype(np.float32),
            peaks=frame_peaks(prob, self.frame_size, self.model_size, self.model.stride),
        )


def make_predictor(run_dir: str | Path | None, frame_size: tuple[int, int], int8: bool = False,
                   blob: str | Path | None = None) -> FramePredictor:
    """The float model of `run_dir`, or (`int8`) its integer network from `find_blob`.

    Raises:
        ConfigError: no run directory for the float model, or no blob for the int8 one.
        InputError: the run or the blob is unreadable or for another aspect ratio.
    """
    if int8:
        from cfkit.deploy.blob import find_blob, load_blob

        return Int8Predictor(load_blob(find_blob(run_dir, blob)), frame_size)
    if run_dir is None:
        raise ConfigError("--model RUN is required in ground mode (the network that localizes the target)")
    return FloatFramePredictor(run_dir, frame_size)


def held_out_residuals(run_dir: str | Path, frame_size: tuple[int, int]) -> np.ndarray | None:
    """A run's residuals on its test split, from the `predictions.npz` that `cfkit eval` writes: predicted minus
    true image points of the frames with the target in view, scaled to a camera frame of `frame_size`.

    Args:
        run_dir: the run directory.
        frame_size: the camera frame's (height, width), px.

    Returns:
        `(n, 2)` residuals, px of the camera frame; None when the run was not evaluated (or saw no target).

    Raises:
        InputError: its `config.json` or `predictions.npz` is unreadable.
    """
    from cfkit.learn.run import predictions_file, read_config, read_predictions

    table = read_predictions(Path(run_dir))
    if table is None:
        return None
    path = Path(run_dir) / predictions_file()
    height, width = read_config(Path(run_dir), require=("image_size",))["image_size"]
    missing = [name for name in ("u", "v", "u_hat", "v_hat", "visible") if name not in table]
    if missing:
        raise InputError(path, f"no {', '.join(missing)} in these predictions")
    seen = np.asarray(table["visible"], bool)
    err = np.stack([(table["u_hat"] - table["u"])[seen] * (frame_size[1] / width),
                    (table["v_hat"] - table["v"])[seen] * (frame_size[0] / height)], axis=1)
    return err if len(err) else None
