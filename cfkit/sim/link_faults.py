"""Fault injection for the simulated links: datagram loss and added latency.

The loss model (see `docs/crazyflie-sim.md`):

- In-process cflib driver (`simlink://`), emulating a Crazyradio. With `arq=True` (the default, the radio with
  safelink, as cflib uses it with current firmware) every transmission attempt is lost with probability
  `loss` and retried by the link layer after `retry_s`, so packets arrive in order, late, never lost; after
  `max_retries` consecutive losses the link reports "Too many packets lost", like cflib's radio driver.
  With `arq=False` (a radio without safelink) packets are lost end to end and the driver sets
  `needs_resending`, so cflib's own 0.2 s resend timer recovers the requests that expect an answer.
- UDP server: cflib's UDP driver never retransmits, and a single lost handshake or parameter packet stalls it
  forever (nothing on a real radio link behaves like that). So `loss` applies to the one-way streams only: log
  data and link pings from the drone; setpoints, external poses and pings to it.

`latency_s` is added to every packet, each way.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from cfkit.errors import ConfigError


@dataclass(frozen=True)
class LinkFaults:
    """What goes wrong on a simulated link.

    Attributes:
        loss: probability that a datagram (UDP streams) or a radio attempt (simlink) is lost, 0-1.
        latency_s: one-way latency added to every packet, s.
        arq: simlink only: link-layer retransmission (radio with safelink); False: end-to-end loss and cflib
            resends what expects a reply.
        retry_s: simlink with arq: time one lost attempt costs, s.
        max_retries: simlink with arq: consecutive lost attempts after which the link is declared lost.
        seed: seeds the loss draws.
    """

    loss: float = 0.0
    latency_s: float = 0.0
    arq: bool = True
    retry_s: float = 0.001
    max_retries: int = 100
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ConfigError(f"datagram loss must be a probability in [0, 1], got {self.loss}")
        if not 0.0 <= self.latency_s <= 10.0:
            raise ConfigError(f"latency must be within 0-10 s, got {self.latency_s}")
        if self.retry_s < 0 or self.max_retries < 1:
            raise ConfigError("retry_s must be >= 0 and max_retries >= 1")

    @property
    def active(self) -> bool:
        return self.loss > 0.0 or self.latency_s > 0.0


class DelayLine:
    """Runs callables at given monotonic times on one thread, in time order (FIFO among equal times).

    Started on first use; `close()` drops what is pending and joins the thread.
    """

    def __init__(self, name: str = "cfkit-sim-delay"):
        self._name = name
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False

    def call_at(self, due_s: float, fn: Callable[[], None]) -> None:
        """Run `fn()` at `time.monotonic() >= due_s` (dropped silently once closed)."""
        with self._cond:
            if self._closed:
                return
            heapq.heappush(self._heap, (due_s, next(self._seq), fn))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
                self._thread.start()
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._heap.clear()
            self._cond.notify()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(2.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed:
                    now = time.monotonic()
                    if self._heap and self._heap[0][0] <= now:
                        break
                    self._cond.wait(None if not self._heap else self._heap[0][0] - now)
                if self._closed:
                    return
                _, _, fn = heapq.heappop(self._heap)
            fn()


class OrderedDelay:
    """One direction of a link: packets leave in order, each no earlier than `delay_s` after it was sent.

    A packet that must wait (a lost radio attempt) holds back the ones behind it, as on a link with
    retransmission.
    """

    def __init__(self, line: DelayLine):
        self._line = line
        self._last_due = 0.0
        self._lock = threading.Lock()

    def send(self, delay_s: float, fn: Callable[[], None]) -> None:
        with self._lock:
            due = max(time.monotonic() + delay_s, self._last_due)
            self._last_due = due
            self._line.call_at(due, fn)
