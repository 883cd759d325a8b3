"""A pseudo-terminal that stands for a UART: the simulator holds the master end, a client opens `path`.

The pair is opened in raw mode (no echo, no line editing, no CR/LF translation), so bytes pass as a UART carries
them; a client such as pyserial sets its own raw mode on top. The simulator keeps the client end open too, so the
port outlives a client that closes and reopens it, as a wired UART does. Writes never block: bytes that do not fit
while nobody reads are dropped and counted (a UART with no listener loses them as well).
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty


class PtyPort:
    """One pseudo-terminal pair; `close()` is idempotent."""

    def __init__(self) -> None:
        master, client = os.openpty()
        tty.setraw(client)  # raw before any client opens it: a cooked tty would echo the simulator's bytes back
        os.set_blocking(master, False)
        self._master: int | None = master
        self._client: int | None = client
        self.path = os.ttyname(client)
        self.written_bytes = 0
        self.dropped_bytes = 0
        self._write_lock = threading.Lock()  # replies and unsolicited packets come from different threads

    @property
    def uri(self) -> str:
        """`serial://<path>`, as cfkit and cflib's serial driver take it."""
        return f"serial://{self.path}"

    def write(self, data: bytes) -> None:
        """Send bytes to the client; what does not fit into the pty's buffer is dropped and counted."""
        with self._write_lock:
            if self._master is None:
                return
            sent = 0
            with contextlib.suppress(OSError):  # BlockingIOError among them: the buffer is full
                sent = os.write(self._master, data)
            self.written_bytes += sent
            self.dropped_bytes += len(data) - sent

    def read(self, timeout_s: float) -> bytes:
        """The bytes the client wrote, waiting up to `timeout_s` for some; b"" if none came (or closed)."""
        master = self._master
        if master is None:
            return b""
        try:
            ready, _, _ = select.select([master], [], [], timeout_s)
            return os.read(master, 4096) if ready else b""
        except (BlockingIOError, OSError, ValueError):  # closed under us, or nothing after all
            return b""

    def close(self) -> None:
        """Close both ends: a client sees its port go away."""
        with self._write_lock:
            for fd in (self._master, self._client):
                if fd is not None:
                    os.close(fd)
            self._master = self._client = None
