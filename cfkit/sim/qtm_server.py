"""Simulated Qualisys QTM: enough of the QTM real-time (RT) protocol for the stock `motioncapture` library.

With it, `--mocap qualisys://127.0.0.1:<base port>` works against the simulator through the very code a
Qualisys user runs (libmotioncapture's qualisys backend, built on Qualisys' C++ RT SDK).

Protocol (QTM RT protocol 1.x, little-endian variant; read from the Qualisys C++ SDK's `RTProtocol.cpp` and
`RTPacket.cpp` to learn it):
- TCP on base port + 1 (the SDK adds 1 for little-endian, protocol >= 1.1). Every packet, both ways:
  `u32 size (header included) | u32 type | payload`; types 0 error, 1 command, 2 XML, 3 data, 6 event.
  Strings are NUL-terminated.
- The server greets with the command "QTM RT Interface connected". Commands answered here: `Version x.y`
  ("Version set to x.y"), `GetState`/`GetLastEvent` (an event packet), `QTMVersion`, `ByteOrder`,
  `GetParameters ...` (XML with the 6DOF bodies in the <= 1.20 layout: `<The_6D><Bodies>N</Bodies><Body><Name>`),
  `StreamFrames AllFrames|Frequency:n|FrequencyDivisor:n [UDP[:addr]:port] components` and `StreamFrames Stop`,
  `GetCurrentFrame components`, `Disconnect`. Anything else gets an error packet "Parse error".
- Data packets: `i64 timestamp (us) | u32 frame number | u32 component count`, then per component
  `u32 size | u32 type | ...`. Only 6DOF Euler (type 6) is served: `u32 body count | u16 2D drop rate |
  u16 out-of-sync rate`, then per body `x y z` (mm) and three angles (degrees) as float32, in the order of the
  XML's bodies. An untracked body has NaN coordinates (what QTM sends, and what libmotioncapture skips). With
  `UDP:port` the frames go as datagrams to the client's address on that port (libmotioncapture asks for 6734),
  otherwise over the TCP connection.
- Angles: libmotioncapture rebuilds the rotation as `Rx(a1) Ry(a2) Rz(a3)`, so the server decomposes each
  rotation that way.

Dropouts (`MocapDropouts`) as in `MocapServer`: a body missing is sent as NaN, a lost frame is not sent.

Example:
    with QtmServer(lambda: {"target": world.target.pose, "observer": world.observer.pose}) as server:
        print(server.uri)  # qualisys://127.0.0.1:<base port>
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import math
import re
import socket
import struct
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any
from xml.sax.saxutils import escape

from cfkit.geometry.transforms import quat_to_matrix
from cfkit.sim.mocap_server import DropoutSchedule, MocapDropouts, sample_poses
from cfkit.sim.tcp_server import TcpServer

log = logging.getLogger(__name__)

PACKET_ERROR, PACKET_COMMAND, PACKET_XML, PACKET_DATA, PACKET_EVENT = 0, 1, 2, 3, 6
COMPONENT_6D_EULER = 6
EVENT_CONNECTED = 1
_HEADER = struct.Struct("<II")
_MAX_PACKET = 1 << 20
_MAX_CLIENTS = 16  # a client beyond these is closed at once (each has a thread)
_SEND_TIMEOUT_S = 2.0  # a client that takes no data for this long is dropped, so no frame waits on it
# Numbers are ASCII digits, few enough for `int` (a 5000-digit one would raise) and a port within 16 bits.
_STREAM = re.compile(
    r"^StreamFrames\s+(AllFrames|Frequency:([0-9]{1,6})|FrequencyDivisor:([0-9]{1,6}))"
    r"(?:\s+UDP(?::([0-9.]{7,15}))?:([0-9]{1,5}))?((?:\s+(?!UDP)\S+)*)\s*$",
    re.IGNORECASE,
)


def packet(packet_type: int, payload: bytes) -> bytes:
    """One RT packet: size and type (little-endian) then the payload."""
    return _HEADER.pack(_HEADER.size + len(payload), packet_type) + payload


def euler_xyz_deg(quaternion: list[float] | tuple[float, ...]) -> tuple[float, float, float]:
    """Angles `(a1, a2, a3)` in degrees with `R = Rx(a1) Ry(a2) Rz(a3)`, from an `(x, y, z, w)` quaternion."""
    import numpy as np

    r = quat_to_matrix(np.asarray(quaternion, dtype=float))
    cos_a2 = math.hypot(r[0, 0], r[0, 1])
    a2 = math.atan2(r[0, 2], cos_a2)
    if cos_a2 > 1e-9:
        a1 = math.atan2(-r[1, 2], r[2, 2])
        a3 = math.atan2(-r[0, 1], r[0, 0])
    else:  # gimbal lock (a2 = +-90 degrees): only a1 + -a3 is defined; put it all in a1
        a1 = math.atan2(r[2, 1], r[1, 1])
        a3 = 0.0
    return math.degrees(a1), math.degrees(a2), math.degrees(a3)


def data_packet(timestamp_us: int, frame: int, bodies: list[list[float] | None]) -> bytes:
    """A data packet with one 6DOF Euler component; `None` bodies (untracked) are sent as NaN."""
    nan = float("nan")
    rows = []
    for pose in bodies:
        if pose is None:
            rows.append(struct.pack("<6f", nan, nan, nan, nan, nan, nan))
        else:
            rows.append(struct.pack("<6f", pose[0] * 1000, pose[1] * 1000, pose[2] * 1000, *euler_xyz_deg(pose[3:])))
    component = struct.pack("<IIIHH", 16 + 24 * len(bodies), COMPONENT_6D_EULER, len(bodies), 0, 0) + b"".join(rows)
    return packet(PACKET_DATA, struct.pack("<qII", timestamp_us, frame, 1) + component)


def parameters_xml(names: list[str], version: str) -> bytes:
    """The 6DOF settings as QTM sends them for protocol <= 1.20."""
    bodies = "".join(f"<Body><Name>{escape(n)}</Name><RGBColor>255</RGBColor>"
                     "<Point><X>0</X><Y>0</Y><Z>0</Z></Point></Body>" for n in names)
    xml = (f"<QTM_Parameters_Ver_{version}><The_6D><Bodies>{len(names)}</Bodies>{bodies}</The_6D>"
           f"</QTM_Parameters_Ver_{version}>")
    return xml.encode() + b"\0"


class _Client:
    def __init__(self, sock: socket.socket, peer: tuple[str, int]):
        self.sock = sock
        self.peer = peer
        self.lock = threading.Lock()  # one writer at a time: command replies and TCP frames
        self.version = "1.19"
        self.names: list[str] = []
        self.udp: tuple[str, int] | None = None
        self.streaming = False
        self.divisor = 1

    def send(self, data: bytes) -> None:
        with self.lock:
            self.sock.sendall(data)


class QtmServer(TcpServer):
    """A simulated QTM serving `pose_source()` at `rate_hz` over the QTM RT protocol.

    Args:
        pose_source: returns `{name: Transform | (position, quaternion_xyzw)}` for "now" (thread-safe). The body
            list a client sees is the one at its `GetParameters` request.
        host: interface to bind; 127.0.0.1 unless told otherwise.
        port: the RT *base* port (QTM's default 22222); the server listens on base + 1. 0 picks a free port.
        rate_hz: frames per second.
        dropouts: simulated tracking losses.
    """

    name = "QTM"
    scheme = "qualisys"  # what `MotionCaptureMocap` takes
    port_offset = 1  # the RT *base* port is reported; TCP is on base + 1

    def __init__(
        self,
        pose_source: Callable[[], Mapping[str, Any]],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        rate_hz: float = 100.0,
        dropouts: MocapDropouts | None = None,
    ):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        super().__init__(host, port)
        self.pose_source = pose_source
        self.rate_hz = rate_hz
        self.dropouts = dropouts or MocapDropouts()
        self.frame = 0
        self.frames_sent = 0
        self.malformed = 0  # packets and commands answered with an error (or that closed their connection)
        self.refused = 0  # connections closed at once: too many clients
        self._udp: socket.socket | None = None
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self.client_streaming = threading.Event()
        self._t0_ns = 0

    def _prepare(self, listener: socket.socket) -> None:
        listener.settimeout(0.1)
        self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._t0_ns = time.monotonic_ns()

    def _workers(self) -> list[tuple[Callable[[], None], str]]:
        return [(self._accept, "qtm-accept"), (self._stream, "qtm-stream")]

    def _interrupt(self) -> None:
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            with contextlib.suppress(OSError):
                client.sock.shutdown(socket.SHUT_RDWR)

    def _close(self) -> None:
        if self._udp is not None:
            self._udp.close()

    # -- TCP: one thread per client ------------------------------------------------------------------------

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                sock, peer = self._listener.accept()
            except TimeoutError:
                continue
            except OSError as exc:
                if self._stop.is_set():  # the listener closed under us
                    return
                # Out of descriptors, or a client that gave up already: keep accepting the others.
                log.warning("QTM server: cannot accept a client (%s)", exc.strerror or exc)
                self._stop.wait(0.1)
                continue
            # Reads wait in steps of this (a quiet client is fine); a send that takes longer drops the client.
            sock.settimeout(_SEND_TIMEOUT_S)
            client = _Client(sock, peer[:2])
            with self._lock:
                full = len(self._clients) >= _MAX_CLIENTS
                if not full:
                    self._clients.append(client)
            if full:
                self.refused += 1
                log.warning("QTM server: %d clients already; closing %s:%d", _MAX_CLIENTS, *client.peer)
                sock.close()
                continue
            self._spawn(self._serve_client, "qtm-client", client)

    def _serve_client(self, client: _Client) -> None:
        try:
            client.send(packet(PACKET_COMMAND, b"QTM RT Interface connected\0"))
            while not self._stop.is_set():
                header = _read_exactly(client.sock, _HEADER.size, self._stop)
                if header is None:
                    return
                size, packet_type = _HEADER.unpack(header)
                if not _HEADER.size <= size <= _MAX_PACKET:
                    self.malformed += 1
                    log.warning("QTM server: packet of %d bytes from %s:%d; closing", size, *client.peer)
                    return
                payload = _read_exactly(client.sock, size - _HEADER.size, self._stop)
                if payload is None:
                    return
                if packet_type == PACKET_COMMAND:
                    if not self._command(client, payload.split(b"\0", 1)[0].decode("utf-8", "replace").strip()):
                        return
                else:
                    self.malformed += 1
                    client.send(packet(PACKET_ERROR, b"Only command packets are accepted\0"))
        except OSError as exc:
            log.info("QTM server: client %s:%d gone (%s)", *client.peer, exc.strerror or exc)
        finally:
            with self._lock:
                if client in self._clients:
                    self._clients.remove(client)
                if not any(c.streaming for c in self._clients):
                    self.client_streaming.clear()
            client.sock.close()

    def _command(self, client: _Client, command: str) -> bool:
        """Answer one command; False closes the connection."""
        words = command.split()
        verb = words[0].lower() if words else ""
        if verb == "version":
            if len(words) == 2 and re.fullmatch(r"1\.\d+", words[1]):
                client.version = words[1]
                client.send(packet(PACKET_COMMAND, f"Version set to {words[1]}\0".encode()))
            else:
                client.send(packet(PACKET_COMMAND, f"Version is {client.version}\0".encode()))
        elif verb in ("getstate", "getlastevent"):
            client.send(packet(PACKET_EVENT, bytes([EVENT_CONNECTED])))
        elif verb == "qtmversion":
            client.send(packet(PACKET_COMMAND, b"QTM Version is 2.0 (cfkit simulator)\0"))
        elif verb == "byteorder":
            client.send(packet(PACKET_COMMAND, b"Byte order is little endian\0"))
        elif verb == "getparameters":
            client.names = list(sample_poses(self.pose_source))
            client.send(packet(PACKET_XML, parameters_xml(client.names, client.version)))
        elif verb == "streamframes":
            self._stream_command(client, command)
        elif verb == "getcurrentframe":
            poses = sample_poses(self.pose_source)
            client.send(data_packet(self._timestamp_us(), self.frame, [poses.get(n) for n in client.names]))
        elif verb == "disconnect":
            return False
        else:
            self.malformed += 1
            client.send(packet(PACKET_ERROR, b"Parse error\0"))
        return True

    def _stream_command(self, client: _Client, command: str) -> None:
        if command.split()[1:2] and command.split()[1].lower() == "stop":
            client.streaming = False
            return
        match = _STREAM.match(command)
        if match is None or not _valid_udp(match.group(4), match.group(5)):
            self.malformed += 1
            client.send(packet(PACKET_ERROR, b"Parse error\0"))
            return
        components = {c.lower() for c in match.group(6).split()}
        if "6deuler" not in components:
            log.warning("QTM server: %.80r asks for %.80s; only 6DEuler is served", command, sorted(components))
        frequency, divisor = match.group(2), match.group(3)
        if frequency:
            client.divisor = max(1, round(self.rate_hz / max(1, int(frequency))))
        else:
            client.divisor = max(1, int(divisor)) if divisor else 1
        if match.group(5):
            client.udp = (match.group(4) or client.peer[0], int(match.group(5)))
        else:
            client.udp = None
        if not client.names:
            client.names = list(sample_poses(self.pose_source))
        client.streaming = True
        self.client_streaming.set()

    # -- frames ---------------------------------------------------------------------------------------------

    def _timestamp_us(self) -> int:
        return (time.monotonic_ns() - self._t0_ns) // 1000

    def _stream(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        schedule = DropoutSchedule(self.dropouts, next_t)
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            now = time.monotonic()
            next_t = max(next_t + period, now)
            with self._lock:
                clients = [c for c in self._clients if c.streaming]
            try:
                poses = sample_poses(self.pose_source)
            except Exception:  # the source is the caller's code: report it, keep the server up
                log.exception("QTM server: pose_source failed")
                continue
            frame, self.frame = self.frame, self.frame + 1
            tracked = schedule.tracked(now, poses)
            if tracked is None or not clients:
                continue
            timestamp = self._timestamp_us()
            for client in clients:
                if frame % client.divisor:
                    continue
                data = data_packet(timestamp, frame, [poses[n] if n in tracked else None for n in client.names])
                try:
                    if client.udp is not None:
                        self._udp.sendto(data, client.udp)
                    else:
                        client.send(data)
                    self.frames_sent += 1
                except OSError as exc:
                    log.info("QTM server: cannot send to %s (%s)", client.udp or client.peer, exc.strerror or exc)
                    if client.udp is None:  # a frame cut off over TCP: that client's stream is lost, drop it
                        with contextlib.suppress(OSError):
                            client.sock.shutdown(socket.SHUT_RDWR)


def _valid_udp(address: str | None, port: str | None) -> bool:
    """A `UDP[:address]:port` target the server can send to: an IPv4 literal (no name to look up) and a port."""
    if port is None:
        return True
    if address is not None:
        try:
            ipaddress.IPv4Address(address)
        except ValueError:
            return False
    return 1 <= int(port) <= 65535


def _read_exactly(sock: socket.socket, size: int, stop: threading.Event) -> bytes | None:
    """`size` bytes, or None once the peer closed or the server stops (a quiet peer is waited for)."""
    data = bytearray()
    while len(data) < size:
        try:
            chunk = sock.recv(size - len(data))
        except TimeoutError:
            if stop.is_set():
                return None
            continue
        if not chunk:
            return None
        data.extend(chunk)
    return bytes(data)
