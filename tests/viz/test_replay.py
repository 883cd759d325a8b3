"""`cfkit replay`: what the written .rrd holds, read back with Rerun's own reader."""

import shutil
import tracemalloc

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.schema import register_schema

from cfkit.cli import main
from cfkit.errors import InputError
from cfkit.io import recording as topics
from cfkit.io.ports import DroneState, LinkStats
from cfkit.io.proto.cfkit.setpoint_pb2 import Setpoint
from cfkit.io.recording_reader import open_recording
from cfkit.learn.run import load_trained
from cfkit.viz import entities as E
from cfkit.viz.blueprint import recording_blueprint
from cfkit.viz.output import ViewerOutput
from cfkit.viz.replay import replay_recording
from tests.viz.conftest import make_run, model_output
from tests.viz.rrd import Rrd


def recorded(path):
    """What the recording holds, read directly: frames, calibration, ground truth, LED and setpoint messages."""
    frames, capture, truth, leds, setpoints = [], [], {}, [], {"target": 0, "observer": 0}
    calibration = None
    for m in open_recording(path).messages():
        msg = m.decode()
        if m.topic == topics.TOPIC_IMAGE:
            frames.append(np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width))
            capture.append(m.publish_time_ns)
        elif m.topic == topics.TOPIC_CALIBRATION and calibration is None:
            calibration = msg
        elif m.topic == topics.TOPIC_GROUND_TRUTH:
            truth[m.publish_time_ns] = (msg.u, msg.v, msg.visible)
        elif m.topic == topics.TOPIC_LED:
            leds.append(msg.bitmask)
        elif m.topic in (topics.setpoint_topic("target"), topics.setpoint_topic("observer")) and msg.mode in (
                Setpoint.Mode.POSITION, Setpoint.Mode.GO_TO):
            setpoints[m.topic.split("/")[1]] += 1
    return np.stack(frames), np.array(capture), calibration, truth, leds, setpoints


def replay_to(path, out, model=None, **kwargs):
    with ViewerOutput(out, blueprint=recording_blueprint(model is not None)) as output:
        stats = replay_recording(path, output.rec, model=model, **kwargs)
    return stats, Rrd(out)


@pytest.fixture(scope="module")
def plain(recording, tmp_path_factory):
    return replay_to(recording, tmp_path_factory.mktemp("replay") / "plain.rrd")


@pytest.fixture(scope="module")
def with_model(recording, run_dir, tmp_path_factory):
    return replay_to(recording, tmp_path_factory.mktemp("replay") / "model.rrd", load_trained(run_dir),
                     batch_frames=7)


def test_every_frame_is_logged_on_capture_time_and_frame_index(recording, plain):
    frames, capture, *_ = recorded(recording)
    stats, rrd = plain
    assert stats.frames == len(frames) == rrd.rows(E.IMAGE)
    np.testing.assert_array_equal(rrd.times(E.IMAGE, E.TIMELINE_TIME), capture)
    np.testing.assert_array_equal(rrd.times(E.IMAGE, E.TIMELINE_FRAME), np.arange(len(frames)))
    buffers = rrd.column(E.IMAGE, "Image:buffer", E.TIMELINE_FRAME)
    for k in (0, len(frames) // 2, len(frames) - 1):
        np.testing.assert_array_equal(np.array(buffers[k], np.uint8).reshape(frames[k].shape), frames[k])
    assert [r.application_id for r in rrd.recordings] == ["cfkit"]
    assert len(rrd.blueprints) == 1  # the default layout travels in the file


def test_the_frustum_has_the_recorded_resolution_and_focal_length(recording, plain):
    _, _, calibration, *_ = recorded(recording)
    _, rrd = plain
    K = np.array(rrd.static(E.CAMERA, "Pinhole:image_from_camera")).reshape(3, 3).T  # stored column-major
    np.testing.assert_allclose(K, np.array(calibration.K).reshape(3, 3))
    assert rrd.static(E.CAMERA, "Pinhole:resolution") == [[calibration.width, calibration.height]]
    tf = next(m.decode() for m in open_recording(recording).messages(topics.TOPIC_TF))
    np.testing.assert_allclose(rrd.static(E.CAMERA, "Transform3D:translation")[0],
                               [tf.translation.x, tf.translation.y, tf.translation.z])


def test_the_true_point_is_the_projection_the_simulator_agrees_with(recording, plain):
    _, capture, _, truth, *_ = recorded(recording)
    _, rrd = plain
    points = rrd.column(E.TRUTH, "Points2D:positions", E.TIMELINE_FRAME)
    assert len(points) == len(capture)
    shown = 0
    for t, pts in zip(capture, points, strict=True):
        u, v, visible = truth[t]
        if pts:
            assert visible
            np.testing.assert_allclose(pts[0], [u, v], atol=1.0)  # poses interpolated from 100 Hz mocap
            shown += 1
    assert shown > len(capture) // 2


def test_poses_trajectories_leds_and_setpoints(recording, plain):
    frames, _, _, _, leds, setpoints = recorded(recording)
    _, rrd = plain
    for drone in E.DRONES:
        assert rrd.rows(E.body(drone)) == len(frames)  # one interpolated pose per frame
        assert len(rrd.static(E.trajectory(drone), "LineStrips3D:strips")[0]) > 100  # the 100 Hz path
        assert rrd.rows(E.setpoint(drone)) == setpoints[drone]
        assert rrd.scalars(E.setpoint(drone), E.TIMELINE_TIME).shape == (setpoints[drone], 3)
        errors = rrd.scalars(E.tracking_error(drone), E.TIMELINE_TIME)
        assert len(errors) > 0 and np.all(errors >= 0) and np.median(errors) < 0.5
    assert rrd.rows(E.LED_COMMAND) == len(leds)
    switches = 1 + int(np.count_nonzero(np.diff(leds)))
    assert rrd.rows(E.LED_SWITCH) == switches and switches >= 2
    assert set(rrd.scalars(E.LED_LABEL, E.TIMELINE_FRAME).ravel()) <= {-1.0, 0.0, 1.0}
    assert E.PREDICTION not in rrd.entities
    assert not any(e.startswith(E.TELEMETRY) for e in rrd.entities)  # a simulated sequence has none
    assert "sequence_id" in rrd.static(E.INFO, "TextDocument:text")[0]


def test_each_drones_telemetry_is_a_time_series(recording, tmp_path):
    start = next(open_recording(recording).messages()).log_time_ns
    samples = []
    for i in range(30):
        link = LinkStats(quality=100.0 - i, latency_ms=2.0 + i / 10, pings_sent=10 * i, pings_lost=i // 3,
                         connected=i < 29)
        state = DroneState(np.array([0.1, 0.2, 0.3]), 0.5, 4.1 - i / 100, 0b11011, start) if i < 29 else None
        samples.append((topics.telemetry_topic("target"), topics.telemetry_message(link, state, start + i * 10**8),
                        start + i * 10**8))
    flight = tmp_path / "with-telemetry.mcap"
    _rewritten(recording, flight, add=samples)
    _, rrd = replay_to(flight, tmp_path / "flight.rrd")
    series = {name: rrd.scalars(E.telemetry("target", name), E.TIMELINE_TIME).ravel()
              for name in ("link_quality", "latency_ms", "pings_lost", "battery_v", "supervisor")}
    np.testing.assert_allclose(series["link_quality"], 100.0 - np.arange(30))
    np.testing.assert_allclose(series["latency_ms"], 2.0 + np.arange(30) / 10)
    np.testing.assert_allclose(series["pings_lost"], np.arange(30) // 3)
    np.testing.assert_allclose(series["battery_v"], 4.1 - np.arange(29) / 100)  # the last sample had no state
    assert set(series["supervisor"]) == {0b11011}
    assert rrd.times(E.telemetry("target", "link_quality"), E.TIMELINE_TIME)[0] == start
    assert not any(e.startswith(E.telemetry("observer", "")) for e in rrd.entities)


def test_predicted_point_heat_map_and_led_probability_are_the_models(recording, run_dir, with_model):
    frames, *_ = recorded(recording)
    stats, rrd = with_model
    u, v, position_prob, led_prob = model_output(run_dir, frames)
    points = rrd.column(E.PREDICTION, "Points2D:positions", E.TIMELINE_FRAME)
    assert len(points) == len(frames) == stats.frames
    np.testing.assert_allclose(np.array([p[0] for p in points]), np.column_stack([u, v]))
    np.testing.assert_allclose(rrd.scalars(E.LED_PROBABILITY, E.TIMELINE_FRAME).ravel(), led_prob, rtol=1e-5)
    maps = rrd.column(E.POSITION_MAP, "SegmentationImage:buffer", E.TIMELINE_FRAME)
    k = len(frames) // 2
    levels = np.array(maps[k], np.uint8).reshape(frames.shape[1:])
    # One block of 8x8 pixels per output cell, level = round(255 * probability).
    np.testing.assert_allclose(levels[3::8, 3::8], np.rint(position_prob[k] * 255), atol=1)
    assert levels.max() > levels.min()
    errors = rrd.scalars(E.PREDICTION_ERROR, E.TIMELINE_FRAME).ravel()
    assert len(errors) == stats.in_view and np.all(errors >= 0)


def test_a_model_trained_on_smaller_frames_is_scaled_back(recording, tmp_path):
    run = make_run(tmp_path / "small", image_size=(160, 160), seed=3)
    _, rrd = replay_to(recording, tmp_path / "small.rrd", load_trained(run))
    frames, *_ = recorded(recording)
    import cv2

    small = np.stack([cv2.resize(f, (160, 160), interpolation=cv2.INTER_AREA) for f in frames])
    u, v, *_ = model_output(run, small)
    points = np.array([p[0] for p in rrd.column(E.PREDICTION, "Points2D:positions", E.TIMELINE_FRAME)])
    np.testing.assert_allclose(points, np.column_stack([(u + 0.5) * 2 - 0.5, (v + 0.5) * 2 - 0.5]))


def _repeated(source, destination, times):
    """The recording `times` times in a row (shifted in time): a longer flight made cheaply."""
    with open(source, "rb") as f:
        messages = list(make_reader(f).iter_messages(log_time_order=True))
    span = messages[-1][2].log_time - messages[0][2].log_time + 10**9
    with open(destination, "wb") as out:
        writer = Writer(out)
        writer.start()
        schemas, channels = {}, {}
        for k in range(times):
            for schema, channel, message in messages:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                                   schemas[schema.id])
                writer.add_message(channels[channel.id], message.log_time + k * span, message.data,
                                   message.publish_time + k * span, message.sequence)
        writer.finish()


def _peak_bytes(path, out) -> tuple[int, int]:
    tracemalloc.start()
    try:
        stats, _ = replay_to(path, out, batch_frames=4)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak, stats.frames


def test_memory_does_not_grow_with_the_recording(recording, tmp_path):
    long = tmp_path / "long.mcap"
    _repeated(recording, long, 6)
    short_peak, short_frames = _peak_bytes(recording, tmp_path / "short.rrd")
    long_peak, long_frames = _peak_bytes(long, tmp_path / "long.rrd")
    assert long_frames == 6 * short_frames
    frames_bytes = long_frames * 320 * 320
    # Six times the frames, the same working set (a batch of frames and a decompressed chunk; about 3 MB);
    # what grows is the small stuff: pose samples (64 bytes each), setpoints, the file's chunk index.
    assert long_peak < short_peak + 1e6 and long_peak < frames_bytes / 3, (short_peak, long_peak, frames_bytes)


def test_a_cut_off_recording_is_replayed_up_to_the_break(recording, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    stats, rrd = replay_to(cut, tmp_path / "cut.rrd")
    assert stats.truncated and 0 < stats.frames < rrd.rows(E.IMAGE) + 1
    assert stats.frames < len(recorded(recording)[0])


# -- the command line ------------------------------------------------------------------------------------------


def run_cli(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_saves_next_to_the_input_by_default(recording, tmp_path, capsys):
    copy = tmp_path / recording.name
    shutil.copy(recording, copy)
    code, out, err = run_cli(capsys, "replay", copy)
    assert code == 0, err
    assert (tmp_path / "seq-0000.rrd").is_file() and "wrote" in out
    assert not list(tmp_path.glob("*.partial"))
    code, out, _ = run_cli(capsys, "replay", copy, "--save", tmp_path / "other.rrd")
    assert code == 0 and Rrd(tmp_path / "other.rrd").rows(E.IMAGE) > 0


def _rewritten(source, destination, drop=(), add=()):
    """The recording without the topics in `drop`, then the `(topic, protobuf message, time_ns)` of `add`."""
    with open(source, "rb") as f, open(destination, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start()
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic in drop:
                continue
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        added = {}
        for topic, message, time_ns in add:
            if topic not in added:
                added[topic] = writer.register_channel(topic, "protobuf", register_schema(writer, type(message)))
            writer.add_message(added[topic], time_ns, message.SerializeToString(), time_ns)
        writer.finish()


@pytest.mark.parametrize("case", ["not-mcap", "no-camera", "wrong-aspect", "not-a-run"])
def test_bad_input_gets_one_line_and_a_non_zero_exit(case, recording, tmp_path, capsys):
    args = ["replay"]
    if case == "not-mcap":
        bad = tmp_path / "notes.mcap"
        bad.write_text("these are not the frames you are looking for\n")
        args.append(bad)
        expect = "not an MCAP file"
    elif case == "no-camera":
        bad = tmp_path / "blind.mcap"
        _rewritten(recording, bad, drop={topics.TOPIC_IMAGE})
        args.append(bad)
        expect = "no camera topic"
    elif case == "wrong-aspect":
        args += [recording, "--model", make_run(tmp_path / "wide", image_size=(240, 320))]
        expect = "aspect ratio"
    else:
        (tmp_path / "empty-run").mkdir()
        args += [recording, "--model", tmp_path / "empty-run"]
        expect = "not a run directory"
    args += ["--save", tmp_path / "out.rrd"]
    code, _, err = run_cli(capsys, *args)
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cfkit: error:") and expect in lines[0], err
    assert not (tmp_path / "out.rrd").exists() and not list(tmp_path.glob("*.partial"))


def test_replay_refuses_a_recording_without_calibration(recording, tmp_path):
    bad = tmp_path / "uncalibrated.mcap"
    _rewritten(recording, bad, drop={topics.TOPIC_CALIBRATION})
    with pytest.raises(InputError, match="calibration"):
        replay_to(bad, tmp_path / "x.rrd")


def test_help_has_an_example(capsys):
    for command in (["replay"], ["viz"], ["viz", "dataset"], ["viz", "run"]):
        code, out, _ = run_cli(capsys, *command, "--help")
        assert code == 0 and "Example: cfkit" in out
