import itertools
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.geometry.transforms import Transform, quat_from_euler, quat_normalize, quat_to_matrix
from cfkit.io.mocap import MotionCaptureMocap
from cfkit.sim.mocap_server import MocapDropouts
from cfkit.sim.qtm_server import QtmServer, euler_xyz_deg, packet
from tests.sim.helpers import wait_until


def rotation_xyz(a1, a2, a3):
    """Rx(a1) Ry(a2) Rz(a3), angles in degrees: how libmotioncapture rebuilds a QTM rotation."""
    a1, a2, a3 = map(math.radians, (a1, a2, a3))
    rx = np.array([[1, 0, 0], [0, math.cos(a1), -math.sin(a1)], [0, math.sin(a1), math.cos(a1)]])
    ry = np.array([[math.cos(a2), 0, math.sin(a2)], [0, 1, 0], [-math.sin(a2), 0, math.cos(a2)]])
    rz = np.array([[math.cos(a3), -math.sin(a3), 0], [math.sin(a3), math.cos(a3), 0], [0, 0, 1]])
    return rx @ ry @ rz


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_euler_decomposition_rebuilds_the_rotation(q):
    q = quat_normalize(np.array(q))
    np.testing.assert_allclose(rotation_xyz(*euler_xyz_deg(q)), quat_to_matrix(q), atol=1e-6)


class MovingPoses:
    """Target at x = k / 100 m on call k, yaw growing; the observer still."""

    def __init__(self):
        self.calls = 0
        self.lock = threading.Lock()

    def __call__(self):
        with self.lock:
            k = self.calls
            self.calls += 1
        q = quat_from_euler(0.2, -0.1, 0.01 * k)
        target = Transform(quat_to_matrix(q), [k / 100, 0.5, 1.0])
        return {"target": target, "observer": ([-1.0, 0.0, 0.8], [0, 0, 0, 1])}


def test_stock_motioncapture_qualisys_backend_reads_the_simulator():
    source = MovingPoses()
    with QtmServer(source, rate_hz=100) as server, MotionCaptureMocap(server.uri) as mocap:
        frames = [mocap.read(2.0) for _ in range(20)]
    for f in frames:
        assert set(f.bodies) == {"target", "observer"}
        target = f.bodies["target"]
        k = round(target.position[0] * 100)
        np.testing.assert_allclose(target.position, [k / 100, 0.5, 1.0], atol=1e-5)  # float32 millimetres
        assert abs(target.quaternion @ quat_from_euler(0.2, -0.1, 0.01 * k)) == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_allclose(f.bodies["observer"].position, [-1.0, 0.0, 0.8], atol=1e-5)
    ks = [round(f.bodies["target"].position[0] * 100) for f in frames]
    assert all(b > a for a, b in itertools.pairwise(ks))


def test_a_dropped_body_is_absent_through_the_stock_library():
    dropouts = MocapDropouts(every_s=0.05, duration_s=0.025, seed=2)
    with QtmServer(MovingPoses(), rate_hz=200, dropouts=dropouts) as server, MotionCaptureMocap(server.uri) as mocap:
        frames = [mocap.read(2.0) for _ in range(60)]
    partial = [f for f in frames if len(f.bodies) == 1]
    assert len(partial) >= 10 and all(len(f.bodies) in (1, 2) for f in frames)


class RawClient:
    """A minimal QTM RT client over TCP, to check the bytes."""

    def __init__(self, address):
        host, base = address
        self.sock = socket.create_connection((host, base + 1), 2)

    def receive(self):
        header = self.exactly(8)
        size, kind = struct.unpack("<II", header)
        return kind, self.exactly(size - 8)

    def exactly(self, n):
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            assert chunk
            data += chunk
        return data

    def command(self, text):
        self.sock.sendall(packet(1, text.encode() + b"\0"))
        return self.receive()


def parse_6d_euler(payload):
    timestamp, frame, count = struct.unpack_from("<qII", payload)
    size, kind, bodies, _, _ = struct.unpack_from("<IIIHH", payload, 16)
    assert (count, kind, size) == (1, 6, 16 + 24 * bodies) and len(payload) == 16 + size
    return timestamp, frame, [struct.unpack_from("<6f", payload, 32 + 24 * i) for i in range(bodies)]


def test_protocol_bytes_and_tcp_streaming():
    with QtmServer(lambda: {"a": ([0.001, 0.002, 0.003], [0, 0, 0, 1])}, rate_hz=100) as server:
        client = RawClient(server.address)
        assert client.receive() == (1, b"QTM RT Interface connected\0")
        assert client.command("Version 1.19") == (1, b"Version set to 1.19\0")
        assert client.command("GetState") == (6, b"\x01")
        kind, xml = client.command("GetParameters 6D")
        assert kind == 2 and b"<The_6D><Bodies>1</Bodies><Body><Name>a</Name>" in xml
        assert client.command("Frobnicate") == (0, b"Parse error\0")
        kind, payload = client.command("GetCurrentFrame 6DEuler")
        assert kind == 3
        _, _, [body] = parse_6d_euler(payload)
        np.testing.assert_allclose(body, [1, 2, 3, 0, 0, 0], atol=1e-5)  # millimetres, degrees
        client.sock.sendall(packet(1, b"StreamFrames AllFrames 6DEuler\0"))  # no UDP: frames on TCP
        frames = [parse_6d_euler(client.receive()[1]) for _ in range(5)]
        assert [f[1] for f in frames] == list(range(frames[0][1], frames[0][1] + 5))
        assert all(b[0] > a[0] for a, b in itertools.pairwise(frames))
        client.sock.close()


def test_untracked_bodies_are_nan_and_lost_frames_are_not_sent():
    dropouts = MocapDropouts(every_s=0.05, duration_s=0.02, whole_frames=False, seed=0)
    with QtmServer(lambda: {"a": ([0, 0, 1], [0, 0, 0, 1]), "b": ([1, 0, 1], [0, 0, 0, 1])}, rate_hz=200,
                   dropouts=dropouts) as server:
        client = RawClient(server.address)
        client.receive()
        client.command("Version 1.19")
        client.command("GetParameters 6D")
        client.sock.sendall(packet(1, b"StreamFrames AllFrames 6DEuler\0"))
        frames = [parse_6d_euler(client.receive()[1]) for _ in range(30)]
        client.sock.close()
    nan_rows = [row for _, _, bodies in frames for row in bodies if math.isnan(row[0])]
    assert nan_rows and all(all(math.isnan(v) for v in row) for row in nan_rows)
    with QtmServer(lambda: {"a": ([0, 0, 1], [0, 0, 0, 1])}, rate_hz=200,
                   dropouts=MocapDropouts(every_s=0.05, duration_s=0.02, whole_frames=True)) as server:
        client = RawClient(server.address)
        client.receive()
        client.sock.sendall(packet(1, b"StreamFrames AllFrames 6DEuler\0"))
        start = time.monotonic()
        numbers = [parse_6d_euler(client.receive()[1])[1] for _ in range(30)]
        client.sock.close()
    assert time.monotonic() - start < 2
    assert any(b - a > 3 for a, b in itertools.pairwise(numbers))  # frame numbers jump


def test_a_client_that_does_not_read_is_dropped_and_the_others_keep_streaming():
    with QtmServer(lambda: {"a": ([0, 0, 1], [0, 0, 0, 1])}, rate_hz=500) as server:
        stuck = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
        stuck.connect((server.address[0], server.address[1] + 1))
        assert wait_until(lambda: len(server._clients) == 1, 2.0)
        # A small send buffer fills in a fraction of a second (the kernel's autotuning would take minutes).
        server._clients[0].sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        stuck.sendall(packet(1, b"StreamFrames AllFrames 6DEuler\0"))  # then it never reads
        reader = RawClient(server.address)
        assert reader.receive()[0] == 1
        reader.sock.sendall(packet(1, b"StreamFrames AllFrames 6DEuler\0"))
        assert wait_until(lambda: len(server._clients) == 1, 6.0)  # the stuck one is gone
        frames = [parse_6d_euler(reader.receive()[1])[1] for _ in range(50)]
        assert frames == sorted(frames) and frames[-1] - frames[0] < 200  # streaming on, no 2 s gap in the 50
        stuck.close()
        reader.sock.close()
