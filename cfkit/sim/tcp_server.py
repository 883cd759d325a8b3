"""What every simulated TCP server shares (AI-deck, motion capture, QTM): the listener, address, URI, start/stop.

`TcpServer` binds its listener on `start()` (port 0: a free one), knows its bound address and URI afterwards
(still after `stop()`), runs its serving threads and stops them: the stop event, a hook that wakes threads
blocked on a socket, a join, then a hook that closes what the threads leave. Subclasses say what they serve.
The threads run under a `ServiceHealth`: one that raises what it did not expect stops the whole server, loudly
(`check()` raises `ServiceFailed` from then on).
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from typing import ClassVar, Self

from cfkit.sim.health import ServiceHealth


def tcp_listener(host: str, port: int, backlog: int) -> socket.socket:
    """A listening TCP socket on `(host, port)` (port 0: a free one), address reuse on; closed again if the bind
    fails (the `OSError` propagates)."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        listener.bind((host, port))
    except OSError:
        listener.close()
        raise
    listener.listen(backlog)
    return listener


class TcpServer:
    """A TCP server on `(host, port)` serving from background threads.

    Subclasses set `name` (for messages), `scheme` (of `uri`), `backlog`, and `port_offset` (the listener is on
    `port + port_offset`, the address reports `port`: QTM's base port); they implement `_workers`, and may
    override `_prepare`, `_interrupt` and `_close`.

    Args:
        host: interface to bind; 127.0.0.1 unless told otherwise.
        port: TCP port; 0 picks a free one (see `address` after `start()`).
    """

    name: ClassVar[str]
    scheme: ClassVar[str]
    backlog: ClassVar[int] = 8
    port_offset: ClassVar[int] = 0

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.host = host
        self.port = port
        self._listener: socket.socket | None = None
        self._address: tuple[str, int] | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._stopping = threading.Lock()
        self.health = ServiceHealth(f"the simulated {self.name} server", self.stop)

    @property
    def address(self) -> tuple[str, int]:
        """The bound `(host, port)` (after `start()`; still known after `stop()`)."""
        if self._address is None:
            raise RuntimeError(f"the {self.name} server is not started")
        return self._address

    @property
    def uri(self) -> str:
        """`scheme://host:port`, what the matching client adapter takes."""
        host, port = self.address
        return f"{self.scheme}://{host}:{port}"

    def start(self) -> tuple[str, int]:
        """Bind, listen and start serving in background threads; returns the bound address.

        Raises:
            OSError: the address cannot be bound.
        """
        if self._threads:
            raise RuntimeError(f"the {self.name} server is already started")
        # An ephemeral port is never 1, so port 0 stays "a free one" whatever the offset.
        listener = tcp_listener(self.host, self.port + self.port_offset if self.port else 0, self.backlog)
        self._listener = listener
        host, port = listener.getsockname()[:2]
        self._address = (host, port - self.port_offset)
        self._stop.clear()
        self._prepare(listener)
        for target, thread_name in self._workers():
            self._spawn(target, thread_name)
        return self._address

    def _spawn(self, target: Callable[..., None], name: str, *args: object) -> None:
        """Start a serving thread (its unexpected failure stops the server); `stop()` joins it."""
        self._threads.append(self.health.thread(lambda: target(*args), name))

    def check(self) -> None:
        """Raise `ServiceFailed` if a serving thread stopped the server on an unexpected error."""
        self.health.check()

    def stop(self) -> None:
        """Stop serving and close every socket (idempotent; also called when a serving thread fails)."""
        with self._stopping:  # the owner and a failure may stop it at once
            self._stop.set()
            self._interrupt()
            for thread in self._threads:  # live: a client thread started meanwhile is joined too
                thread.join(timeout=5.0)
            self._threads.clear()
            self._close()
            if self._listener is not None:
                self._listener.close()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _workers(self) -> list[tuple[Callable[[], None], str]]:
        """The serving threads to start: `(target, thread name)`."""
        raise NotImplementedError

    def _prepare(self, listener: socket.socket) -> None:
        """Before the threads start (socket options, more sockets)."""

    def _interrupt(self) -> None:
        """On stop, before the join: wake threads blocked on a client socket."""

    def _close(self) -> None:
        """On stop, after the join: close what the threads leave open."""
