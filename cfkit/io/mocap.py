"""`MotionCaptureMocap`: the motion-capture port over the `motioncapture` library (IMRCLab/libmotioncapture).

Backends: `vicon://HOST`, `optitrack://HOST`, `qualisys://HOST[:PORT]`, `vrpn://HOST[:PORT]`, and the library's
`mock` type (`mock`, or `mock:NAME(x,y,z,qw,qx,qy,qz);...` in the library's own syntax, quaternion w first).
Extra library options go in the query: `optitrack://10.0.0.2?interface_ip=10.0.0.5`.

The library runs in a child process (multiprocessing, spawn) that sends frames back over a pipe, because its
vicon and optitrack `connect()` block forever without releasing the GIL when no server answers: in-process, that
would freeze the whole interpreter. The parent waits with a deadline and kills the child when it passes, so
`open()` raises `LinkTimeout` on time and leaves no process behind. vrpn connects to anything and then returns
empty frames forever: frames without bodies count as no data, so `open()` and `read()` time out on them too.

Times: the Python binding exposes no mocap timestamp, so both `capture_time_ns` and `receive_time_ns` are the
host's `time.time_ns()` taken in the child right after `waitForNextFrame()` returned. A body the system did not
track is absent from `MocapFrame.bodies` (bodies with a non-finite position are dropped, never passed on).
"""

from __future__ import annotations

import importlib.util
import logging
import math
import multiprocessing
import re
import time
from multiprocessing.connection import Connection
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from cfkit.errors import ConfigError, LinkLost, LinkTimeout
from cfkit.io.mocap_client import MocapClient
from cfkit.io.ports import MocapFrame, RigidBodyPose

log = logging.getLogger(__name__)

# Library options a URI query may set, per backend (from libmotioncapture's motioncapture.cpp; "enable_pointclout"
# is the library's own spelling).
OPTIONS = {
    "vicon": {"enable_objects", "enable_pointclout"},
    "optitrack": {"interface_ip", "port_command"},
    "qualisys": {"enable_objects", "enable_pointcloud"},
    "vrpn": set(),
    "mock": {"frequency"},
}
KINDS = tuple(OPTIONS)
MOCAP_URI_FORMS = "vicon://HOST, optitrack://HOST, qualisys://HOST[:PORT], vrpn://HOST[:PORT], mock[:BODIES]"
# `mock` with no bodies: both drones, still, 1 m up, facing each other 1.2 m apart (library order qw,qx,qy,qz).
DEFAULT_MOCK_BODIES = "target(0.6,0,1,0,0,0,1);observer(-0.6,0,1,1,0,0,0)"
_MOCK_BODY = re.compile(r"^[^;()]+\((\s*[-+0-9.eE]+\s*,){6}\s*[-+0-9.eE]+\s*\)$")


def parse_mocap_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Turn a mocap spec into the library's `(type, config)`.

    Raises:
        ConfigError: malformed, unknown backend or unknown option.
    """
    if spec == "mock" or (spec.startswith("mock:") and not spec.startswith("mock://")):
        rest = spec[len("mock:") :] if spec != "mock" else ""
        bodies, _, query = rest.partition("?")
        bodies = bodies or DEFAULT_MOCK_BODIES
        for body in bodies.split(";"):
            if not _MOCK_BODY.match(body.strip()):
                raise ConfigError(f"mock body {body!r} in {spec!r} is not NAME(x,y,z,qw,qx,qy,qz)")
        config = {"rigid_bodies": bodies, "frequency": "100"}
        config.update(_options("mock", spec, query))
        return "mock", config
    parts = urlsplit(spec)
    kind = parts.scheme
    if kind not in OPTIONS or kind == "mock":
        raise ConfigError(f"mocap {spec!r}: unknown backend; expected {MOCAP_URI_FORMS} or sim://HOST:PORT")
    try:
        port = parts.port
    except ValueError:
        port = -1
    if not parts.hostname or port == -1 or parts.path not in ("", "/"):
        raise ConfigError(f"mocap {spec!r} is malformed; expected {MOCAP_URI_FORMS}")
    if port and kind not in ("qualisys", "vrpn"):
        raise ConfigError(f"mocap {spec!r}: {kind} takes no port in the URI (use the query options)")
    config = {"hostname": parts.hostname}
    if kind == "qualisys" and port:
        config["port"] = str(port)
    if kind == "vrpn" and port:
        config["hostname"] = f"{parts.hostname}:{port}"
    config.update(_options(kind, spec, parts.query))
    return kind, config


def _options(kind: str, spec: str, query: str) -> dict[str, str]:
    options = dict(parse_qsl(query, keep_blank_values=True))
    unknown = set(options) - OPTIONS[kind]
    if unknown:
        known = ", ".join(sorted(OPTIONS[kind])) or "none"
        raise ConfigError(f"mocap {spec!r}: unknown option {sorted(unknown)[0]!r} for {kind} (known: {known})")
    return options


class MotionCaptureMocap(MocapClient):
    """Rigid-body poses from a motion-capture system through the `motioncapture` library.

    Args:
        spec: `vicon://HOST`, `optitrack://HOST`, `qualisys://HOST[:PORT]`, `vrpn://HOST[:PORT]` or
            `mock[:BODIES]` (see the module docstring); options in the query.

    Raises:
        ConfigError: a malformed spec.
    """

    def __init__(self, spec: str):
        super().__init__(spec)
        self.kind, self.config = parse_mocap_spec(spec)
        self._process: multiprocessing.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._pending: MocapFrame | None = None
        self._lost: str | None = None

    @property
    def what(self) -> str:
        return f"motion capture ({self.kind})"

    @property
    def is_open(self) -> bool:
        return self._conn is not None

    @property
    def pid(self) -> int | None:
        """The child process's id while it runs."""
        return self._process.pid if self._process is not None else None

    def open(self, timeout_s: float = 5.0) -> None:
        """Start the child, connect, and wait for the first frame with at least one rigid body.

        Raises:
            LinkTimeout: no server answered, or no body was seen, within `timeout_s` (the child is killed).
            ConfigError: the motioncapture library is not installed.
        """
        if self._process is not None:
            raise RuntimeError(f"{self.uri} is already open")
        if importlib.util.find_spec("motioncapture") is None:
            raise ConfigError("the motioncapture library is not installed (pip install 'motioncapture>=1.1,<2')")
        from cfkit.io import _mocap_child

        deadline = time.monotonic() + timeout_s
        ctx = multiprocessing.get_context("spawn")
        receiver, sender = ctx.Pipe(duplex=False)
        process = ctx.Process(target=_mocap_child.run, args=(self.kind, self.config, sender),
                              name=f"cfkit-mocap-{self.kind}", daemon=True)
        process.start()
        sender.close()  # only the child writes; EOF on our end then means the child is gone
        self._process, self._conn = process, receiver
        connected = False
        try:
            while True:
                message = self._receive(deadline)
                if message is None:
                    hint = ("connected, but the frames contain no rigid bodies" if connected
                            else "no server answered")
                    raise LinkTimeout(self.what, self.uri, timeout_s, hint)
                if message[0] == "ready":
                    connected = True
                elif message[0] == "error":
                    raise LinkTimeout(self.what, self.uri, timeout_s, message[1])
                elif message[0] == "frame":
                    frame = self._frame(message)
                    if self._counted(frame):
                        self._pending = frame
                        return
        except BaseException:
            self.close()
            raise

    def read(self, timeout_s: float = 1.0) -> MocapFrame:
        """The next frame with at least one body (the one `open` waited for comes first).

        Raises:
            LinkTimeout: none within `timeout_s` (frames without bodies do not count).
            LinkLost: the child process stopped (the library raised; the reason is in the message).
        """
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return frame
        return super().read(timeout_s)

    def close(self) -> None:
        """Stop and reap the child process (idempotent)."""
        conn, process = self._conn, self._process
        self._conn = self._process = None
        self._pending = None
        if conn is not None:
            conn.close()  # a streaming child sees a broken pipe and exits by itself
        if process is not None:
            process.join(0.1)
            if process.is_alive():
                process.terminate()
                process.join(1.0)
            if process.is_alive():
                process.kill()
                process.join(1.0)
            process.close()

    def _receive(self, deadline: float) -> tuple | None:
        """The child's next message, None at the deadline.

        Raises:
            LinkLost: the child died.
        """
        conn = self._conn
        remaining = deadline - time.monotonic()
        if not conn.poll(max(0.0, remaining)):
            return None
        try:
            return conn.recv()
        except (EOFError, OSError):
            reason = self._lost or f"the motioncapture process exited (code {self._process.exitcode})"
            raise LinkLost(self.what, self.uri, reason) from None

    def _next_frame(self, deadline: float) -> MocapFrame | None:
        """The child's next frame; its error ends the link (`LinkLost`)."""
        while True:
            message = self._receive(deadline)
            if message is None:
                return None
            if message[0] == "frame":
                return self._frame(message)
            if message[0] == "error":
                self._lost = message[1]
                raise LinkLost(self.what, self.uri, message[1])

    @staticmethod
    def _frame(message: tuple) -> MocapFrame:
        _, time_ns, raw = message
        bodies = {}
        for name, x, y, z, qx, qy, qz, qw in raw:
            if not all(math.isfinite(v) for v in (x, y, z, qx, qy, qz, qw)):
                continue  # an untracked body, as some backends report it: a gap, not a pose
            bodies[name] = RigidBodyPose(name, np.array([x, y, z]), np.array([qx, qy, qz, qw]))
        return MocapFrame(bodies, time_ns, time_ns)
