"""What one recorded sequence writes, topic by topic (`SequenceRecorder`), and the setpoint it records.

Shared by every flight (`cfkit record`, `cfkit fly-track`) and by `cfkit sim generate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.io import recording as rec
from cfkit.io.ports import DroneState, LinkStats
from cfkit.io.recording import RecordingWriter


@dataclass(frozen=True)
class DroneSetpoint:
    """Where a drone should be at one instant: position (m), velocity feed-forward (m/s), yaw (rad)."""

    position: np.ndarray
    velocity: np.ndarray
    yaw: float


class SequenceRecorder:
    """Typed writes of the recording contract onto a `RecordingWriter`.

    Args:
        writer: an open writer.
    """

    def __init__(self, writer: RecordingWriter):
        self.writer = writer
        self.frames = 0

    def camera_setup(self, calibration: CameraCalibration, T_body_camera: Transform, time_ns: int) -> None:
        """Calibration on its topic and the camera extrinsics on `/tf` (at start, and again on change)."""
        self.writer.write(rec.TOPIC_CALIBRATION, rec.calibration_message(calibration, time_ns), time_ns, time_ns)
        tf = rec.transform_message("observer", rec.CAMERA_FRAME, T_body_camera.translation, T_body_camera.quaternion,
                                   time_ns)
        self.writer.write(rec.TOPIC_TF, tf, time_ns, time_ns)

    def frame(self, image: np.ndarray, frame_id: int, capture_ns: int, receive_ns: int,
              truth: tuple[float, float] | None = None) -> None:
        """One camera frame, and the target's image point `truth` (None: not in view, or not known) drawn over it
        for Foxglove, with the same times and sequence; `frame_id` becomes the messages' MCAP sequence number."""
        self.writer.write(rec.TOPIC_IMAGE, rec.image_message(image, capture_ns), receive_ns, capture_ns, frame_id)
        self.writer.write(rec.TOPIC_TRUTH_ANNOTATIONS, rec.point_annotations(truth, rec.TRUE_POINT_RGB, capture_ns),
                          receive_ns, capture_ns, frame_id)
        self.frames += 1

    def prediction(self, frame_id: int, u: float, v: float, confidence: float, led_probability: float, model: str,
                   inference_s: float, time_ns: int, log_ns: int) -> None:
        """A network's prediction (`time_ns`: its frame's capture time; `log_ns`: when it was made), and its point
        and confidence drawn over that frame for Foxglove."""
        self.writer.write(rec.TOPIC_PREDICTION, rec.prediction_message(frame_id, u, v, confidence, led_probability,
                                                                       model, inference_s, time_ns), log_ns, time_ns)
        text = f"conf {confidence:.2f}  LED {led_probability:.2f}"
        self.writer.write(rec.TOPIC_PREDICTION_ANNOTATIONS,
                          rec.point_annotations((u, v), rec.PREDICTED_POINT_RGB, time_ns, text), log_ns, time_ns)

    def pose(self, body: str, position: np.ndarray, quaternion: np.ndarray, capture_ns: int, receive_ns: int) -> None:
        """A motion-capture pose, plus the same as a world -> body transform for 3D viewers."""
        self.writer.write(rec.pose_topic(body), rec.pose_message(position, quaternion, capture_ns), receive_ns,
                          capture_ns)
        self.writer.write(rec.TOPIC_MOCAP_TF, rec.transform_message(rec.WORLD_FRAME, body, position, quaternion,
                                                                    capture_ns), receive_ns, capture_ns)

    def led(self, bitmask: int, time_ns: int) -> None:
        """A `led.bitmask` command at the time it was sent."""
        self.writer.write(rec.TOPIC_LED, rec.led_message(bitmask, time_ns), time_ns, time_ns)

    def setpoint(self, drone: str, setpoint: DroneSetpoint, time_ns: int, mode: str = "POSITION") -> None:
        """A streamed setpoint (or a high-level command with `mode`)."""
        self.writer.write(rec.setpoint_topic(drone),
                          rec.setpoint_message(mode, time_ns, setpoint.position, setpoint.velocity, setpoint.yaw),
                          time_ns, time_ns)

    def telemetry(self, drone: str, link: LinkStats, state: DroneState | None, time_ns: int) -> None:
        """A drone's link figures and latest state, sampled at `time_ns`."""
        self.writer.write(rec.telemetry_topic(drone), rec.telemetry_message(link, state, time_ns), time_ns, time_ns)

    def command(self, drone: str, mode: str, time_ns: int, position: np.ndarray | None = None, yaw: float = 0.0,
                duration_s: float = 0.0) -> None:
        """A high-level command (`TAKEOFF`, `LAND`, `GO_TO`, `HOVER`, `STOP`)."""
        self.writer.write(rec.setpoint_topic(drone),
                          rec.setpoint_message(mode, time_ns, position, None, yaw, duration_s), time_ns, time_ns)
