import socket
import struct
import time

import cv2
import numpy as np
import pytest

from cfkit.sim.aideck_server import AideckServer, encode_frame


def rx_bytes(sock, size):
    data = bytearray()
    while len(data) < size:
        chunk = sock.recv(size - len(data))
        assert chunk, "server closed the connection"
        data.extend(chunk)
    return bytes(data)


def viewer_receive(sock):
    """The Bitcraze opencv-viewer.py receive loop as the reference notes describe it (not its code):
    read a packet, unpack its data as the image header; if the magic matches, append the data of the
    following packets until `size` bytes are in. It checks neither function nor route on the chunks."""
    length, routing, function = struct.unpack("<HBB", rx_bytes(sock, 4))
    magic, width, height, depth, fmt, size = struct.unpack("<BHHBBI", rx_bytes(sock, length - 2))
    assert magic == 0xBC
    stream = bytearray()
    while len(stream) < size:
        length, _, _ = struct.unpack("<HBB", rx_bytes(sock, 4))
        stream.extend(rx_bytes(sock, length - 2))
    return (routing, function), (width, height, depth, fmt, size), bytes(stream)


def test_header_bytes_match_the_reference_worked_example():
    wire = encode_frame(np.zeros((244, 324), np.uint8))
    assert wire[:15] == bytes.fromhex("0D 00 63 05 BC 44 01 F4 00 01 00 D0 34 01 00")
    assert len(wire) == 79_383


def test_bitcraze_viewer_logic_receives_raw_and_jpeg_frames():
    image = cv2.GaussianBlur(np.random.default_rng(0).integers(0, 256, (244, 324), dtype=np.uint8), (9, 9), 3)
    with AideckServer(lambda: image, fps=30) as server, socket.create_connection(server.address, 2) as sock:
        for _ in range(3):
            route, header, data = viewer_receive(sock)
            assert route == (0x63, 0x05) and header == (324, 244, 1, 0, 324 * 244)
            np.testing.assert_array_equal(np.frombuffer(data, np.uint8).reshape(244, 324), image)
    with AideckServer(lambda: image, fps=30, jpeg=True) as server, socket.create_connection(server.address, 2) as sock:
        route, (width, height, depth, fmt, size), data = viewer_receive(sock)
        assert (width, height, depth, fmt) == (324, 244, 1, 1) and len(data) == size
        decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert decoded.shape == (244, 324) and np.abs(decoded.astype(int) - image).mean() < 3


def test_streams_only_to_a_connected_client_one_at_a_time():
    with AideckServer(lambda: np.zeros((8, 8), np.uint8), fps=50) as server:
        first = socket.create_connection(server.address, 2)
        assert server.client_connected.wait(2)
        viewer_receive(first)
        second = socket.create_connection(server.address, 2)  # queued in the backlog, as on the ESP32
        for _ in range(3):
            viewer_receive(first)  # the server streamed on to the first client, leaving the second waiting
        assert server.stats.connections == 1
        first.close()
        second.settimeout(2)
        viewer_receive(second)
        second.close()
        assert server.stats.connections == 2


def test_frame_rate_and_injected_drop_mid_frame():
    source = lambda: np.zeros((100, 100), np.uint8)  # noqa: E731
    with AideckServer(source, fps=40, drop_every_s=0.3) as server, socket.create_connection(server.address, 2) as sock:
        received = bytearray()
        start = time.monotonic()
        while chunk := sock.recv(65536):
            received.extend(chunk)
        elapsed = time.monotonic() - start
    frame = len(encode_frame(np.zeros((100, 100), np.uint8)))
    whole, rest = divmod(len(received), frame)
    # Cut once 0.3 s have passed; paced at 40 fps, at most the 12 frames of 0.3 s (+1 for timer jitter) came first.
    assert elapsed > 0.25 and 1 <= whole <= 13
    assert 0 < rest < frame and rest % 1024 not in (0, 15)  # cut inside a packet
    assert server.stats.frames_cut == 1 and server.stats.frames_sent == whole


def test_encode_frame_rejects_non_images():
    with pytest.raises(ValueError, match="uint8"):
        encode_frame(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError):
        AideckServer(lambda: None, fps=0)


def test_stop_is_idempotent_and_the_address_survives_it():
    server = AideckServer(lambda: np.zeros((4, 4), np.uint8))
    host, port = server.start()
    assert host == "127.0.0.1" and port > 0 and server.uri == f"tcp://127.0.0.1:{port}"
    server.stop()
    server.stop()
    assert server.address == (host, port)
