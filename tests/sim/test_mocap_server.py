import itertools
import socket
import threading
import time

import numpy as np
import pytest

from cfkit.errors import ConfigError, LinkLost, LinkTimeout
from cfkit.geometry.transforms import Transform, quat_from_euler, quat_to_matrix
from cfkit.io.mocap_stream import SimMocap, decode_frame, encode_frame, encode_hello
from cfkit.io.ports import Mocap
from cfkit.sim.mocap_server import DropoutSchedule, MocapDropouts, MocapServer


class CountingPoses:
    """`pose_source` whose call `k` puts the target at x = k and the observer at x = -k: every pose names its
    frame, so a test can tell a real pose from an invented one."""

    def __init__(self):
        self.calls = 0
        self.lock = threading.Lock()

    def __call__(self):
        with self.lock:
            k = self.calls
            self.calls += 1
        q = quat_from_euler(0.0, 0.0, 0.1 * k)
        return {"target": Transform(quat_to_matrix(q), [k, 0.5, 1.0]), "observer": ([-k, 0.0, 1.0], [0, 0, 0, 1])}


def read_frames(mocap, count):
    return [mocap.read(1.0) for _ in range(count)]


def frame_index(frame):
    body = frame.bodies.get("target") or frame.bodies["observer"]
    return abs(round(body.position[0]))


def schedule_run(dropouts, seconds, rate_hz=200.0):
    """What a `DropoutSchedule` tracks frame by frame over `seconds` of virtual time: a list of name lists (None:
    the frame is lost)."""
    schedule = DropoutSchedule(dropouts, 0.0)
    names = {"target": None, "observer": None}
    return [schedule.tracked(k / rate_hz, names) for k in range(round(seconds * rate_hz))]


def test_streams_both_drones_at_the_configured_rate():
    source = CountingPoses()
    with MocapServer(source, rate_hz=200) as server, SimMocap(server.uri) as mocap:
        assert isinstance(mocap, Mocap) and mocap.rate_hz == 200
        frames = read_frames(mocap, 40)
    assert mocap.missing_frames == 0
    for f in frames:
        k = frame_index(f)
        assert set(f.bodies) == {"target", "observer"}
        np.testing.assert_allclose(f.bodies["target"].position, [k, 0.5, 1.0])
        # The same rotation (q and -q are one rotation; Transform gives w >= 0).
        assert abs(f.bodies["target"].quaternion @ quat_from_euler(0.0, 0.0, 0.1 * k)) == pytest.approx(1.0)
        np.testing.assert_allclose(f.bodies["observer"].quaternion, [0, 0, 0, 1])
        assert f.capture_time_ns <= f.receive_time_ns
    times = np.array([f.capture_time_ns for f in frames], dtype=np.int64)
    assert np.median(np.diff(times)) / 1e9 == pytest.approx(1 / 200, rel=0.3)
    ks = [frame_index(f) for f in frames]
    assert ks == list(range(ks[0], ks[0] + len(ks)))


def test_a_body_dropout_hides_the_same_body_for_its_duration():
    tracked = schedule_run(MocapDropouts(every_s=0.15, duration_s=0.06, seed=1), 0.7)
    partial = [k for k, names in enumerate(tracked) if names is not None and len(names) == 1]
    assert all(names is not None for names in tracked)  # a body dropout loses no whole frame
    # Four dropouts (at 0.15, 0.30, 0.45, 0.60 s) of 12 frames each (0.06 s at 200 Hz), one body missing in each.
    runs = [list(g) for _, g in itertools.groupby(partial, key=lambda k: k // 30)]
    assert [(run[0], len(run)) for run in runs] == [(30, 12), (60, 12), (90, 12), (120, 12)]
    for run in runs:
        assert len({tuple(tracked[k]) for k in run}) == 1


def test_body_dropouts_reach_the_client_as_gaps_never_invented_poses():
    dropouts = MocapDropouts(every_s=0.05, duration_s=0.02, seed=1)
    with MocapServer(CountingPoses(), rate_hz=200, dropouts=dropouts) as server, SimMocap(server.uri) as mocap:
        frames = read_frames(mocap, 60)
        history = {seq: names for seq, _, names in server.history}
    assert sum(len(f.bodies) == 1 for f in frames) >= 6  # ~4 frames of each dropout, every 10 frames
    for f in frames:
        k = frame_index(f)
        assert set(f.bodies) == history[k]  # exactly what was tracked in that frame
        for name, body in f.bodies.items():
            assert body.position[0] == (k if name == "target" else -k)  # that frame's pose, not a held one


def test_whole_frame_dropouts_lose_every_frame_of_the_dropout():
    tracked = schedule_run(MocapDropouts(every_s=0.2, duration_s=0.05, whole_frames=True), 0.7)
    lost = [k for k, names in enumerate(tracked) if names is None]
    runs = [list(g) for _, g in itertools.groupby(lost, key=lambda k: k // 40)]
    # Three dropouts (0.2, 0.4, 0.6 s; the last a frame late from float sums) of 10 frames each (0.05 s).
    assert [len(run) for run in runs] == [10, 10, 10] and [run[0] for run in runs] in ([40, 80, 120], [40, 80, 121])
    assert all(names == ["target", "observer"] for names in tracked if names is not None)


def test_random_frame_loss_is_counted():
    dropouts = MocapDropouts(frame_loss=0.2, seed=3)
    assert 0.1 < sum(names is None for names in schedule_run(dropouts, 2.0)) / 400 < 0.3
    with MocapServer(CountingPoses(), rate_hz=200, dropouts=dropouts) as server, SimMocap(server.uri) as mocap:
        frames = read_frames(mocap, 30)
    ks = [frame_index(f) for f in frames]
    assert mocap.missing_frames == sum(b - a - 1 for a, b in itertools.pairwise(ks)) > 0


def test_every_client_gets_every_frame():
    with MocapServer(CountingPoses(), rate_hz=100) as server, SimMocap(server.uri) as a, SimMocap(server.uri) as b:
        fa, fb = [a.read(1.0) for _ in range(10)], [b.read(1.0) for _ in range(10)]
    for frames in (fa, fb):
        ks = [frame_index(f) for f in frames]
        assert ks == list(range(ks[0], ks[0] + 10))


def test_only_empty_frames_time_out():
    with MocapServer(dict, rate_hz=100) as server, SimMocap(server.uri) as mocap:
        with pytest.raises(LinkTimeout, match="no frame with a rigid body"):
            mocap.read(0.2)
        assert mocap.empty_frames >= 10


def test_server_gone_is_link_lost():
    server = MocapServer(CountingPoses(), rate_hz=100)
    server.start()
    mocap = SimMocap(server.uri)
    mocap.open(1.0)
    mocap.read(1.0)
    server.stop()
    with pytest.raises(LinkLost, match="closed"):
        for _ in range(1000):
            mocap.read(1.0)
    mocap.close()
    mocap.close()


def test_nothing_listening_times_out_fast():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.monotonic()
    with pytest.raises(LinkTimeout, match=f"sim://127.0.0.1:{port}"):
        SimMocap(f"sim://127.0.0.1:{port}").open(0.3)
    assert time.monotonic() - start < 1.0


def test_a_server_of_another_protocol_is_refused():
    listener = socket.create_server(("127.0.0.1", 0))

    def serve():
        conn, _ = listener.accept()
        with conn:
            conn.sendall(b"\x0d\x00\x63\x05 not json\n")
            conn.recv(1)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    with pytest.raises(LinkLost, match="not a cfkit mocap stream"):
        SimMocap(f"sim://127.0.0.1:{listener.getsockname()[1]}").open(1.0)
    thread.join(2)
    listener.close()


def test_wire_format():
    assert encode_hello(100) == b'{"cfkit_mocap": 1, "rate_hz": 100.0}\n'
    line = encode_frame(7, 123, {"target": [1, 2, 3, 0, 0, 0, 1], "lost": [float("nan")] * 7})
    assert line == b'{"seq":7,"time_ns":123,"bodies":{"target":[1.0,2.0,3.0,0.0,0.0,0.0,1.0]}}\n'
    seq, frame = decode_frame(line, 456)
    assert seq == 7 and frame.capture_time_ns == 123 and frame.receive_time_ns == 456
    assert list(frame.bodies) == ["target"]


def test_bad_uris_and_options():
    for bad in ("sim://127.0.0.1", "sim://:5", "udp://h:5", "sim://h:5?x=1"):
        with pytest.raises(ConfigError, match="sim://HOST:PORT"):
            SimMocap(bad)
    with pytest.raises(ValueError):
        MocapDropouts(every_s=0)
    with pytest.raises(ValueError):
        MocapServer(dict, rate_hz=0)
