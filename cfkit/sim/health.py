"""Simulated servers whose threads never die quietly.

A hostile or malformed input is each server's to drop and count; anything a serving thread did not expect (an
exception that escapes it) is a bug. `ServiceHealth` runs a server's threads so that the first such exception is
logged with its traceback, kept as the server's `failure`, and stops the whole server (its `on_failure`), rather
than leaving it half alive with one thread gone. `check()` raises `ServiceFailed` once it has failed, which
`cfkit sim serve` polls so that the process ends at once with exit code 1.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from cfkit.errors import ServiceFailed

log = logging.getLogger(__name__)


class ServiceHealth:
    """The threads of one server and its first unexpected failure.

    Args:
        what: the server, for messages (`the simulated target Crazyflie's UDP server`).
        on_failure: stops the server; called once, from a thread of its own (so it may join the failed one).
    """

    def __init__(self, what: str, on_failure: Callable[[], None] | None = None):
        self.what = what
        self.on_failure = on_failure
        self.failure: BaseException | None = None
        self._lock = threading.Lock()

    @property
    def failed(self) -> bool:
        """An unexpected exception stopped the server."""
        return self.failure is not None

    def thread(self, target: Callable[[], None], name: str) -> threading.Thread:
        """A started daemon thread running `target` under `run`."""
        thread = threading.Thread(target=self.run, args=(target,), name=name, daemon=True)
        thread.start()
        return thread

    def run(self, fn: Callable[..., object], *args: object) -> None:
        """`fn(*args)`; an exception escaping it fails the server."""
        try:
            fn(*args)
        except Exception as exc:
            self.fail(exc)

    def fail(self, exc: BaseException) -> None:
        """Record `exc` as the failure (the first one wins), log it loudly and stop the server."""
        with self._lock:
            if self.failure is not None:
                log.debug("%s: another error after its failure", self.what, exc_info=exc)
                return
            self.failure = exc
        log.critical("%s failed in thread %s and stops: %s: %s", self.what, threading.current_thread().name,
                     type(exc).__name__, exc, exc_info=exc)
        if self.on_failure is not None:
            threading.Thread(target=self.on_failure, name="cfkit-sim-stop", daemon=True).start()

    def check(self) -> None:
        """Raise `ServiceFailed` if the server failed."""
        exc = self.failure
        if exc is not None:
            raise ServiceFailed(self.what, f"{type(exc).__name__}: {exc}")
