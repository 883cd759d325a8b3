"""The simulated motion capture's local stream (`sim://HOST:PORT`) and `SimMocap`, its client.

Wire format: TCP, UTF-8 JSON, one object per line (`\\n`-terminated). The server sends a hello line when a client
connects, then one line per frame:

    {"cfkit_mocap": 1, "rate_hz": 100.0, "info": {"environment": "mocap-lab", ...}}
    {"seq": 17, "time_ns": 1712345678901234567, "bodies": {"target": [x, y, z, qx, qy, qz, qw], ...}}

Positions in metres (world frame), quaternions `(x, y, z, w)`; `time_ns` is the simulator's sampling time on the
host clock. A body the simulated system did not track is absent from `bodies`; a frame it lost is never sent
(`seq` jumps). Any number of clients may connect; each gets every frame from its connection on.
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Mapping, Sequence
from urllib.parse import urlsplit

import numpy as np

from cfkit.errors import ConfigError, LinkLost, LinkTimeout
from cfkit.files import parse_json
from cfkit.io.mocap_client import MocapClient
from cfkit.io.ports import MocapFrame, RigidBodyPose

PROTOCOL_VERSION = 1
SIM_URI_FORM = "sim://HOST:PORT"
MAX_LINE = 1 << 16  # a frame of a few bodies is ~100 bytes a body; a longer line is not this protocol
_WHAT = "simulated motion capture"


class MocapStreamError(ValueError):
    """A line that is not this protocol."""


# What parsing a line that is not this protocol raises: a wrong type or key; `inf` or a 400-digit number as an
# integer or float (OverflowError); brackets nested deeper than Python recurses (`parse_json`'s ValueError).
_NOT_THIS_PROTOCOL = (ValueError, TypeError, KeyError, AttributeError, OverflowError)
_INT64 = 1 << 63  # `seq` and `time_ns` are recorded as 64-bit integers


def _int64(value: object, key: str) -> int:
    """A frame's integer field, which must fit a signed 64-bit integer."""
    if isinstance(value, bool) or not isinstance(value, int) or not -_INT64 <= value < _INT64:
        raise ValueError(f"{key} is not a 64-bit integer")
    return value


def encode_hello(rate_hz: float, info: Mapping[str, object] | None = None) -> bytes:
    """The line a server sends first; `info` (JSON values) describes the simulated room, for `SimMocap.info`."""
    hello: dict[str, object] = {"cfkit_mocap": PROTOCOL_VERSION, "rate_hz": float(rate_hz)}
    if info:
        hello["info"] = dict(info)
    return json.dumps(hello).encode() + b"\n"


def encode_frame(seq: int, time_ns: int, bodies: Mapping[str, Sequence[float]]) -> bytes:
    """One frame line; `bodies` maps names to `[x, y, z, qx, qy, qz, qw]` (non-finite bodies are left out)."""
    clean = {name: [float(v) for v in pose] for name, pose in bodies.items()
             if len(pose) == 7 and all(math.isfinite(v) for v in pose)}
    return json.dumps({"seq": int(seq), "time_ns": int(time_ns), "bodies": clean},
                      separators=(",", ":"), allow_nan=False).encode() + b"\n"


def decode_hello(line: bytes) -> tuple[float, dict[str, object]]:
    """Parse a server's hello line into its rate (Hz) and `info`.

    Raises:
        MocapStreamError: not a hello of this protocol version.
    """
    try:
        hello = parse_json(line)
        if hello.get("cfkit_mocap") != PROTOCOL_VERSION:
            raise ValueError(f"protocol {hello.get('cfkit_mocap')!r:.40}")
        rate_hz = float(hello["rate_hz"])
        info = hello.get("info", {})
    except _NOT_THIS_PROTOCOL as exc:
        raise MocapStreamError(f"not a cfkit mocap stream version {PROTOCOL_VERSION} ({str(exc)[:120]})") from None
    return rate_hz, dict(info) if isinstance(info, dict) else {}


def decode_frame(line: bytes, receive_time_ns: int) -> tuple[int, MocapFrame]:
    """Parse a frame line into its sequence number and a `MocapFrame`.

    Raises:
        MocapStreamError: not a frame line of this protocol.
    """
    try:
        obj = parse_json(line)
        seq, time_ns, raw = _int64(obj["seq"], "seq"), _int64(obj["time_ns"], "time_ns"), obj["bodies"]
        bodies = {}
        for name, pose in raw.items():
            values = [float(v) for v in pose]
            if len(values) != 7 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"body {name!r:.40} is not 7 finite numbers")
            bodies[str(name)] = RigidBodyPose(str(name), np.array(values[:3]), np.array(values[3:]))
    except _NOT_THIS_PROTOCOL as exc:
        raise MocapStreamError(f"not a cfkit mocap frame line: {str(exc)[:120]}") from None
    return seq, MocapFrame(bodies, time_ns, receive_time_ns)


def parse_sim_uri(uri: str) -> tuple[str, int]:
    """`sim://HOST:PORT` -> host, port.

    Raises:
        ConfigError: malformed.
    """
    parts = urlsplit(uri)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "sim" or not parts.hostname or not port or parts.path not in ("", "/") or parts.query:
        raise ConfigError(f"mocap URI {uri!r} is malformed; expected {SIM_URI_FORM}")
    return parts.hostname, port


class SimMocap(MocapClient):
    """Client of the simulated motion capture's stream (`cfkit sim serve`).

    Args:
        uri: `sim://HOST:PORT`.

    Raises:
        ConfigError: a malformed URI.
    """

    what = _WHAT

    def __init__(self, uri: str):
        super().__init__(uri)
        self.host, self.port = parse_sim_uri(uri)
        self.rate_hz: float | None = None
        # What the server says about the simulated world (`environment`, `flight_min`, `flight_max`), from its hello.
        self.info: dict[str, object] = {}
        self.missing_frames = 0  # seq gaps: frames the simulated system lost
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._last_seq: int | None = None

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def open(self, timeout_s: float = 5.0) -> None:
        """Connect and read the server's hello.

        Raises:
            LinkTimeout: no server accepted or said hello within `timeout_s` (refusals are retried until then).
            LinkLost: the server is not a cfkit mocap stream.
        """
        if self._sock is not None:
            raise RuntimeError(f"{self.uri} is already open")
        deadline = time.monotonic() + timeout_s
        why = "nothing accepted the connection"
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkTimeout(_WHAT, self.uri, timeout_s, why)
            try:
                self._sock = socket.create_connection((self.host, self.port), timeout=remaining)
                break
            except socket.gaierror as exc:
                raise ConfigError(f"mocap URI {self.uri!r}: cannot resolve {self.host!r} ({exc.strerror})") from None
            except OSError as exc:
                why = exc.strerror or str(exc)
                time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))
        try:
            line = self._line(deadline)
            if line is None:
                raise LinkTimeout(_WHAT, self.uri, timeout_s, "connected, but no hello from the server")
            try:
                self.rate_hz, self.info = decode_hello(line)
            except MocapStreamError as exc:
                raise LinkLost(_WHAT, self.uri, str(exc)) from None
        except BaseException:
            self.close()
            raise

    def _next_frame(self, deadline: float) -> MocapFrame | None:
        """The next frame line decoded (seq gaps counted); raises `LinkLost` on a line of another protocol."""
        line = self._line(deadline)
        if line is None:
            return None
        try:
            seq, frame = decode_frame(line, time.time_ns())
        except MocapStreamError as exc:
            raise LinkLost(_WHAT, self.uri, str(exc)) from None
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.missing_frames += seq - self._last_seq - 1
        self._last_seq = seq
        return frame

    def _timeout_hint(self, empty_frames_arrived: bool) -> str:
        return "no frame with a rigid body"

    def close(self) -> None:
        """Close the connection (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._buf.clear()

    def _line(self, deadline: float) -> bytes | None:
        """The next line, None at the deadline.

        Raises:
            LinkLost: the server closed the connection, or a line is too long.
        """
        while True:
            end = self._buf.find(b"\n")
            if end >= 0:
                line = bytes(self._buf[:end])
                del self._buf[: end + 1]
                return line
            if len(self._buf) > MAX_LINE:
                raise LinkLost(_WHAT, self.uri, f"a line longer than {MAX_LINE} bytes: not a cfkit mocap stream")
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._sock.settimeout(remaining)
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                return None
            except OSError as exc:
                raise LinkLost(_WHAT, self.uri, exc.strerror or str(exc)) from None
            if not data:
                raise LinkLost(_WHAT, self.uri, "the server closed the connection")
            self._buf.extend(data)
