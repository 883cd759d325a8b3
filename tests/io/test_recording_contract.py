"""The MCAP contract, read back with the mcap, Foxglove and protobuf packages alone (no cfkit code)."""

import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

CONTRACT = {
    "/observer/camera/image": "foxglove.RawImage",
    "/observer/camera/calibration": "foxglove.CameraCalibration",
    "/tf": "foxglove.FrameTransform",
    "/mocap/tf": "foxglove.FrameTransform",
    "/mocap/target/pose": "foxglove.PoseInFrame",
    "/mocap/observer/pose": "foxglove.PoseInFrame",
    "/target/led": "cfkit.LedState",
    "/target/setpoint": "cfkit.Setpoint",
    "/observer/setpoint": "cfkit.Setpoint",
    "/sim/ground_truth": "cfkit.GroundTruth",
    "/observer/camera/annotations/truth": "foxglove.ImageAnnotations",
}
# A flight adds each drone's telemetry (and has no ground truth).
FLIGHT_TOPICS = {"/target/telemetry": "cfkit.Telemetry", "/observer/telemetry": "cfkit.Telemetry"}
# cfkit fly-track adds these.
TRACK_TOPICS = {"/observer/prediction": "cfkit.Prediction", "/observer/servo": "cfkit.ServoState",
                "/track/error": "cfkit.TrackingError",
                "/observer/camera/annotations/prediction": "foxglove.ImageAnnotations"}


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = [(c.topic, s.name, m, d) for s, c, m, d in reader.iter_decoded_messages(log_time_order=False)]
    return summary, metadata, messages


def test_every_topic_and_schema_decodes_without_cfkit(generated):
    summary, metadata, messages = read_all(generated)
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics == CONTRACT
    for schema in summary.schemas.values():
        assert schema.encoding == "protobuf" and len(schema.data) > 0  # a full FileDescriptorSet
    image = next(d for t, _, _, d in messages if t == "/observer/camera/image")
    assert (image.width, image.height, image.encoding, image.step) == (320, 320, "mono8", 320)
    assert len(image.data) == 320 * 320
    led = next(d for t, _, _, d in messages if t == "/target/led")
    assert led.bitmask & 0x80 and led.shared in (0, 1)
    tf = next(d for t, _, _, d in messages if t == "/tf")
    assert (tf.parent_frame_id, tf.child_frame_id) == ("observer", "observer/camera")
    pose = next(d for t, _, _, d in messages if t == "/mocap/target/pose")
    assert pose.frame_id == "world" and abs(pose.pose.orientation.w) > 0
    sequence = metadata["cfkit.sequence"]
    assert sequence["simulated"] == "true" and sequence["seed"] == "3" and sequence["exposure"] == "dark"
    assert json.loads(sequence["calibration"])["fx"] == 184.0
    assert set(json.loads(sequence["T_body_camera"])) == {"translation", "quaternion_xyzw"}


def test_a_flights_telemetry_decodes_without_cfkit(tmp_path):
    from cfkit.io.ports import LinkStats
    from cfkit.record.config import RecordConfig
    from cfkit.record.record import RecordMission
    from tests.fakes.flight import fake_config, fake_ports, run_on_fakes
    from tests.fakes.ports import FakeClock

    clock = FakeClock()
    ports = fake_ports(clock, camera=True)
    ports.link("target").link = LinkStats(quality=81.0, latency_ms=12.0, pings_sent=40, pings_lost=8)
    config = fake_config(ports, RecordConfig, out=tmp_path / "flight.mcap", duration_s=1.0, coverage_png=False)
    run_on_fakes(config, RecordMission(config), ports, clock)
    summary, _, messages = read_all(config.out)
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert FLIGHT_TOPICS.items() <= topics.items() and "/sim/ground_truth" not in topics
    target = [(m, d) for t, _, m, d in messages if t == "/target/telemetry"]
    assert len(target) > 10 and all(m.log_time == m.publish_time == d.timestamp.ToNanoseconds() for m, d in target)
    _, sample = target[-1]
    assert (sample.connected, sample.link_quality, sample.pings_sent, sample.pings_lost) == (True, 81.0, 40, 8)
    assert abs(sample.latency - 0.012) < 1e-9  # seconds
    assert sample.has_state and sample.battery == 4.0 and sample.z < 0.05  # landed
    assert isinstance(sample.supervisor, int) and isinstance(sample.yaw, float)


def test_foxglove_draws_the_true_point_on_every_frame(generated):
    """The foxglove schemas package alone decodes the overlay: one message per frame, with the frame's times and
    sequence, a dot at the simulator's (u, v) in a square while the target is in view, nothing otherwise."""
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    _, _, messages = read_all(generated)
    images = [m for t, _, m, _ in messages if t == "/observer/camera/image"]
    truths = [d for t, _, _, d in messages if t == "/sim/ground_truth"]
    overlays = [m for t, s, m, _ in messages if t == "/observer/camera/annotations/truth"]
    assert [(m.log_time, m.publish_time, m.sequence) for m in overlays] == [
        (m.log_time, m.publish_time, m.sequence) for m in images]
    shown = 0
    for message, truth in zip(overlays, truths, strict=True):
        overlay = ImageAnnotations.FromString(message.data)
        assert overlay.timestamp.ToNanoseconds() == message.publish_time
        if not truth.visible:
            assert not overlay.points
            continue
        dot, square = overlay.points
        assert dot.type == PointsAnnotation.POINTS and square.type == PointsAnnotation.LINE_LOOP
        assert (dot.points[0].x, dot.points[0].y) == (truth.u, truth.v)
        corners = np.array([(p.x, p.y) for p in square.points])
        assert corners.mean(axis=0) == pytest.approx([truth.u, truth.v]) and len(corners) == 4
        assert dot.outline_color.g > dot.outline_color.r  # green, as Rerun draws the true point
        shown += 1
    assert shown > 30


def test_a_tracking_flights_predictions_are_drawn_on_their_frames(tmp_path):
    """The ground loop's predictions in a real file: each drawn at its frame's capture time with its confidence,
    decoded by the foxglove schemas package alone."""
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    from cfkit.flight.session import SequenceRecorder
    from cfkit.geometry.camera import CameraCalibration
    from cfkit.geometry.frames import camera_extrinsics
    from cfkit.io.recording import RecordingWriter, SequenceMetadata
    from tests.track.test_observer_drivers import ground_loop, see

    flight, loop = ground_loop()
    path = tmp_path / "track.mcap"
    metadata = SequenceMetadata("track", "normal", "on", 0, True, CameraCalibration.aideck(), camera_extrinsics())
    with RecordingWriter(path, metadata, fsync=False) as writer:
        flight.recorder = SequenceRecorder(writer)
        see(flight, loop, 180.0, 150.0, confidence=0.9)
        see(flight, loop, 170.0, 155.0, confidence=0.25)
    summary, _, messages = read_all(path)
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics.items() >= {k: v for k, v in TRACK_TOPICS.items() if k != "/track/error"}.items()
    predictions = [(m, d) for t, _, m, d in messages if t == "/observer/prediction"]
    overlays = [m for t, _, m, _ in messages if t == "/observer/camera/annotations/prediction"]
    assert len(overlays) == len(predictions) == 2
    for message, (raw, prediction) in zip(overlays, predictions, strict=True):
        overlay = ImageAnnotations.FromString(message.data)
        assert (message.log_time, message.publish_time) == (raw.log_time, raw.publish_time)
        assert overlay.timestamp.ToNanoseconds() == prediction.timestamp.ToNanoseconds() == raw.publish_time
        dot = overlay.points[0]
        assert (dot.points[0].x, dot.points[0].y) == (prediction.u, prediction.v)
        assert dot.outline_color.r > dot.outline_color.g  # red, as Rerun draws the predicted point
        (text,) = overlay.texts
        assert f"{prediction.confidence:.2f}" in text.text and text.position.x > prediction.u
    assert [ImageAnnotations.FromString(m.data).texts[0].text.split()[1] for m in overlays] == ["0.90", "0.25"]


def test_counts_match_duration_times_rate_and_times_are_monotonic(generated):
    _, _, messages = read_all(generated)
    by_topic = {}
    for topic, _, message, _ in messages:
        by_topic.setdefault(topic, []).append(message)
    assert len(by_topic["/observer/camera/image"]) == 61  # 6 s at 10 fps, both ends included
    assert len(by_topic["/mocap/target/pose"]) == 601  # 100 Hz
    assert len(by_topic["/target/setpoint"]) == 121  # 20 Hz
    assert len(by_topic["/sim/ground_truth"]) == 61
    for topic, items in by_topic.items():
        log_times = [m.log_time for m in items]
        publish_times = [m.publish_time for m in items]
        assert log_times == sorted(log_times), topic
        assert publish_times == sorted(publish_times), topic
        assert all(m.log_time >= m.publish_time for m in items), topic  # received after it happened
    images = by_topic["/observer/camera/image"]
    assert [m.sequence for m in images] == list(range(61))  # the frame counter


def test_ground_truth_equals_the_projection_of_the_recorded_poses(generated):
    """What cfkit split relies on: recorded poses + calibration + /tf reproduce the simulator's (u, v)."""
    _, _, messages = read_all(generated)
    poses = {"observer": {}, "target": {}}
    truths, calibration, tf = [], None, None
    for topic, _, message, decoded in messages:
        if topic.startswith("/mocap/") and topic.endswith("/pose"):
            p, q = decoded.pose.position, decoded.pose.orientation
            poses[topic.split("/")[2]][message.publish_time] = (np.array([p.x, p.y, p.z]), [q.x, q.y, q.z, q.w])
        elif topic == "/sim/ground_truth":
            truths.append((message.publish_time, decoded))
        elif topic == "/observer/camera/calibration":
            calibration = decoded
        elif topic == "/tf":
            tf = decoded
    K = np.array(calibration.K).reshape(3, 3)
    D = np.array(calibration.D)

    def matrix(q):
        x, y, z, w = q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    R_bc = matrix([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w])
    t_bc = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
    errors = []
    for time_ns, truth in truths:
        if not truth.visible:
            continue
        p_obs, q_obs = poses["observer"][time_ns]
        p_tgt, _ = poses["target"][time_ns]
        R_wb = matrix(q_obs)
        R_wc, t_wc = R_wb @ R_bc, R_wb @ t_bc + p_obs
        p_cam = R_wc.T @ (p_tgt - t_wc)
        uv, _ = cv2.projectPoints(p_cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, D)
        errors.append(np.hypot(*(uv.ravel() - [truth.u, truth.v])))
    assert len(errors) > 30
    assert np.median(errors) < 0.1 and max(errors) < 0.5


def test_rerun_imports_a_generated_file_with_images_and_poses(generated, tmp_path):
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import rerun as rr

    rerun_cli = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    out = tmp_path / "seq.rrd"
    done = subprocess.run([rerun_cli, "mcap", "convert", str(generated), "-o", str(out)], capture_output=True,
                          text=True, timeout=120, env={"CI": "1", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    rows, columns = {}, {}
    for chunk in rr.chunk.RrdReader(str(out)).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        batch = chunk.to_record_batch()
        columns.setdefault(chunk.entity_path, {}).update({name: batch.column(name) for name in batch.schema.names})
    assert rows["/observer/camera/image"] >= 61 and "Image:buffer" in columns["/observer/camera/image"]
    for body in ("target", "observer"):
        assert rows[f"/mocap/{body}/pose"] >= 601
        assert "InstancePoses3D:translations" in columns[f"/mocap/{body}/pose"]
