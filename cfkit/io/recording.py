"""The recording contract (MCAP topics, schemas, times, metadata) and its crash-safe writer.

One MCAP file per sequence, protobuf encoding, Foxglove schemas where one exists so Foxglove and Rerun
open the files natively, cfkit's own messages (`cfkit/io/proto/cfkit/*.proto`) for the rest. Every schema
record carries the message's full FileDescriptorSet, so any MCAP tool decodes the files without cfkit.

Times are integer nanoseconds: `log_time` is when the host received the data, `publish_time` the source's
own time (capture time of a frame, motion-capture time of a pose, send time of a command). The MCAP
`sequence` of each `/observer/camera/image` message is the camera's frame counter.

A cut-off recording (crash, `kill -9`, power loss, full disk) loses at most the last second: the writer
closes its chunk and flushes (and by default fsyncs) whenever a second of log time has passed.

Over 400 lines: the topics, their schemas and the writer that enforces them are one contract, kept in one file.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as CameraCalibrationMsg
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import Message
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from cfkit import __version__
from cfkit.errors import OutputError
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import DroneState, LinkStats
from cfkit.io.proto.cfkit.ground_truth_pb2 import GroundTruth as GroundTruthMsg
from cfkit.io.proto.cfkit.led_state_pb2 import LedState
from cfkit.io.proto.cfkit.prediction_pb2 import Prediction as PredictionMsg
from cfkit.io.proto.cfkit.servo_state_pb2 import ServoState
from cfkit.io.proto.cfkit.setpoint_pb2 import Setpoint
from cfkit.io.proto.cfkit.telemetry_pb2 import Telemetry
from cfkit.io.proto.cfkit.tracking_error_pb2 import TrackingError
from cfkit.leds import led_states, shared_state

log = logging.getLogger(__name__)

PROFILE = "cfkit"
METADATA_NAME = "cfkit.sequence"

TOPIC_IMAGE = "/observer/camera/image"
TOPIC_CALIBRATION = "/observer/camera/calibration"
TOPIC_TF = "/tf"
TOPIC_MOCAP_TF = "/mocap/tf"
TOPIC_LED = "/target/led"
TOPIC_GROUND_TRUTH = "/sim/ground_truth"
# What Foxglove's Image panel draws over the frames: the true point with every frame, the predicted point and its
# confidence with every prediction (cfkit fly-track); two topics, as they are known at different times.
TOPIC_TRUTH_ANNOTATIONS = "/observer/camera/annotations/truth"
TOPIC_PREDICTION_ANNOTATIONS = "/observer/camera/annotations/prediction"
# cfkit fly-track adds these three.
TOPIC_PREDICTION = "/observer/prediction"
TOPIC_SERVO = "/observer/servo"
TOPIC_TRACKING_ERROR = "/track/error"
TOPIC_GAP8_RESULT = "/gap8/result"  # `cfkit console`: the result messages read off the GAP8's UART
TOPIC_GAP8_CONSOLE = "/gap8/console"  # ... and its printf lines
CAMERA_FRAME = "observer/camera"
WORLD_FRAME = "world"


def pose_topic(body: str) -> str:
    """`/mocap/<body>/pose`."""
    return f"/mocap/{body}/pose"


def setpoint_topic(drone: str) -> str:
    """`/<drone>/setpoint`."""
    return f"/{drone}/setpoint"


def telemetry_topic(drone: str) -> str:
    """`/<drone>/telemetry` (flights only: link, battery, state estimate, supervisor)."""
    return f"/{drone}/telemetry"


# Topic -> protobuf message type, for every topic of the contract.
SCHEMAS: dict[str, type[Message]] = {
    TOPIC_IMAGE: RawImage,
    TOPIC_CALIBRATION: CameraCalibrationMsg,
    TOPIC_TF: FrameTransform,
    TOPIC_MOCAP_TF: FrameTransform,
    pose_topic("target"): PoseInFrame,
    pose_topic("observer"): PoseInFrame,
    TOPIC_LED: LedState,
    setpoint_topic("target"): Setpoint,
    setpoint_topic("observer"): Setpoint,
    telemetry_topic("target"): Telemetry,
    telemetry_topic("observer"): Telemetry,
    TOPIC_GROUND_TRUTH: GroundTruthMsg,
    TOPIC_TRUTH_ANNOTATIONS: ImageAnnotations,
    TOPIC_PREDICTION: PredictionMsg,
    TOPIC_PREDICTION_ANNOTATIONS: ImageAnnotations,
    TOPIC_SERVO: ServoState,
    TOPIC_TRACKING_ERROR: TrackingError,
    TOPIC_GAP8_RESULT: PredictionMsg,
    TOPIC_GAP8_CONSOLE: Log,
}

FLUSH_INTERVAL_NS = 1_000_000_000
# The image overlay, as the Rerun views draw it (cfkit/viz/entities.py): a dot in a square outline, RGB 0-255.
TRUE_POINT_RGB = (40, 230, 40)
PREDICTED_POINT_RGB = (255, 40, 40)
MARKER_HALF_SIZE_PX = 11.0


@dataclass(frozen=True)
class SequenceMetadata:
    """The `cfkit.sequence` metadata record.

    Attributes:
        sequence_id: name of the sequence (e.g. `seq-0003`).
        exposure: exposure setting (name or index as the camera knows it).
        led_mode: LED schedule (`toggle`, `on`, `off`, `independent`).
        seed: seed of the trajectory and LED schedule (and of the simulator).
        simulated: recorded on the simulator.
        calibration: the observer camera's calibration.
        T_body_camera: the observer camera's extrinsics.
        environment: simulated room, or the lab's name.
        created_utc: wall-clock creation time (the only value that differs between identical runs).
        extra: further string values (drone URIs, body names, ...).
    """

    sequence_id: str
    exposure: str
    led_mode: str
    seed: int
    simulated: bool
    calibration: CameraCalibration
    T_body_camera: Transform
    environment: str = ""
    created_utc: str = ""
    extra: dict[str, str] = field(default_factory=dict)

    def to_record(self) -> dict[str, str]:
        """The MCAP metadata key/value strings."""
        record = {
            "sequence_id": self.sequence_id,
            "exposure": str(self.exposure),
            "led_mode": self.led_mode,
            "seed": str(self.seed),
            "simulated": "true" if self.simulated else "false",
            "cfkit_version": __version__,
            "environment": self.environment,
            "calibration": json.dumps(self.calibration.to_dict()),
            "T_body_camera": json.dumps(
                {"translation": self.T_body_camera.translation.tolist(),
                 "quaternion_xyzw": self.T_body_camera.quaternion.tolist()}
            ),
            "created_utc": self.created_utc,
        }
        record.update({k: str(v) for k, v in self.extra.items()})
        return record


def _timestamp(message: Message, time_ns: int) -> None:
    message.timestamp.FromNanoseconds(int(time_ns))


def image_message(image: np.ndarray, time_ns: int) -> RawImage:
    """A mono8 `foxglove.RawImage` of a uint8 `(h, w)` frame."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    message = RawImage(frame_id=CAMERA_FRAME, width=image.shape[1], height=image.shape[0], encoding="mono8",
                       step=image.shape[1], data=image.tobytes())
    _timestamp(message, time_ns)
    return message


def calibration_message(calibration: CameraCalibration, time_ns: int) -> CameraCalibrationMsg:
    """`foxglove.CameraCalibration` (plumb bob) of a calibration."""
    K = calibration.K
    P = np.hstack([K, np.zeros((3, 1))])
    message = CameraCalibrationMsg(
        frame_id=CAMERA_FRAME, width=calibration.width, height=calibration.height, distortion_model="plumb_bob",
        D=list(calibration.dist), K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(), P=P.ravel().tolist(),
    )
    _timestamp(message, time_ns)
    return message


def transform_message(
    parent: str, child: str, translation: np.ndarray, quaternion: np.ndarray, time_ns: int
) -> FrameTransform:
    """`foxglove.FrameTransform` giving the child frame's pose (`translation`, `(x, y, z, w)`) in the parent."""
    q, t = quaternion, translation
    message = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    message.translation.x, message.translation.y, message.translation.z = (float(v) for v in t)
    message.rotation.x, message.rotation.y, message.rotation.z, message.rotation.w = (float(v) for v in q)
    _timestamp(message, time_ns)
    return message


def pose_message(position: np.ndarray, quaternion: np.ndarray, time_ns: int) -> PoseInFrame:
    """`foxglove.PoseInFrame` in the world frame."""
    message = PoseInFrame(frame_id=WORLD_FRAME)
    p, q = message.pose.position, message.pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    q.x, q.y, q.z, q.w = (float(v) for v in quaternion)
    _timestamp(message, time_ns)
    return message


def led_message(bitmask: int, time_ns: int) -> LedState:
    """`cfkit.LedState` of a `led.bitmask` value."""
    fl, fr, bl, br = led_states(bitmask)
    message = LedState(bitmask=int(bitmask), front_left=fl, front_right=fr, back_left=bl, back_right=br,
                       shared=shared_state(bitmask))
    _timestamp(message, time_ns)
    return message


def setpoint_message(
    mode: str,
    time_ns: int,
    position: np.ndarray | None = None,
    velocity: np.ndarray | None = None,
    yaw: float = 0.0,
    duration_s: float = 0.0,
) -> Setpoint:
    """`cfkit.Setpoint`; `mode` is a `Setpoint.Mode` name (`POSITION`, `VELOCITY`, `TAKEOFF`, ...)."""
    message = Setpoint(frame_id=WORLD_FRAME, mode=Setpoint.Mode.Value(mode), yaw=float(yaw), duration=float(duration_s))
    if position is not None:
        message.x, message.y, message.z = (float(v) for v in position)
    if velocity is not None:
        message.vx, message.vy, message.vz = (float(v) for v in velocity)
    _timestamp(message, time_ns)
    return message


def ground_truth_message(
    frame_id: int,
    u: float,
    v: float,
    visible: bool,
    distance_m: float,
    T_camera_target: Transform,
    led: int,
    exposure: int,
    time_ns: int,
) -> GroundTruthMsg:
    """`cfkit.GroundTruth` of one simulated frame."""
    t = T_camera_target.translation
    q = T_camera_target.quaternion
    message = GroundTruthMsg(frame_id=int(frame_id), u=float(u), v=float(v), visible=bool(visible),
                             distance=float(distance_m), x=t[0], y=t[1], z=t[2], qx=q[0], qy=q[1], qz=q[2], qw=q[3],
                             led=int(led), exposure=int(exposure))
    _timestamp(message, time_ns)
    return message


def prediction_message(frame_id: int, u: float, v: float, confidence: float, led_probability: float, model: str,
                       inference_s: float, time_ns: int) -> PredictionMsg:
    """`cfkit.Prediction` of one frame (`time_ns`: the frame's capture time)."""
    message = PredictionMsg(frame_id=int(frame_id), u=float(u), v=float(v), confidence=float(confidence),
                            led_probability=float(led_probability), model=model, inference_time=float(inference_s))
    _timestamp(message, time_ns)
    return message


def log_message(text: str, name: str, time_ns: int) -> Log:
    """A `foxglove.Log` line at level INFO from `name` (a device's console)."""
    message = Log(level=Log.Level.INFO, message=text, name=name)
    _timestamp(message, time_ns)
    return message


def servo_message(mode: int, kind: int, time_ns: int, *, err_u: float = 0.0, err_v: float = 0.0,
                  velocity: np.ndarray | None = None, position: np.ndarray | None = None, yaw: float = 0.0,
                  prediction_age_s: float = 0.0, frame_id: int = 0, latency_s: float = 0.0,
                  source: str = "ground", track_status: int | None = None, track_outcome: int | None = None,
                  track_point: tuple[float, float] = (0.0, 0.0)) -> ServoState:
    """`cfkit.ServoState`; `mode` and `kind` are the values of `cfkit.track.servo.Mode` and `SetpointKind`,
    `track_status` and `track_outcome` those of `cfkit.track.tracker.Status` and `Outcome` (None: no tracker, or
    no prediction in this update), `track_point` the filter's image point (px)."""
    message = ServoState(mode=int(mode), kind=int(kind), err_u=float(err_u), err_v=float(err_v), yaw=float(yaw),
                         prediction_age=float(prediction_age_s), frame_id=int(frame_id), latency=float(latency_s),
                         source=source)
    # The message's enums keep 0 for "none": each is the tracker's value plus one.
    if track_status is not None:
        message.track_status = int(track_status) + 1
        message.track_u, message.track_v = (float(v) for v in track_point)
    if track_outcome is not None:
        message.track_outcome = int(track_outcome) + 1
    if velocity is not None:
        message.vx, message.vy, message.vz = (float(v) for v in velocity)
    if position is not None:
        message.x, message.y, message.z = (float(v) for v in position)
    _timestamp(message, time_ns)
    return message


def servo_track_outcome(message: ServoState) -> int | None:
    """The `cfkit.track.tracker.Outcome` value a `servo_message` carries (None: no tracker or no prediction)."""
    return message.track_outcome - 1 if message.track_outcome else None


def tracking_error_message(time_ns: int, trajectory_time_s: float, target: np.ndarray, observer: np.ndarray,
                           ideal: np.ndarray, observer_plane: np.ndarray, ideal_plane: np.ndarray,
                           off_plane_m: float) -> TrackingError:
    """`cfkit.TrackingError`: measured and ideal positions (world, m) and plane coordinates `(y, z)`, m."""
    dy, dz = (float(a - b) for a, b in zip(observer_plane, ideal_plane, strict=True))
    message = TrackingError(trajectory_time=float(trajectory_time_s), error=float(np.hypot(dy, dz)), error_y=dy,
                            error_z=dz, off_plane=float(off_plane_m))
    message.target_x, message.target_y, message.target_z = (float(v) for v in target)
    message.observer_x, message.observer_y, message.observer_z = (float(v) for v in observer)
    message.ideal_x, message.ideal_y, message.ideal_z = (float(v) for v in ideal)
    message.observer_plane_y, message.observer_plane_z = (float(v) for v in observer_plane)
    message.ideal_plane_y, message.ideal_plane_z = (float(v) for v in ideal_plane)
    _timestamp(message, time_ns)
    return message


def _color(message: Message, rgb: tuple[int, int, int], alpha: float = 1.0) -> None:
    message.r, message.g, message.b = (c / 255.0 for c in rgb)
    message.a = alpha


def point_annotations(uv: tuple[float, float] | None, rgb: tuple[int, int, int], time_ns: int,
                      text: str = "") -> ImageAnnotations:
    """`foxglove.ImageAnnotations` of one image point (px, OpenCV convention) stamped like its frame.

    A dot in a square outline (the target itself stays visible) and `text` beside it. Without a point (None or not
    finite) there are no shapes, so Foxglove clears the last one, and the text goes to the top-left corner.
    """
    message = ImageAnnotations()
    _timestamp(message, time_ns)
    h = MARKER_HALF_SIZE_PX
    at = (4.0, 4.0)
    if uv is not None and all(math.isfinite(c) for c in uv):
        u, v = (float(c) for c in uv)
        at = (u + h + 2.0, v - h)
        for kind, corners, thickness in ((PointsAnnotation.POINTS, [(u, v)], 4.0),
                                         (PointsAnnotation.LINE_LOOP,
                                          [(u - h, v - h), (u + h, v - h), (u + h, v + h), (u - h, v + h)], 1.5)):
            shape = message.points.add(type=kind, thickness=thickness)
            _timestamp(shape, time_ns)
            for x, y in corners:
                shape.points.add(x=x, y=y)
            _color(shape.outline_color, rgb)
            _color(shape.fill_color, rgb)
    if text:
        label = message.texts.add(text=text, font_size=12.0)
        _timestamp(label, time_ns)
        label.position.x, label.position.y = at
        _color(label.text_color, rgb)
        _color(label.background_color, (0, 0, 0), 0.6)
    return message


def telemetry_message(link: LinkStats, state: DroneState | None, time_ns: int) -> Telemetry:
    """`cfkit.Telemetry` of a drone's link figures and its latest state (None: no fresh state at hand)."""
    message = Telemetry(connected=bool(link.connected), link_quality=float(link.quality),
                        latency=float(link.latency_ms) / 1e3, pings_sent=int(link.pings_sent),
                        pings_lost=int(link.pings_lost), has_state=state is not None)
    if state is not None:
        message.x, message.y, message.z = (float(v) for v in state.position)
        message.yaw, message.battery = float(state.yaw), float(state.battery_v)
        message.supervisor = int(state.supervisor)
    _timestamp(message, time_ns)
    return message


class RecordingWriter:
    """Writes one sequence to an MCAP file; a context manager, so the file is finished whatever happens.

    Args:
        path: output file (must not exist).
        metadata: the `cfkit.sequence` record.
        fsync: fsync after each flush (survives power loss; a few ms per second of recording).
        compression: `zstd`, `lz4` or `none`.
        chunk_size: bytes of uncompressed messages per chunk (a chunk also closes every second).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: SequenceMetadata,
        fsync: bool = True,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
    ):
        self.path = Path(path)
        self.metadata = metadata
        self.fsync = fsync
        self.compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                            "none": CompressionType.NONE}[compression]
        self.chunk_size = chunk_size
        self._file = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[type[Message], int] = {}
        self._last_flush_ns: int | None = None
        self._lock = threading.Lock()
        self.message_count = 0
        self.failed: OutputError | None = None

    def __enter__(self) -> RecordingWriter:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Create the file and write the header and metadata."""
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        except FileExistsError as exc:
            raise OutputError(self.path, "it already exists; recordings are never overwritten") from exc
        except OSError as exc:
            raise OutputError(self.path, exc.strerror or str(exc)) from exc
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=self.compression)
        self._guard(lambda: self._writer.start(profile=PROFILE, library=f"cfkit/{__version__}"))
        self._guard(lambda: self._writer.add_metadata(METADATA_NAME, self.metadata.to_record()))
        self._sync()

    def write(self, topic: str, message: Message, log_time_ns: int, publish_time_ns: int, sequence: int = 0) -> None:
        """Write one message; `topic` must be one of the contract's (`SCHEMAS`)."""
        if self._writer is None:
            raise RuntimeError("RecordingWriter is not open")
        if self.failed is not None:
            raise self.failed
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                channel = self._register(topic, type(message))
            data = message.SerializeToString()
            self._guard(lambda: self._writer.add_message(channel, int(log_time_ns), data, int(publish_time_ns),
                                                         int(sequence)))
            self.message_count += 1
            if self._last_flush_ns is None:
                self._last_flush_ns = int(log_time_ns)
            elif log_time_ns - self._last_flush_ns >= FLUSH_INTERVAL_NS:
                self._flush(int(log_time_ns))

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        """Write a further metadata record (e.g. how a flight ended), flushed to disk at once."""
        if self._writer is None:
            raise RuntimeError("RecordingWriter is not open")
        if self.failed is not None:
            raise self.failed
        with self._lock:
            self._guard(lambda: self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()}))
            self._flush(self._last_flush_ns)

    def _register(self, topic: str, message_type: type[Message]) -> int:
        expected = SCHEMAS.get(topic)
        if expected is not None and expected is not message_type:
            raise TypeError(f"topic {topic} carries {expected.DESCRIPTOR.full_name}, not "
                            f"{message_type.DESCRIPTOR.full_name}")
        schema = self._schemas.get(message_type)
        if schema is None:
            schema = register_schema(self._writer, message_type)
            self._schemas[message_type] = schema
        channel = self._writer.register_channel(topic, "protobuf", schema)
        self._channels[topic] = channel
        return channel

    def flush(self) -> None:
        """Close the chunk in progress and push it to disk now."""
        with self._lock:
            self._flush(self._last_flush_ns)

    def _flush(self, now_ns: int | None) -> None:
        self._guard(self._writer.flush)
        self._sync()
        self._last_flush_ns = now_ns

    def _sync(self) -> None:
        def sync() -> None:
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())

        self._guard(sync)

    def _guard(self, action) -> None:
        try:
            action()
        except OSError as exc:
            self.failed = OutputError(
                self.path, f"{exc.strerror or exc} while recording; everything up to the last flush (at most "
                "1 s ago) is on disk: run `cfkit recover` on it")
            raise self.failed from exc

    def close(self) -> None:
        """Finish the file (summary, indexes, footer). Idempotent; after a write error it leaves the file as is."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            if self.failed is None:
                writer.finish()
        except OSError as exc:
            log.error("could not finish %s (%s); recover it with `cfkit recover`", self.path, exc)
        finally:
            with contextlib.suppress(OSError):
                self._file.close()
