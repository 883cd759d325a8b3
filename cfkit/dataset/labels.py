"""From one recording to labelled frames: read it once, synchronise the poses to the frames, project.

For every camera frame (at its capture time, the message's publish time):
- both drones' poses are interpolated from the motion-capture samples around it (linear for position,
  SLERP for orientation); a frame whose nearest samples before and after are further apart than the
  maximum gap (or lie on one side only) is excluded and counted;
- the target's pose in the camera frame comes from the observer's pose and the camera extrinsics on `/tf`,
  its image position through the recorded calibration with distortion;
- the LED label is the shared state of the last `led.bitmask` command before the frame, or -1 (unknown)
  within a guard band around each switch, which also absorbs the delay until the LEDs really change.
The simulator's `/sim/ground_truth` is read only to check these labels, never to make them.
"""

from __future__ import annotations

import hashlib
import json
from array import array
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as CameraCalibrationMsg
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from cfkit.errors import InputError
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform, matrix_to_quat, quat_to_matrix, slerp
from cfkit.io import recording as rec
from cfkit.io.proto.cfkit.ground_truth_pb2 import GroundTruth
from cfkit.io.proto.cfkit.led_state_pb2 import LedState
from cfkit.io.recording_reader import RecordedMessage, Recording, open_recording

EXCLUDED_MOCAP_GAP = "mocap gap"
EXCLUDED_BAD_IMAGE = "image not mono8 or of another size"


@dataclass
class Poses:
    """Motion-capture samples of one body: capture times (ns), positions `(M, 3)`, quaternions `(M, 4)`."""

    times_ns: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray


@dataclass
class SequenceData:
    """What `cfkit split` needs from one recording, read in one pass."""

    path: Path
    sha256: str
    metadata: dict[str, str]
    truncated: bool
    calibration: CameraCalibration | None
    T_body_camera: Transform
    capture_ns: np.ndarray
    frame_ids: np.ndarray
    images: list[np.ndarray]
    poses: dict[str, Poses]
    led_times_ns: np.ndarray
    led_bitmasks: np.ndarray
    led_shared: np.ndarray
    ground_truth: dict[int, tuple[float, float, bool, int]] = field(default_factory=dict)
    bad_images: int = 0

    @property
    def image_size(self) -> tuple[int, int]:
        return self.calibration.height, self.calibration.width


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# The topics a label needs: `cfkit split` refuses a recording without any of them.
LABEL_TOPICS = (rec.TOPIC_IMAGE, rec.pose_topic("target"), rec.pose_topic("observer"), rec.TOPIC_LED,
                rec.TOPIC_CALIBRATION, rec.TOPIC_TF)


def read_sequence(
    path: str | Path,
    images: bool = True,
    required: tuple[str, ...] = LABEL_TOPICS,
    checksum: bool = True,
    visit: Mapping[str, Callable[[RecordedMessage], None]] | None = None,
) -> SequenceData:
    """Read everything `cfkit split` needs from a recording (a cut-off file is read up to its break).

    Args:
        path: the recording.
        images: also read the camera frames (with their capture times and frame ids); without them only the
            small topics are read (poses, LED commands, calibration, extrinsics), so a caller can stream the
            frames itself without holding them in memory (`cfkit replay`).
        required: topics whose absence is an error. A missing optional topic leaves its field empty (no pose
            samples, no LED commands), or `None` for the calibration; missing extrinsics fall back to the
            metadata's `T_body_camera`, then to the identity.
        checksum: compute the file's sha256 (`SequenceData.sha256` is empty otherwise).
        visit: further topics to read in the same pass, each with a function that gets its messages in file
            order.

    Raises:
        InputError: not a recording, or a required topic is missing.
    """
    recording = open_recording(path)
    path = recording.path
    frames, capture, frame_ids = [], [], []
    # Compact buffers (8 bytes a value) instead of tuples (about 300 bytes a sample): an hour at 100 Hz is
    # 720,000 samples.
    poses: dict[str, tuple[array, array]] = {"target": (array("q"), array("d")), "observer": (array("q"), array("d"))}
    leds: list[tuple[int, int, int]] = []
    truth: dict[int, tuple[float, float, bool, int]] = {}
    calibration_msg = tf_msg = None
    size = None
    bad = 0
    pose_topics = {rec.pose_topic(body): body for body in poses}
    wanted = [*pose_topics, rec.TOPIC_LED, rec.TOPIC_GROUND_TRUTH, rec.TOPIC_CALIBRATION, rec.TOPIC_TF]
    if images:
        wanted.append(rec.TOPIC_IMAGE)
    visit = dict(visit or {})
    wanted += [topic for topic in visit if topic not in wanted]
    for message in recording.messages(wanted):
        topic = message.topic
        if topic in visit:
            visit[topic](message)
        if topic == rec.TOPIC_IMAGE:
            image = RawImage.FromString(message.data)
            shape = (image.height, image.width)
            if size is None:
                size = shape
            if image.encoding not in ("mono8", "8UC1") or shape != size or len(image.data) < image.height * image.step:
                bad += 1
                continue
            pixels = np.frombuffer(image.data, np.uint8).reshape(image.height, image.step)[:, : image.width]
            frames.append(pixels)
            capture.append(message.publish_time_ns)
            frame_ids.append(message.sequence)
        elif topic in pose_topics:
            pose = PoseInFrame.FromString(message.data).pose
            p, q = pose.position, pose.orientation
            times, values = poses[pose_topics[topic]]
            times.append(message.publish_time_ns)
            values.extend((p.x, p.y, p.z, q.x, q.y, q.z, q.w))
        elif topic == rec.TOPIC_LED:
            led = LedState.FromString(message.data)
            leds.append((message.publish_time_ns, led.bitmask, led.shared))
        elif topic == rec.TOPIC_GROUND_TRUTH:
            gt = GroundTruth.FromString(message.data)
            truth[gt.frame_id] = (gt.u, gt.v, gt.visible, gt.led)
        elif topic == rec.TOPIC_CALIBRATION and calibration_msg is None:
            calibration_msg = CameraCalibrationMsg.FromString(message.data)
        elif topic == rec.TOPIC_TF and tf_msg is None:
            candidate = FrameTransform.FromString(message.data)
            if candidate.child_frame_id == rec.CAMERA_FRAME:
                tf_msg = candidate
    found = {rec.TOPIC_IMAGE: bool(frames) or not images, rec.pose_topic("target"): bool(poses["target"][0]),
             rec.pose_topic("observer"): bool(poses["observer"][0]), rec.TOPIC_LED: bool(leds),
             rec.TOPIC_CALIBRATION: calibration_msg is not None, rec.TOPIC_TF: tf_msg is not None}
    missing = [t for t in required if not found.get(t, True)]
    if missing:
        raise InputError(path, f"missing topic {', '.join(missing)} (cfkit split needs the camera, both drones' "
                               "poses, the LED commands, the calibration and /tf)" if required == LABEL_TOPICS
                         else f"missing topic {', '.join(missing)}")
    calibration = None
    if calibration_msg is not None:
        K = np.array(calibration_msg.K).reshape(3, 3)
        calibration = CameraCalibration(calibration_msg.width, calibration_msg.height, K[0, 0], K[1, 1], K[0, 2],
                                        K[1, 2], tuple(list(calibration_msg.D)[:5]))
        if size is not None and size != (calibration.height, calibration.width):
            raise InputError(path, f"images are {size[1]}x{size[0]} but the calibration is for "
                                   f"{calibration.width}x{calibration.height}")
    metadata = sequence_metadata(recording)
    if tf_msg is not None:
        t, r = tf_msg.translation, tf_msg.rotation
        T_body_camera = Transform.from_pose([t.x, t.y, t.z], [r.x, r.y, r.z, r.w])
    else:
        T_body_camera = _metadata_extrinsics(metadata)

    def as_poses(samples: tuple[array, array]) -> Poses:
        times = np.frombuffer(samples[0], np.int64) if len(samples[0]) else np.zeros(0, np.int64)
        values = (np.frombuffer(samples[1], np.float64) if len(samples[1]) else np.zeros(0)).reshape(-1, 7)
        order = np.argsort(times, kind="stable")
        return Poses(times[order], values[order, 0:3], values[order, 3:7])

    led_array = np.array(sorted(leds), dtype=np.int64).reshape(-1, 3)
    return SequenceData(
        path=path, sha256=file_sha256(path) if checksum else "", metadata=metadata, truncated=recording.truncated,
        calibration=calibration, T_body_camera=T_body_camera, capture_ns=np.array(capture, np.int64),
        frame_ids=np.array(frame_ids, np.int64), images=frames,
        poses={body: as_poses(samples) for body, samples in poses.items()},
        led_times_ns=led_array[:, 0], led_bitmasks=led_array[:, 1], led_shared=led_array[:, 2],
        ground_truth=truth, bad_images=bad,
    )


def sequence_metadata(recording: Recording) -> dict[str, str]:
    """A recording's `cfkit.sequence` metadata record (empty when it has none)."""
    return recording.metadata().get(rec.METADATA_NAME, {})


def _metadata_extrinsics(metadata: dict[str, str]) -> Transform:
    """The camera extrinsics of the `cfkit.sequence` metadata, or the identity when it has none."""
    try:
        data = json.loads(metadata["T_body_camera"])
        return Transform.from_pose(data["translation"], data["quaternion_xyzw"])
    except (KeyError, TypeError, ValueError):
        return Transform.identity()


def interpolate(poses: Poses, query_ns: np.ndarray, max_gap_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at `query_ns`: linear position, SLERP orientation, between the samples just before and after.

    Returns:
        `(positions (Q, 3), quaternions (Q, 4), ok (Q,))`; `ok` is False where there is no sample on one side
        or the two around the query are more than `max_gap_ns` apart (a gap is never bridged).
    """
    times = poses.times_ns
    query_ns = np.asarray(query_ns, dtype=np.int64)
    if len(times) == 0:  # no samples at all (a recording without this body): nothing is known
        nan = np.full((len(query_ns), 3), np.nan)
        return nan, np.full((len(query_ns), 4), np.nan), np.zeros(len(query_ns), bool)
    after = np.searchsorted(times, query_ns, side="left")
    exact = (after < len(times)) & (times[np.minimum(after, len(times) - 1)] == query_ns)
    before = np.where(exact, after, after - 1)  # an exact hit uses that sample alone
    ok = (before >= 0) & (after < len(times))
    b = np.clip(before, 0, len(times) - 1)
    a = np.clip(after, 0, len(times) - 1)
    span = times[a] - times[b]
    ok &= span <= max_gap_ns
    alpha = np.where(span > 0, (query_ns - times[b]) / np.maximum(span, 1), 0.0)
    positions = poses.positions[b] + alpha[:, None] * (poses.positions[a] - poses.positions[b])
    quaternions = slerp(poses.quaternions[b], poses.quaternions[a], alpha)
    return positions, quaternions, ok


@dataclass
class FrameLabels:
    """Labels of the frames of one sequence (arrays of one row per frame)."""

    u: np.ndarray
    v: np.ndarray
    visible: np.ndarray
    distance: np.ndarray
    pose: np.ndarray  # (N, 7): target position (m) and quaternion (x, y, z, w) in the camera frame
    led: np.ndarray  # int8: 1 on, 0 off, -1 unknown
    keep: np.ndarray  # frame has complete labels
    excluded: dict[str, int]


def led_labels(seq: SequenceData, guard_ns: int) -> np.ndarray:
    """Shared LED state at each frame, -1 within `guard_ns` of a switch (or before the first command)."""
    times = seq.led_times_ns
    if len(times) == 0:
        return np.full(len(seq.capture_ns), -1, np.int8)
    index = np.searchsorted(times, seq.capture_ns, side="right") - 1
    labels = np.where(index >= 0, seq.led_shared[np.clip(index, 0, None)], -1).astype(np.int8)
    # A switch is a command that differs from the one before; the first command counts too (what the LEDs
    # showed before it is unknown).
    changed = np.concatenate([[True], np.diff(seq.led_bitmasks) != 0])
    switches = times[changed]
    if len(switches):
        nearest = np.searchsorted(switches, seq.capture_ns)
        left = np.abs(seq.capture_ns - switches[np.clip(nearest - 1, 0, len(switches) - 1)])
        right = np.abs(switches[np.clip(nearest, 0, len(switches) - 1)] - seq.capture_ns)
        labels[np.minimum(left, right) < guard_ns] = -1
    return labels


def label_frames(seq: SequenceData, calibration: CameraCalibration, max_gap_s: float, guard_s: float,
                 visible_range_m: tuple[float, float]) -> FrameLabels:
    """Label every frame of a sequence with `calibration` (the recorded one, or it scaled to the output size)."""
    gap = int(max_gap_s * 1e9)
    p_target, q_target, ok_target = interpolate(seq.poses["target"], seq.capture_ns, gap)
    p_obs, q_obs, ok_obs = interpolate(seq.poses["observer"], seq.capture_ns, gap)
    keep = ok_target & ok_obs
    R_world_observer = quat_to_matrix(q_obs)
    R_world_camera = R_world_observer @ seq.T_body_camera.rotation
    t_world_camera = np.einsum("nij,j->ni", R_world_observer, seq.T_body_camera.translation) + p_obs
    p_cam = np.einsum("nji,nj->ni", R_world_camera, p_target - t_world_camera)
    uv = calibration.project(p_cam)
    distance = np.linalg.norm(p_cam, axis=1)
    visible = (p_cam[:, 2] > 0) & calibration.contains(uv) & (distance >= visible_range_m[0]) & (
        distance <= visible_range_m[1]) & keep
    R_camera_target = np.einsum("nji,njk->nik", R_world_camera, quat_to_matrix(q_target))
    q_cam = matrix_to_quat(R_camera_target)
    pose = np.concatenate([p_cam, q_cam], axis=1)
    led = led_labels(seq, int(guard_s * 1e9))
    return FrameLabels(
        u=np.where(keep, uv[:, 0], np.nan), v=np.where(keep, uv[:, 1], np.nan), visible=visible,
        distance=np.where(keep, distance, np.nan), pose=np.where(keep[:, None], pose, np.nan), led=led,
        keep=keep, excluded={EXCLUDED_MOCAP_GAP: int((~keep).sum())},
    )

