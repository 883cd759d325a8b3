"""`cfkit replay`: one recording to Rerun, frame by frame, on the recording's own clock.

Two passes over the file: the first reads only the small topics (poses, LED commands, setpoints, telemetry,
calibration, extrinsics) through `cfkit.dataset.labels.read_sequence`; the second streams the camera frames
in batches, labels each batch with the same code `cfkit split` uses (poses interpolated at the frame's
capture time, projected through the recorded calibration) and, with a model, runs it on the batch. Memory
holds one batch of frames plus the pose samples (64 bytes each, about 46 MB for an hour at 100 Hz), however
long the recording.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as CameraCalibrationMsg
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from cfkit.dataset.labels import SequenceData, interpolate, label_frames, read_sequence
from cfkit.dataset.recipe import SplitConfig
from cfkit.errors import InputError
from cfkit.io import recording as rec_topics
from cfkit.io.proto.cfkit.setpoint_pb2 import Setpoint
from cfkit.io.proto.cfkit.telemetry_pb2 import Telemetry
from cfkit.io.recording_reader import RecordedMessage, Recording, open_recording
from cfkit.learn.predict import FloatPredictor
from cfkit.learn.run import TrainedModel
from cfkit.viz import entities as E
from cfkit.viz import import_rerun

log = logging.getLogger(__name__)

BATCH_FRAMES = 32
MAX_TRAJECTORY_POINTS = 20_000  # per drone; longer flights are subsampled evenly for the static line strip
# Setpoint modes that carry a position to compare the drone's pose with.
_POSITION_MODES = {Setpoint.Mode.POSITION, Setpoint.Mode.GO_TO}


@dataclass
class ReplayStats:
    """What a replay logged.

    Attributes:
        path: the recording.
        frames: camera frames logged.
        skipped_frames: frames that were not mono8 or not of the calibrated size.
        in_view: frames with the true target point in view.
        truncated: the recording was cut off (read up to the break).
        seconds: wall-clock time.
    """

    path: Path
    frames: int
    skipped_frames: int
    in_view: int
    truncated: bool
    seconds: float

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


def _frame_count(recording: Recording) -> int | None:
    summary = recording.summary
    if summary is None or summary.statistics is None:
        return None
    ids = [c.id for c in summary.channels.values() if c.topic == rec_topics.TOPIC_IMAGE]
    return sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)


class _Setpoints:
    """Collects setpoints (position modes) and high-level commands of both drones during the first pass."""

    def __init__(self) -> None:
        self.positions: dict[str, list[tuple[int, float, float, float]]] = {d: [] for d in E.DRONES}
        self.commands: list[tuple[int, str, str]] = []

    def visitor(self, drone: str) -> Callable[[RecordedMessage], None]:
        def visit(message: RecordedMessage) -> None:
            sp = Setpoint.FromString(message.data)
            if sp.mode in _POSITION_MODES:
                self.positions[drone].append((message.publish_time_ns, sp.x, sp.y, sp.z))
            if sp.mode != Setpoint.Mode.POSITION:
                self.commands.append((message.publish_time_ns, drone, Setpoint.Mode.Name(sp.mode)))

        return visit


class _Telemetry:
    """Collects both drones' telemetry during the first pass: `(publish time, message)` per drone."""

    def __init__(self) -> None:
        self.samples: dict[str, list[tuple[int, Telemetry]]] = {d: [] for d in E.DRONES}

    def visitor(self, drone: str) -> Callable[[RecordedMessage], None]:
        def visit(message: RecordedMessage) -> None:
            self.samples[drone].append((message.publish_time_ns, Telemetry.FromString(message.data)))

        return visit


def check_replayable(path: str | Path, model: TrainedModel | None = None) -> Recording:
    """Open a recording and check that it can be replayed (with `model`, if given).

    Raises:
        InputError: not an MCAP file, no camera topic or calibration, or a model that does not fit the frames.
    """
    recording = open_recording(path)
    topics = recording.topics()
    if rec_topics.TOPIC_IMAGE not in topics:
        raise InputError(recording.path, f"no camera topic {rec_topics.TOPIC_IMAGE} in this recording (topics: "
                                         f"{', '.join(sorted(topics)) or 'none'}): nothing to replay")
    if rec_topics.TOPIC_CALIBRATION not in topics:
        raise InputError(recording.path, f"no camera calibration ({rec_topics.TOPIC_CALIBRATION}) in this recording")
    if model is not None:
        for message in recording.messages(rec_topics.TOPIC_CALIBRATION):
            calibration = CameraCalibrationMsg.FromString(message.data)
            FloatPredictor(model, (calibration.height, calibration.width))
            break
    return recording


def replay_recording(
    path: str | Path,
    rec,
    model: TrainedModel | None = None,
    batch_frames: int = BATCH_FRAMES,
    labels: SplitConfig | None = None,
    on_progress: Callable[[int, int | None], None] | None = None,
) -> ReplayStats:
    """Log a recording to a Rerun stream (see `cfkit.viz.entities` for the layout).

    Args:
        path: the recording (a cut-off one is replayed up to its break).
        rec: an `rr.RecordingStream` with its sinks set.
        model: also show what this model predicts on every frame.
        batch_frames: frames per model batch (and per labelling step).
        labels: the labelling settings (maximum motion-capture gap, LED guard band, visible range);
            `SplitConfig` defaults if None.
        on_progress: called as `(frames done, frames in the file or None when unknown)`.

    Raises:
        InputError: not an MCAP file, no camera topic, no calibration, or a model that does not fit the frames.
    """
    started = time.perf_counter()
    labels = labels or SplitConfig(name="replay")
    recording = check_replayable(path)
    setpoints, telemetry = _Setpoints(), _Telemetry()
    visit = {rec_topics.setpoint_topic(d): setpoints.visitor(d) for d in E.DRONES}
    visit.update({rec_topics.telemetry_topic(d): telemetry.visitor(d) for d in E.DRONES})
    seq = read_sequence(recording.path, images=False, required=(rec_topics.TOPIC_CALIBRATION,), checksum=False,
                        visit=visit)
    calibration = seq.calibration
    predictor = FloatPredictor(model, (calibration.height, calibration.width)) if model is not None else None

    E.log_scene(rec, calibration, seq.T_body_camera, model=predictor is not None)
    _log_info(rec, seq, model)
    _log_trajectories(rec, seq)
    _log_leds(rec, seq)
    _log_setpoints(rec, seq, setpoints, labels.max_mocap_gap_s)
    _log_telemetry(rec, telemetry)

    total = _frame_count(recording)
    frames = skipped = in_view = 0
    batch: list[tuple[int, int, np.ndarray]] = []

    def flush() -> None:
        nonlocal in_view
        in_view += _log_batch(rec, seq, batch, frames - len(batch), predictor, labels)
        batch.clear()
        if on_progress is not None:
            on_progress(frames, total)

    size = (calibration.height, calibration.width)
    for message in open_recording(recording.path).messages(rec_topics.TOPIC_IMAGE):
        image = RawImage.FromString(message.data)
        if (image.encoding not in ("mono8", "8UC1") or (image.height, image.width) != size
                or len(image.data) < image.height * image.step):
            skipped += 1
            continue
        pixels = np.frombuffer(image.data, np.uint8).reshape(image.height, image.step)[:, : image.width]
        batch.append((message.publish_time_ns, message.sequence, pixels))
        frames += 1
        if len(batch) >= batch_frames:
            flush()
    if batch:
        flush()
    if frames == 0:
        raise InputError(recording.path, f"no usable camera frames ({skipped} not mono8 {size[1]}x{size[0]})")
    if skipped:
        log.warning("%s: skipped %d frames that were not mono8 %dx%d", recording.path, skipped, size[1], size[0])
    return ReplayStats(recording.path, frames, skipped, in_view, seq.truncated, time.perf_counter() - started)


def _log_batch(rec, seq: SequenceData, batch: list, first_index: int, predictor: FloatPredictor | None,
               config: SplitConfig) -> int:
    """Label, predict and log one batch of frames; returns how many had the target in view."""
    rr = import_rerun()
    capture = np.array([b[0] for b in batch], np.int64)
    part = replace(seq, capture_ns=capture, frame_ids=np.array([b[1] for b in batch], np.int64), images=[])
    labels = label_frames(part, seq.calibration, config.max_mocap_gap_s, config.led_guard_s, config.visible_range_m)
    gap = int(config.max_mocap_gap_s * 1e9)
    poses = {name: interpolate(seq.poses[name], capture, gap) for name in E.DRONES}
    predictions = predictor(np.stack([b[2] for b in batch])) if predictor is not None else None
    for i, (capture_ns, _frame_id, pixels) in enumerate(batch):
        truth = (float(labels.u[i]), float(labels.v[i])) if labels.visible[i] else None
        prediction = None
        if predictions is not None:
            prediction = E.FramePrediction(float(predictions.u[i]), float(predictions.v[i]),
                                           predictions.position_prob[i], float(predictions.led_prob[i]))
        E.log_frame(rec, first_index + i, int(capture_ns), pixels, truth, prediction)
        for name, (positions, quaternions, ok) in poses.items():
            if ok[i]:
                E.log_pose(rec, name, positions[i], quaternions[i])
        rec.log(E.LED_LABEL, rr.Scalars(float(labels.led[i])))
    return int(labels.visible.sum())


def _log_info(rec, seq: SequenceData, model: TrainedModel | None) -> None:
    rr = import_rerun()
    lines = [f"# {seq.path.name}", ""]
    if seq.truncated:
        lines += ["**cut off**: replayed up to the break", ""]
    lines += ["| key | value |", "|---|---|"]
    for key, value in seq.metadata.items():
        if key in ("calibration", "T_body_camera"):
            continue
        lines.append(f"| {key} | {value} |")
    c = seq.calibration
    lines.append(f"| camera | {c.width}x{c.height}, fx {c.fx:.1f}, fy {c.fy:.1f}, cx {c.cx:.1f}, cy {c.cy:.1f} |")
    if model is not None:
        lines.append(f"| model | {model.path} ({model.variant}, {model.image_size[1]}x{model.image_size[0]}, "
                     f"strategy {model.config.get('strategy', '?')}) |")
    for name in E.DRONES:
        lines.append(f"| {name} poses | {len(seq.poses[name].times_ns)} |")
    lines.append(f"| LED commands | {len(seq.led_times_ns)} |")
    rec.log(E.INFO, rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)


def _log_trajectories(rec, seq: SequenceData) -> None:
    rr = import_rerun()
    for name in E.DRONES:
        positions = seq.poses[name].positions
        if len(positions) < 2:
            continue
        step = max(1, -(-len(positions) // MAX_TRAJECTORY_POINTS))
        strip = positions[::step]
        rec.log(E.trajectory(name), rr.LineStrips3D([strip], colors=[E.DRONE_COLORS[name]], radii=[0.003]),
                static=True)


def _log_leds(rec, seq: SequenceData) -> None:
    """The commanded shared state as a step series, and a marker at each switch (a changed bitmask)."""
    times = seq.led_times_ns
    if len(times) == 0:
        return
    state = seq.led_shared.astype(np.float64)
    E.send_scalars(rec, E.LED_COMMAND, times, state)
    changed = np.concatenate([[True], np.diff(seq.led_bitmasks) != 0])
    E.send_scalars(rec, E.LED_SWITCH, times[changed], state[changed])


def _log_setpoints(rec, seq: SequenceData, setpoints: _Setpoints, max_gap_s: float) -> None:
    """Setpoints as x, y, z series and, where the drone's pose is known, the distance from it."""
    rr = import_rerun()
    gap = int(max_gap_s * 1e9)
    for drone, samples in setpoints.positions.items():
        if not samples:
            continue
        array = np.array(sorted(samples), dtype=np.float64)
        times, xyz = array[:, 0].astype(np.int64), array[:, 1:4]
        E.send_scalars(rec, E.setpoint(drone), times, xyz)
        positions, _, ok = interpolate(seq.poses[drone], times, gap)
        if ok.any():
            E.send_scalars(rec, E.tracking_error(drone), times[ok], np.linalg.norm(positions[ok] - xyz[ok], axis=1))
    for time_ns, drone, mode in sorted(setpoints.commands):
        E.set_frame_time(rec, time_ns)
        rec.log(E.COMMANDS, rr.TextLog(f"{drone}: {mode}", level="INFO"))


def _log_telemetry(rec, telemetry: _Telemetry) -> None:
    """Each drone's link quality, ping round trip, pings lost, battery and supervisor bits as time series."""
    for drone, samples in telemetry.samples.items():
        if not samples:
            continue
        times = np.array([t for t, _ in samples], np.int64)
        messages = [m for _, m in samples]
        E.send_scalars(rec, E.telemetry(drone, "link_quality"), times, np.array([m.link_quality for m in messages]))
        E.send_scalars(rec, E.telemetry(drone, "latency_ms"), times, np.array([m.latency * 1e3 for m in messages]))
        E.send_scalars(rec, E.telemetry(drone, "pings_lost"), times, np.array([m.pings_lost for m in messages],
                                                                                np.float64))
        stated = [(t, m) for t, m in samples if m.has_state]
        if stated:
            stamps = np.array([t for t, _ in stated], np.int64)
            E.send_scalars(rec, E.telemetry(drone, "battery_v"), stamps, np.array([m.battery for _, m in stated]))
            E.send_scalars(rec, E.telemetry(drone, "supervisor"), stamps, np.array([m.supervisor for _, m in stated],
                                                                                   np.float64))


def default_output(path: str | Path) -> Path:
    """`REC.rrd` next to `REC.mcap`."""
    return Path(path).with_suffix(".rrd")


def describe(stats: ReplayStats) -> str:
    """One line for the command line."""
    note = " (cut off: replayed up to the break)" if stats.truncated else ""
    return (f"{stats.path.name}: {stats.frames} frames ({stats.in_view} with the target in view) in "
            f"{stats.seconds:.1f} s, {stats.frames_per_s:.0f} frames/s{note}")

