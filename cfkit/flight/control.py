"""Stopping a flight from outside: Ctrl-C, SIGTERM, or a caller's own thread."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator

from cfkit.flight.clock import SYSTEM_CLOCK, Clock

log = logging.getLogger(__name__)


class FlightControl:
    """Stops a flight: what Ctrl-C and SIGTERM do, and what tests and front ends call.

    The first `interrupt()` asks for a landing, the second for an emergency stop (motors off at once), a third
    raises `KeyboardInterrupt` (the file is still finished by the writer's context manager).

    Args:
        clock: the flight's time (its waits are this object's).
    """

    def __init__(self, clock: Clock = SYSTEM_CLOCK) -> None:
        self.clock = clock
        self._stop = threading.Event()
        self._emergency = threading.Event()
        self.presses = 0
        self.why = ""

    def stop(self, why: str = "stopped") -> None:
        """Land both drones and finish."""
        if not self._stop.is_set():
            self.why = why
        self._stop.set()

    def emergency_stop(self) -> None:
        """Stop the motors of both drones at once (they fall), then finish."""
        self.stop("emergency stop")
        self._emergency.set()

    def interrupt(self, what: str = "Ctrl-C") -> None:
        """One Ctrl-C (or SIGTERM): land; twice: stop the motors; three times: `KeyboardInterrupt`."""
        self.presses += 1
        if self.presses == 1:
            log.warning("%s: landing both drones (%s again stops the motors at once)", what, what)
            self.stop(what)
        elif self.presses == 2:
            log.warning("%s again: stopping the motors", what)
            self.emergency_stop()
        else:
            raise KeyboardInterrupt

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    @property
    def emergency(self) -> bool:
        return self._emergency.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to `timeout_s`, waking at a stop request; returns whether one came."""
        return self.clock.wait(self._stop, max(0.0, timeout_s))

    def wait_emergency(self, timeout_s: float) -> bool:
        """Sleep up to `timeout_s`, waking at an emergency stop; returns whether one came."""
        return self.clock.wait(self._emergency, max(0.0, timeout_s))


@contextlib.contextmanager
def handle_interrupts(control: FlightControl) -> Iterator[None]:
    """Route SIGINT and SIGTERM to `control` while the block runs (main thread only; elsewhere it does nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.getsignal(sig) for sig in signals}

    def handler(signum: int, frame: object) -> None:
        control.interrupt("Ctrl-C" if signum == signal.SIGINT else "SIGTERM")

    for sig in signals:
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
