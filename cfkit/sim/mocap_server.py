"""Simulated motion capture: streams the drones' poses on `sim://127.0.0.1:<port>` (see `cfkit.io.mocap_stream`).

`pose_source()` returns the poses of "now" (`{"target": T_world_target, "observer": T_world_observer}` as
`Transform`s or `(position, quaternion_xyzw)` pairs); the server samples it at `rate_hz` and sends one line per
frame to every connected client. Dropouts (`MocapDropouts`) remove a body for a stretch of time, or every body
(no frame at all), or single frames at random: what is not tracked is not sent, never interpolated.

Example:
    with MocapServer(lambda: {"target": world.target.pose, "observer": world.observer.pose}) as server:
        print(server.uri)  # sim://127.0.0.1:<port>
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from cfkit.geometry.transforms import Transform
from cfkit.io.mocap_stream import encode_frame, encode_hello
from cfkit.sim.tcp_server import TcpServer

log = logging.getLogger(__name__)

_MAX_PENDING = 1 << 20  # bytes queued for a client that does not read before it is dropped
_MAX_CLIENTS = 64  # a client beyond these is closed at once (select() also has a limit on descriptors)


@dataclass(frozen=True)
class MocapDropouts:
    """Where the simulated system loses track.

    Attributes:
        every_s: a dropout starts every so many seconds of serving (None: never).
        duration_s: how long each dropout lasts, s.
        whole_frames: a dropout loses every body, so no frame is sent at all; otherwise one body (picked at random,
            seeded) is missing from the frames.
        frame_loss: probability that any single frame is lost, independently.
        seed: seeds the body choice and the frame losses.
    """

    every_s: float | None = None
    duration_s: float = 0.3
    whole_frames: bool = False
    frame_loss: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.every_s is not None and not self.every_s > 0:
            raise ValueError(f"dropout every_s must be positive, got {self.every_s}")
        if not self.duration_s >= 0 or not 0 <= self.frame_loss < 1:
            raise ValueError("dropout duration must be >= 0 and frame_loss in [0, 1)")


def _pose(value: Any) -> list[float]:
    if isinstance(value, Transform):
        return [*value.translation, *value.quaternion]
    position, quaternion = value
    return [*np.asarray(position, dtype=float).reshape(3), *np.asarray(quaternion, dtype=float).reshape(4)]


def sample_poses(pose_source: Callable[[], Mapping[str, Any]]) -> dict[str, list[float]]:
    """`pose_source()` as `{name: [x, y, z, qx, qy, qz, qw]}`."""
    return {str(name): _pose(value) for name, value in pose_source().items()}


class DropoutSchedule:
    """Decides, frame by frame, what the simulated system tracks (shared by the simulated mocap servers).

    Args:
        dropouts: the losses to simulate.
        start: monotonic time the schedule starts, s.
    """

    def __init__(self, dropouts: MocapDropouts, start: float):
        self.dropouts = dropouts
        self._rng = np.random.default_rng(dropouts.seed)
        self._next = start + dropouts.every_s if dropouts.every_s else None
        self._until = -1.0
        self._missing: str | None = None

    def tracked(self, now: float, names: Mapping[str, Any]) -> list[str] | None:
        """The names tracked at monotonic time `now` among `names` (in their order), or None: frame lost."""
        drop = self.dropouts
        if self._next is not None and now >= self._next:
            self._until, self._next = now + drop.duration_s, self._next + drop.every_s
            self._missing = None  # picked among the bodies of the first frame of the dropout
        in_dropout = now < self._until
        if (in_dropout and drop.whole_frames) or (drop.frame_loss and self._rng.random() < drop.frame_loss):
            return None
        if in_dropout and names:
            if self._missing is None:
                self._missing = sorted(names)[int(self._rng.integers(len(names)))]
            return [name for name in names if name != self._missing]
        return list(names)


class MocapServer(TcpServer):
    """Serves `pose_source()` at `rate_hz` to any number of TCP clients.

    Args:
        pose_source: returns `{name: Transform | (position, quaternion_xyzw)}` for "now" (called from the server
            thread; make it thread-safe).
        host: interface to bind; 127.0.0.1 unless told otherwise.
        port: TCP port; 0 picks a free one (see `address` after `start()`).
        rate_hz: frames per second (100-200 Hz is what real systems stream).
        dropouts: simulated tracking losses.
        info: sent to every client in the hello line (JSON values: the room's name and flight volume).
    """

    name = "mocap"
    scheme = "sim"  # what `SimMocap` takes
    backlog = _MAX_CLIENTS  # a burst of connects waits in the kernel, not for SYN retries (1 s and more)

    def __init__(
        self,
        pose_source: Callable[[], Mapping[str, Any]],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        rate_hz: float = 100.0,
        dropouts: MocapDropouts | None = None,
        info: Mapping[str, Any] | None = None,
    ):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        super().__init__(host, port)
        self.pose_source = pose_source
        self.rate_hz = rate_hz
        self.dropouts = dropouts or MocapDropouts()
        self.info = dict(info or {})
        self.seq = 0
        # (seq, time_ns, names sent) of recent frames; None for names when the whole frame was lost.
        self.history: deque[tuple[int, int, frozenset[str] | None]] = deque(maxlen=10_000)
        self._clients: dict[socket.socket, bytearray] = {}
        self.refused = 0  # connections closed at once: too many clients
        self.client_connected = threading.Event()

    def _prepare(self, listener: socket.socket) -> None:
        listener.setblocking(False)

    def _workers(self) -> list[tuple[Callable[[], None], str]]:
        return [(self._serve, "mocap-server")]

    def _close(self) -> None:
        for client in list(self._clients):
            client.close()
        self._clients.clear()

    def _serve(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        schedule = DropoutSchedule(self.dropouts, next_t)
        while not self._stop.is_set():
            self._poll_sockets(max(0.0, next_t - time.monotonic()))
            now = time.monotonic()
            if now < next_t:
                continue
            next_t = max(next_t + period, now)
            time_ns = time.time_ns()
            try:
                poses = sample_poses(self.pose_source)
            except Exception:  # the source is the caller's code: report it, keep the server up
                log.exception("mocap server: pose_source failed")
                continue
            seq, self.seq = self.seq, self.seq + 1
            tracked = schedule.tracked(now, poses)
            self.history.append((seq, time_ns, None if tracked is None else frozenset(tracked)))
            if tracked is not None:
                self._broadcast(encode_frame(seq, time_ns, {name: poses[name] for name in tracked}))

    def _poll_sockets(self, timeout: float) -> None:
        """Accept clients, notice closed ones, flush pending bytes; waits at most `timeout` s."""
        readable, writable, _ = select.select(
            [self._listener, *self._clients], [c for c, p in self._clients.items() if p], [], timeout
        )
        for sock in readable:
            if sock is self._listener:
                self._accept()
            else:
                try:
                    data = sock.recv(4096)  # what clients send means nothing here: read and dropped
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                if not data:
                    self._drop(sock)
        for sock in writable:
            if sock in self._clients:
                self._flush(sock)

    def _accept(self) -> None:
        """Every client waiting in the backlog (a full backlog makes connects wait for SYN retries, seconds)."""
        while True:
            try:
                client, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # out of descriptors, or the client gave up already: serve the others
                log.warning("mocap server: cannot accept a client (%s)", exc.strerror or exc)
                return
            if len(self._clients) >= _MAX_CLIENTS:
                self.refused += 1
                log.warning("mocap server: %d clients already; closing a new one", _MAX_CLIENTS)
                client.close()
                continue
            client.setblocking(False)
            self._clients[client] = bytearray(encode_hello(self.rate_hz, self.info))
            self.client_connected.set()

    def _broadcast(self, line: bytes) -> None:
        for sock in list(self._clients):
            self._clients[sock].extend(line)
            self._flush(sock)

    def _flush(self, sock: socket.socket) -> None:
        pending = self._clients[sock]
        try:
            sent = sock.send(pending)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(sock)
            return
        del pending[:sent]
        if len(pending) > _MAX_PENDING:
            log.warning("mocap server: dropping a client that does not read")
            self._drop(sock)

    def _drop(self, sock: socket.socket) -> None:
        self._clients.pop(sock, None)
        sock.close()
        if not self._clients:
            self.client_connected.clear()
