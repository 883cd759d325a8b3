"""A simulated AI-deck: the WiFi image streamer's CPX-over-TCP stream, byte for byte.

Like the ESP32, the server accepts one client at a time and, like the GAP8 (which streams only once the ESP32
reports a connected client), it sends nothing until a client is connected. Each frame is the wifi-img-streamer's:
a header packet (`0D 00 63 05 BC ...`: GAP8 -> HOST, APP, LP = 1, then `<BHHBBI` magic, width, height, depth,
type, size), then the image in 1020-byte packets, the last one shorter (JPEG: file header, body chunks, end
marker). `tests/sim/test_aideck_server.py` checks the bytes against the worked example of the reference notes
(raw 324x244) and receives frames with a re-implementation of the Bitcraze `opencv-viewer.py` receive loop.

Fault injection: `drop_every_s` cuts the connection in the middle of a frame (mid-packet) every so many
seconds of streaming; the client must reconnect.

Example:
    with AideckServer(lambda: world.render(), fps=30) as server:
        print(server.uri)  # tcp://127.0.0.1:<port>
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cfkit.io.cpx import STREAMER_ROUTE, ImageHeader, ImageType, image_packets
from cfkit.sim.tcp_server import TcpServer

log = logging.getLogger(__name__)


@dataclass
class AideckServerStats:
    """Counters since `start()`.

    Attributes:
        connections: clients accepted.
        frames_sent: frames sent whole.
        frames_cut: frames cut off by an injected drop.
        bytes_sent: bytes written to clients.
    """

    connections: int = 0
    frames_sent: int = 0
    frames_cut: int = 0
    bytes_sent: int = 0


def encode_frame(image: np.ndarray, jpeg: bool = False, jpeg_quality: int = 90) -> bytes:
    """One frame as the wifi-img-streamer puts it on the TCP stream.

    Args:
        image: uint8 `(height, width)` or `(height, width, depth)`, row-major, top row first.
        jpeg: send a JPEG (type 1) instead of raw pixels (type 0).
        jpeg_quality: OpenCV JPEG quality, 0-100.

    Raises:
        ValueError: not a uint8 image of 2 or 3 dimensions.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"frame_source must return a uint8 (H, W) or (H, W, D) image, got {image.dtype} "
                         f"{image.shape}")
    height, width = image.shape[:2]
    depth = 1 if image.ndim == 2 else image.shape[2]
    if jpeg:
        import cv2

        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError(f"OpenCV could not JPEG-encode a {image.shape} image")
        data = encoded.tobytes()
        header = ImageHeader(width, height, depth, ImageType.JPEG, len(data))
    else:
        data = np.ascontiguousarray(image).tobytes()
        header = ImageHeader(width, height, depth, ImageType.RAW, len(data))
    return b"".join(image_packets(header, data, STREAMER_ROUTE))


class AideckServer(TcpServer):
    """Streams `frame_source()` images at `fps` to one TCP client at a time.

    Args:
        frame_source: returns the uint8 image of "now" (called once per frame, from the server thread; make it
            thread-safe, e.g. render under the simulation's lock).
        host: interface to bind; 127.0.0.1 unless told otherwise.
        port: TCP port; 0 picks a free one (see `address` after `start()`).
        fps: frames per second (the server falls back to as fast as it can when the source is slower).
        jpeg: send JPEG frames instead of raw.
        jpeg_quality: OpenCV JPEG quality, 0-100.
        drop_every_s: cut the connection mid-frame after every so many seconds of streaming (None: never).
        send_timeout_s: a client that accepts no data for this long is dropped, s.
    """

    name = "AI-deck"
    scheme = "tcp"  # what `CpxCamera` takes
    backlog = 1  # one client, as the ESP32

    def __init__(
        self,
        frame_source: Callable[[], np.ndarray],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        fps: float = 30.0,
        jpeg: bool = False,
        jpeg_quality: int = 90,
        drop_every_s: float | None = None,
        send_timeout_s: float = 2.0,
    ):
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if drop_every_s is not None and not drop_every_s > 0:
            raise ValueError(f"drop_every_s must be positive, got {drop_every_s}")
        super().__init__(host, port)
        self.frame_source = frame_source
        self.fps = fps
        self.jpeg = jpeg
        self.jpeg_quality = jpeg_quality
        self.drop_every_s = drop_every_s
        self.send_timeout_s = send_timeout_s
        self.stats = AideckServerStats()
        self._client: socket.socket | None = None
        self._lock = threading.Lock()
        self.client_connected = threading.Event()

    def _workers(self) -> list[tuple[Callable[[], None], str]]:
        return [(self._serve, "aideck-server")]

    def _interrupt(self) -> None:
        with self._lock:
            if self._client is not None:
                with contextlib.suppress(OSError):
                    self._client.shutdown(socket.SHUT_RDWR)

    def _serve(self) -> None:
        listener = self._listener
        while not self._stop.is_set():
            # Poll so that stop() needs no socket trickery to wake the accept.
            readable, _, _ = select.select([listener], [], [], 0.1)
            if not readable:
                continue
            try:
                client, peer = listener.accept()
            except OSError:
                continue
            client.settimeout(self.send_timeout_s)
            with self._lock:
                self._client = client
            self.stats.connections += 1
            self.client_connected.set()
            log.info("AI-deck server: client %s:%d connected", *peer[:2])
            try:
                self._stream(client)
            except OSError as exc:
                log.info("AI-deck server: client gone (%s)", exc.strerror or exc)
            finally:
                with self._lock:
                    self._client = None
                self.client_connected.clear()
                client.close()

    def _stream(self, client: socket.socket) -> None:
        period = 1.0 / self.fps
        start = next_t = time.monotonic()
        next_drop = start + self.drop_every_s if self.drop_every_s else None
        while not self._stop.is_set():
            delay = next_t - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            now = time.monotonic()
            # Keep the schedule, but after a hiccup of more than a frame do not burst to catch up.
            next_t = max(next_t + period, now)
            try:
                wire = encode_frame(self.frame_source(), self.jpeg, self.jpeg_quality)
            except Exception:  # the source is the caller's code: report it, keep the server up
                log.exception("AI-deck server: frame_source failed; dropping the client")
                return
            if next_drop is not None and now >= next_drop:
                # Cut inside a packet in the middle of the frame, as a WiFi drop would.
                cut = len(wire) // 2 + 7
                client.sendall(wire[:cut])
                self.stats.bytes_sent += cut
                self.stats.frames_cut += 1
                log.info("AI-deck server: injected drop mid-frame")
                with contextlib.suppress(OSError):
                    client.shutdown(socket.SHUT_RDWR)
                return
            client.sendall(wire)
            self.stats.bytes_sent += len(wire)
            self.stats.frames_sent += 1
            self._drain(client)

    @staticmethod
    def _drain(client: socket.socket) -> None:
        """Discard what the client sent (the ESP32 would route it); a closed client raises."""
        # select, not MSG_DONTWAIT: a socket with a timeout waits for data before trying the flag.
        while select.select([client], [], [], 0)[0]:
            data = client.recv(4096)
            if not data:
                raise ConnectionResetError(0, "client closed the connection")
