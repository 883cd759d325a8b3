"""`CpxCamera`: the AI-deck camera port, a CPX-over-TCP client for the WiFi image streamer.

It connects to the ESP32 (`tcp://192.168.4.1:5000` in access-point mode) or to the simulated AI-deck, runs one
reader thread that `recv_into`s a preallocated buffer and reassembles frames with
`cfkit.io.cpx.ImageStreamParser` (per packet work only, never per byte), and reconnects with backoff when the
stream drops or stalls.

The stock streamer sends neither a frame counter nor a timestamp, so both are reconstructed on the host:
- `capture_time_ns` = host time of the `recv` that completed the frame's header packet minus `latency_s`.
  The GAP8 sends the header right after the capture ends, so the header's arrival is the closest observable
  instant to the exposure; `latency_s` (default 0) is the capture-to-header delay (readout, half the exposure,
  WiFi latency) when it has been measured for a setup.
- `frame_id` counts frame slots: +1 per frame, plus one per frame that started but never arrived whole, plus,
  across a reconnection, the frames the source sent while the link was down or silent, estimated from the
  frame period (the configured `fps`, else the median of recent header intervals on one connection). So a
  gap in `frame_id` is a drop and `dropped_frames` is the sum of the gaps (plus frames that arrived but did
  not decode or did not fit the queue).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import socket
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Self
from urllib.parse import parse_qsl, urlsplit

from cfkit.errors import ConfigError, LinkLost, LinkTimeout
from cfkit.io.cpx import MAX_IMAGE_BYTES, MAX_SIDE, ImageMessage, ImageStreamParser, ParserStats, decode_image
from cfkit.io.ports import CameraFrame

log = logging.getLogger(__name__)

DEFAULT_PORT = 5000  # the ESP32's CPX server port
CAMERA_URI_FORMS = "tcp://HOST[:PORT][?fps=F&latency_ms=L] (PORT defaults to 5000)"
_WHAT = "AI-deck camera"
_PERIOD_WINDOW = 15  # header intervals kept for the median frame period


@dataclass
class CameraStats:
    """The client's counters.

    Attributes:
        frames: frames delivered to the queue.
        dropped: frame slots lost (see `CpxCamera.dropped_frames`).
        undecodable: frames that arrived whole but did not decode (JPEG).
        queue_overflow: frames discarded because nobody read them in time.
        reconnects: successful reconnections after a drop or a stall.
        parser: the reassembler's counters.
    """

    frames: int
    dropped: int
    undecodable: int
    queue_overflow: int
    reconnects: int
    parser: ParserStats


def parse_camera_uri(uri: str) -> tuple[str, int, dict[str, str]]:
    """Split `tcp://HOST[:PORT][?key=value&...]` into host, port and query.

    Raises:
        ConfigError: not of that form.
    """
    parts = urlsplit(uri)
    try:
        port = parts.port
    except ValueError:
        port = -1
    if parts.scheme != "tcp" or not parts.hostname or port == -1 or parts.path not in ("", "/"):
        raise ConfigError(f"camera URI {uri!r} is malformed; expected {CAMERA_URI_FORMS}")
    return parts.hostname, port or DEFAULT_PORT, dict(parse_qsl(parts.query, keep_blank_values=True))


class CpxCamera:
    """Frames from the AI-deck's WiFi image streamer (raw or JPEG, any image size).

    Args:
        uri: `tcp://HOST[:PORT]`; the query may set `fps` and `latency_ms` (keyword arguments win).
        fps: the streamer's frame rate, for counting frames lost while the link is down (default: estimated).
        latency_s: capture-to-header delay subtracted from the header's arrival time, s.
        stall_timeout_s: no byte for this long on an open connection counts as a drop (the real streamer is
            known to stall without closing the socket), s.
        give_up_after_s: after a drop, keep reconnecting this long before `read` raises `LinkLost`
            (None: forever), s.
        queue_frames: frames buffered for `read`; older ones are discarded (and counted) when it is full.
        max_side: largest width or height accepted, pixels.
        max_image_bytes: largest image accepted, bytes.

    Raises:
        ConfigError: a malformed URI or option.
    """

    def __init__(
        self,
        uri: str = f"tcp://192.168.4.1:{DEFAULT_PORT}",
        *,
        fps: float | None = None,
        latency_s: float | None = None,
        stall_timeout_s: float = 2.0,
        give_up_after_s: float | None = 10.0,
        queue_frames: int = 64,
        max_side: int = MAX_SIDE,
        max_image_bytes: int = MAX_IMAGE_BYTES,
    ):
        self.uri = uri
        self.host, self.port, query = parse_camera_uri(uri)
        unknown = set(query) - {"fps", "latency_ms"}
        if unknown:
            raise ConfigError(f"camera URI {uri!r}: unknown option {sorted(unknown)[0]!r} (known: fps, latency_ms)")
        try:
            if fps is None and "fps" in query:
                fps = float(query["fps"])
            if latency_s is None:
                latency_s = float(query.get("latency_ms", 0.0)) / 1000
        except ValueError as exc:
            raise ConfigError(f"camera URI {uri!r}: {exc}") from None
        if fps is not None and not fps > 0:
            raise ConfigError(f"camera fps must be positive, got {fps}")
        if not latency_s >= 0 or not stall_timeout_s > 0 or queue_frames < 1:
            raise ConfigError("camera latency must be >= 0, stall timeout > 0 and queue at least 1 frame")
        self.fps = fps
        self.latency_s = latency_s
        self.stall_timeout_s = stall_timeout_s
        self.give_up_after_s = give_up_after_s
        self._parser = ImageStreamParser(max_side, max_image_bytes)
        self._queue: queue.Queue[CameraFrame | None] = queue.Queue(maxsize=queue_frames)
        self._lock = threading.Lock()  # guards _sock and the counters read by other threads
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lost: str | None = None
        self._closed = False
        # Frame slot bookkeeping (reader thread; read elsewhere under _lock).
        self._last_id = -1
        self._last_header_ns: int | None = None
        self._last_conn = -1
        self._conn = 0
        self._incomplete_seen = 0
        self._intervals: deque[int] = deque(maxlen=_PERIOD_WINDOW)
        self._dropped_slots = 0
        self._frames = 0
        self._undecodable = 0
        self._overflow = 0
        self._reconnects = 0

    # -- port API -------------------------------------------------------------------------------------------

    def open(self, timeout_s: float = 5.0) -> None:
        """Connect and start the reader thread.

        Raises:
            LinkTimeout: nothing accepted the connection within `timeout_s` (refusals are retried until then).
            ConfigError: the host name does not resolve.
        """
        if self._thread is not None:
            raise RuntimeError(f"{self.uri} is already open")
        if self._closed:
            raise RuntimeError(f"{self.uri} was closed; make a new CpxCamera")
        sock, why = self._connect(time.monotonic() + timeout_s)
        if sock is None:
            raise LinkTimeout(_WHAT, self.uri, timeout_s, why)
        self._sock = sock
        self._thread = threading.Thread(target=self._run, name=f"cpx-camera {self.host}:{self.port}", daemon=True)
        self._thread.start()

    def read(self, timeout_s: float = 1.0) -> CameraFrame:
        """The oldest frame not yet read.

        Raises:
            LinkTimeout: no frame within `timeout_s` (the client keeps reconnecting in the background).
            LinkLost: the link is down and reconnecting gave up after `give_up_after_s`.
        """
        if self._thread is None or self._closed:
            raise RuntimeError(f"{self.uri} is not open")
        try:
            frame = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            frame = None
        if frame is None:
            if self._lost is not None:
                self._queue.put_nowait(None)  # keep later reads failing at once
                raise LinkLost(_WHAT, self.uri, self._lost)
            raise LinkTimeout(_WHAT, self.uri, timeout_s, "no frame")
        return frame

    @property
    def dropped_frames(self) -> int:
        """Frame slots that never reached `read`: incomplete, corrupt, missed while the link was down, or
        discarded from a full queue."""
        with self._lock:
            return self._dropped_locked()

    @property
    def stats(self) -> CameraStats:
        """A snapshot of the counters."""
        with self._lock:
            return CameraStats(self._frames, self._dropped_locked(), self._undecodable, self._overflow,
                               self._reconnects, ParserStats(**vars(self._parser.stats)))

    def _dropped_locked(self) -> int:
        # Incomplete frames after the last delivered one are not in _dropped_slots yet.
        pending = self._parser.stats.incomplete + self._undecodable - self._incomplete_seen
        return self._dropped_slots + pending + self._overflow

    def close(self) -> None:
        """Stop the reader thread and close the socket (idempotent)."""
        self._closed = True
        self._stop.set()
        with self._lock:
            if self._sock is not None:
                _shutdown(self._sock)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reader thread --------------------------------------------------------------------------------------

    def _connect(self, deadline: float) -> tuple[socket.socket | None, str]:
        """Try to connect until `deadline` (monotonic); refused connections are retried."""
        why = "nothing accepted the connection"
        while not self._stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None, why
            try:
                sock = socket.create_connection((self.host, self.port), timeout=min(remaining, 2.0))
            except socket.gaierror as exc:
                raise ConfigError(f"camera URI {self.uri!r}: cannot resolve {self.host!r} ({exc.strerror})") from None
            except TimeoutError:
                why = "connection attempt timed out"
                continue
            except OSError as exc:
                why = exc.strerror or str(exc)
                self._stop.wait(min(0.05, max(0.0, deadline - time.monotonic())))
                continue
            sock.settimeout(self.stall_timeout_s)
            with contextlib.suppress(OSError):  # a smaller kernel buffer only costs throughput headroom
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            return sock, ""
        return None, "closed"

    def _run(self) -> None:
        try:
            self._read_loop()
        except BaseException as exc:
            # A bug, not a link problem: make read() fail loudly instead of timing out forever.
            self._lost = f"the reader thread failed ({type(exc).__name__}: {exc})"
            self._put(None)
            raise
        finally:
            with self._lock:
                if self._sock is not None:
                    self._sock.close()
                    self._sock = None

    def _read_loop(self) -> None:
        parser = self._parser
        sock = self._sock
        while not self._stop.is_set():
            if sock is None:
                sock = self._reconnect()
                if sock is None:
                    break
            try:
                n = sock.recv_into(parser.recv_buffer())
                reason = "the server closed the connection"
            except TimeoutError:
                n, reason = 0, f"no data for {self.stall_timeout_s:g} s"
            except OSError as exc:
                n, reason = 0, exc.strerror or str(exc)
            if n == 0:
                if self._stop.is_set():
                    break
                log.warning("%s: %s; reconnecting", self.uri, reason)
                with self._lock:
                    parser.reset()
                    self._sock = None
                sock.close()
                sock = None
                continue
            now_ns = time.time_ns()
            for message in parser.commit(n, now_ns):
                self._deliver(message)

    def _reconnect(self) -> socket.socket | None:
        """Reconnect with backoff; None once stopped or after `give_up_after_s`."""
        down_since = time.monotonic()
        backoff = 0.05
        while not self._stop.wait(backoff):
            deadline = time.monotonic() + 1.0
            if self.give_up_after_s is not None:
                deadline = min(deadline, down_since + self.give_up_after_s)
            sock, why = self._connect(deadline)
            if sock is not None:
                with self._lock:
                    if self._stop.is_set():
                        sock.close()
                        return None
                    self._sock = sock
                    self._conn += 1
                    self._reconnects += 1
                log.info("%s: reconnected", self.uri)
                return sock
            if self.give_up_after_s is not None and time.monotonic() - down_since >= self.give_up_after_s:
                self._lost = f"no reconnection within {self.give_up_after_s:g} s ({why})"
                self._put(None)
                return None
            backoff = min(backoff * 2, 1.0)
        return None

    def _deliver(self, message: ImageMessage) -> None:
        image = decode_image(message)
        with self._lock:
            if image is None:
                self._undecodable += 1
                return
            t = message.header_time_ns
            incomplete = self._parser.stats.incomplete + self._undecodable
            advance = 1 + incomplete - self._incomplete_seen
            self._incomplete_seen = incomplete
            if self._last_header_ns is not None:
                dt = t - self._last_header_ns
                if self._conn == self._last_conn:
                    # On one connection TCP loses nothing and the streamer skips no capture: every frame that
                    # is not here was seen incomplete, and a long interval is a slow frame, not a lost one.
                    if advance == 1 and dt > 0:
                        self._intervals.append(dt)
                else:
                    period = self._period_ns()
                    if period:
                        # Frames the source sent while the link was down. A slot counts as missed only past
                        # 1.75 periods, so the reconnection's own delay is not a lost frame.
                        advance = max(advance, int(dt / period + 0.25))
            self._dropped_slots += advance - 1
            self._last_id += advance
            self._last_header_ns = t
            self._last_conn = self._conn
            self._frames += 1
            frame = CameraFrame(image, self._last_id, t - round(self.latency_s * 1e9), message.complete_time_ns)
        self._put(frame)

    def _period_ns(self) -> float | None:
        if self.fps is not None:
            return 1e9 / self.fps
        if len(self._intervals) >= 3:
            return statistics.median(self._intervals)
        return None

    def _put(self, frame: CameraFrame | None) -> None:
        while True:
            try:
                self._queue.put_nowait(frame)
                return
            except queue.Full:
                try:
                    if self._queue.get_nowait() is not None:
                        with self._lock:
                            self._overflow += 1
                except queue.Empty:
                    pass


def _shutdown(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):  # already disconnected
        sock.shutdown(socket.SHUT_RDWR)
