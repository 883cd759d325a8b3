"""A flight's time, as one port: monotonic seconds for its deadlines, wall-clock nanoseconds for its records,
and waits that a stop request cuts short. `SYSTEM_CLOCK` is the real one; tests pass a fake that moves only
when waited on, so the flight's logic runs without wall time."""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """The time a flight reads and waits on."""

    def monotonic(self) -> float:
        """Seconds, for deadlines and rates (any origin, never going back)."""
        ...

    def time_ns(self) -> int:
        """Wall-clock nanoseconds, for the recorded times."""
        ...

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        """Wait up to `timeout_s` (>= 0) for `event`; returns whether it is set."""
        ...


class SystemClock:
    """The host's clocks (`time.monotonic`, `time.time_ns`) and `Event.wait`."""

    def monotonic(self) -> float:
        return time.monotonic()

    def time_ns(self) -> int:
        return time.time_ns()

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        return event.wait(timeout_s)


SYSTEM_CLOCK = SystemClock()
