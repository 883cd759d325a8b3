import contextlib
import itertools
import socket
import threading
import time

import cv2
import numpy as np
import pytest

from cfkit.errors import ConfigError, LinkLost, LinkTimeout
from cfkit.io.camera import CpxCamera, parse_camera_uri
from cfkit.io.cpx import CpxHeader, Function, ImageHeader, ImageType, Target, encode_packet, image_packets
from cfkit.io.ports import Camera
from cfkit.sim.aideck_server import AideckServer
from tests.io.camera_helpers import CountingSource
from tests.sim.helpers import wait_until


def read_until(camera, done, limit_s=10.0):
    """Frames read until `done(frames)` holds (a test failure after `limit_s`)."""
    frames, end = [], time.monotonic() + limit_s
    while not done(frames):
        assert time.monotonic() < end, f"not done after {len(frames)} frames"
        frames.append(camera.read(2.0))
    return frames


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_frames_arrive_intact_and_in_order_at_46_fps():
    source = CountingSource(320, 320)
    with AideckServer(source, fps=46) as server, CpxCamera(server.uri) as camera:
        assert isinstance(camera, Camera)
        frames = read_until(camera, lambda frames: len(frames) >= 25)
        assert camera.dropped_frames == 0
    indices = [CountingSource.index(f.image) for f in frames]
    assert indices == list(range(indices[0], indices[0] + len(frames)))
    assert [f.frame_id for f in frames] == list(range(frames[0].frame_id, frames[0].frame_id + len(frames)))
    for f, k in zip(frames, indices, strict=True):
        assert f.image.shape == (320, 320) and f.image.dtype == np.uint8
        np.testing.assert_array_equal(f.image, source.expected(k))
        assert f.capture_time_ns <= f.receive_time_ns
    capture = np.array([f.capture_time_ns for f in frames], dtype=np.int64)
    assert np.all(np.diff(capture) > 0)
    # Headers arrive at the server's pace: the capture times say 46 fps.
    assert np.median(np.diff(capture)) / 1e9 == pytest.approx(1 / 46, rel=0.15)


@pytest.mark.parametrize("width,height", [(324, 244), (160, 160), (161, 3)])
def test_odd_image_sizes(width, height):
    source = CountingSource(width, height, seed=width)
    with AideckServer(source, fps=60) as server, CpxCamera(server.uri) as camera:
        frames = [camera.read(2.0) for _ in range(8)]
    for f in frames:
        assert f.image.shape == (height, width)
        np.testing.assert_array_equal(f.image, source.expected(CountingSource.index(f.image)))


def test_jpeg_mode():
    rng = np.random.default_rng(1)
    image = cv2.GaussianBlur(rng.integers(0, 256, (244, 324), dtype=np.uint8), (15, 15), 5)
    with AideckServer(lambda: image, fps=40, jpeg=True, jpeg_quality=95) as server, CpxCamera(server.uri) as cam:
        frames = [cam.read(2.0) for _ in range(5)]
        assert cam.stats.parser.frames >= 5 and cam.dropped_frames == 0
    for f in frames:
        assert f.image.shape == (244, 324)
        assert np.abs(f.image.astype(int) - image).mean() < 2.0


def test_reconnects_after_mid_frame_drops_and_never_returns_a_corrupt_frame():
    source = CountingSource(320, 320, seed=3)
    with AideckServer(source, fps=50, drop_every_s=0.15) as server, CpxCamera(server.uri) as camera:
        frames = read_until(camera, lambda frames: camera.stats.reconnects >= 3)
        stats, cut = camera.stats, server.stats.frames_cut
    assert cut >= 3 and stats.reconnects >= 3
    assert stats.parser.incomplete >= cut - 1  # the last cut may not be seen yet
    indices = [CountingSource.index(f.image) for f in frames]
    for f, k in zip(frames, indices, strict=True):
        np.testing.assert_array_equal(f.image, source.expected(k))
    ids = [f.frame_id for f in frames]
    assert all(b > a for a, b in itertools.pairwise(ids))
    # Every source frame missing between two delivered ones shows as a frame_id gap at least as large.
    pairs = list(zip(ids, indices, strict=True))
    for (a, ka), (b, kb) in itertools.pairwise(pairs):
        assert b - a >= kb - ka
    assert camera.dropped_frames >= sum(b - a - 1 for a, b in itertools.pairwise(ids)) >= cut - 1


class ScriptedServer:
    """A TCP server that runs `script(conn)` for each client (one at a time)."""

    def __init__(self, script):
        self.script = script
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.listener.settimeout(0.1)
        self.uri = f"tcp://127.0.0.1:{self.listener.getsockname()[1]}"
        self.connections = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)

    def serve(self):
        while not self.stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except TimeoutError:
                continue
            self.connections += 1
            with conn, contextlib.suppress(OSError):
                self.script(conn, self.connections)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.listener.close()


def test_resynchronises_after_injected_garbage():
    rng = np.random.default_rng(7)
    images = [rng.integers(0, 256, (60, 80), dtype=np.uint8) for _ in range(6)]
    crtp = encode_packet(CpxHeader(Target.HOST, Target.STM32, Function.CRTP), b"\x01\x02")
    done = threading.Event()

    def script(conn, _):
        for i, image in enumerate(images):
            packets = image_packets(ImageHeader(80, 60, 1, ImageType.RAW, image.size), image.tobytes())
            if i == 2:  # garbage between two chunks, and a stray CRTP packet
                packets.insert(2, bytes(rng.integers(0, 256, 777, dtype=np.uint8)) + crtp)
            conn.sendall(b"".join(packets))
        done.wait(5)

    with ScriptedServer(script) as server, CpxCamera(server.uri, fps=30) as camera:
        got = []
        with pytest.raises(LinkTimeout):
            while True:
                got.append(camera.read(0.3))
        stats = camera.stats
        done.set()
    sent = [im.tobytes() for im in images]
    assert [g.image.tobytes() for g in got] == [s for i, s in enumerate(sent) if i != 2]
    assert stats.parser.resyncs >= 1 and stats.parser.garbage_bytes > 0 and stats.dropped >= 1


def test_stall_without_close_triggers_a_reconnect():
    image = np.arange(100, dtype=np.uint8).reshape(10, 10)
    wire = b"".join(image_packets(ImageHeader(10, 10, 1, ImageType.RAW, 100), image.tobytes()))
    release = threading.Event()

    def script(conn, n):
        conn.sendall(wire)
        if n == 1:
            conn.recv(1)  # the stock streamer's failure mode: silence on an open socket (until the client leaves)
        else:
            conn.sendall(wire)
            release.wait(5)

    with ScriptedServer(script) as server, CpxCamera(server.uri, stall_timeout_s=0.3) as camera:
        frames = [camera.read(2.0) for _ in range(3)]
        reconnects = camera.stats.reconnects
        release.set()
    assert all(np.array_equal(f.image, image) for f in frames) and reconnects == 1


def test_connect_timeout_when_nothing_listens():
    uri = f"tcp://127.0.0.1:{free_port()}"
    start = time.monotonic()
    with pytest.raises(LinkTimeout, match=uri):
        CpxCamera(uri).open(timeout_s=0.3)
    assert time.monotonic() - start < 1.5


def test_gives_up_with_link_lost_when_the_server_is_gone():
    with AideckServer(CountingSource(32, 32), fps=30) as server:
        camera = CpxCamera(server.uri, give_up_after_s=0.3)
        camera.open()
        camera.read(2.0)
    try:
        with pytest.raises(LinkLost, match=server.uri):
            for _ in range(100):
                camera.read(0.5)
        with pytest.raises(LinkLost):  # and stays lost
            camera.read(0.01)
    finally:
        camera.close()
        camera.close()


def test_full_queue_discards_the_oldest_frames_and_counts_them():
    with AideckServer(CountingSource(64, 64), fps=100) as server, CpxCamera(server.uri, queue_frames=2) as camera:
        first = camera.read(2.0)
        assert wait_until(lambda: camera.stats.queue_overflow >= 3, 3.0)
        later = camera.read(1.0)
        assert camera.stats.queue_overflow >= 3 and camera.dropped_frames >= 3
    assert later.frame_id - first.frame_id > 3


def test_uri_parsing_and_construction_touches_nothing():
    assert parse_camera_uri("tcp://192.168.4.1") == ("192.168.4.1", 5000, {})
    assert parse_camera_uri("tcp://localhost:6000?fps=20") == ("localhost", 6000, {"fps": "20"})
    cam = CpxCamera("tcp://10.0.0.1:5000?fps=46&latency_ms=8")
    assert cam.fps == 46 and cam.latency_s == pytest.approx(0.008)
    for bad in ("udp://1.2.3.4:5000", "tcp://:5000", "tcp://host:99999", "tcp://host:5000/x", "host:5000"):
        with pytest.raises(ConfigError, match="tcp://HOST"):
            CpxCamera(bad)
    with pytest.raises(ConfigError, match="unknown option"):
        CpxCamera("tcp://host?colour=1")
    with pytest.raises(ConfigError):
        CpxCamera("tcp://host?fps=fast")
    with pytest.raises(RuntimeError):
        cam.read(0.01)
    cam.close()
