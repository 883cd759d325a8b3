"""The live viewer's side of a tracking flight: in ground mode a frame waits for its prediction, so the viewer
draws both together (`TrackListener`), and what it draws of a prediction (`ViewPrediction`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfkit.flight.status import FlightListener
from cfkit.io.ports import CameraFrame
from cfkit.track.inference import FramePrediction


@dataclass(frozen=True)
class ViewPrediction:
    """What a live viewer draws of a prediction (the fields `cfkit.viz.entities.log_frame` reads)."""

    u: float
    v: float
    position_prob: np.ndarray
    led_prob: float


class TrackListener:
    """Passes everything on to the flight's listener, except that in ground mode the frames wait for their
    prediction (so the viewer shows both together)."""

    def __init__(self, listener: FlightListener, hold_frames: bool):
        self.listener = listener
        self.hold_frames = hold_frames
        self.truths: dict[int, tuple[float, float] | None] = {}

    def camera(self, *args, **kwargs):
        return self.listener.camera(*args, **kwargs)

    def frame(self, image, capture_ns, frame_id=None, truth=None):
        if not self.hold_frames:
            return self.listener.frame(image, capture_ns, frame_id, truth=truth)
        if len(self.truths) > 64:
            self.truths.clear()
        self.truths[frame_id] = truth
        return None

    def predicted(self, frame: CameraFrame, prediction: FramePrediction) -> None:
        truth = self.truths.pop(frame.frame_id, None)
        shown = None
        if prediction.position_prob is not None:
            shown = ViewPrediction(prediction.u_px, prediction.v_px, prediction.position_prob,
                                   prediction.led_probability)
        self.listener.frame(frame.image, frame.capture_time_ns, frame.frame_id, truth=truth, prediction=shown)

    def pose(self, *args, **kwargs):
        return self.listener.pose(*args, **kwargs)

    def led(self, *args, **kwargs):
        return self.listener.led(*args, **kwargs)

    def setpoint(self, *args, **kwargs):
        return self.listener.setpoint(*args, **kwargs)

    def scalar(self, *args, **kwargs):
        return self.listener.scalar(*args, **kwargs)
