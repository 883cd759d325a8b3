"""Link quality from cflib's link pings, for every link and not only the radio.

cflib pings the drone ten times a second (`cflib.crazyflie.link_statistics.Latency`: a 9-byte echo request on
port 15, channel 0, which the firmware sends back) but keeps only a rolling p95 of the answers, and only a radio
driver reports a link quality (from the radio's acknowledgement retries). Over UDP or the in-process simulator
nothing did, so a link losing one datagram in ten showed 100 %. `PingLedger` matches each answer to its ping
(by its payload, which holds the send time): a ping still unanswered `lost_after_s` after it left counts as
lost, and the quality is the share answered of the last `window` pings decided. cflib reports a sent packet
after the driver sent it, so on a fast link the answer can come first: it waits for its ping.

Its methods are called from cflib's threads (the sender, inside cflib's send lock, and the receiver): they take
only the ledger's own lock, briefly, and call nothing else.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

PING_WINDOW = 50  # pings, 5 s at cflib's rate
LOST_AFTER_S = 1.0  # far beyond any round trip a flight can live with


@dataclass(frozen=True)
class PingFigures:
    """What the pings say of a link so far.

    Attributes:
        quality: share of the last decided pings that were answered, 0-100 % (NaN before the first is decided).
        latency_ms: round trip of the latest answer, ms (NaN before the first).
        sent: pings sent.
        lost: pings never answered.
    """

    quality: float
    latency_ms: float
    sent: int
    lost: int


class PingLedger:
    """Pings in flight, their fate and the round trips of the answered ones.

    Args:
        window: pings the quality is computed over.
        lost_after_s: a ping unanswered this long is lost, s.
    """

    def __init__(self, window: int = PING_WINDOW, lost_after_s: float = LOST_AFTER_S):
        self.lost_after_s = lost_after_s
        self._lock = threading.Lock()
        self._pending: dict[bytes, float] = {}  # payload -> when it was sent (monotonic s)
        self._early: dict[bytes, float] = {}  # payload -> when its answer came, before its ping was reported sent
        self._outcomes: deque[bool] = deque(maxlen=window)
        self._sent = 0
        self._lost = 0
        self._latency_ms = float("nan")

    def sent(self, payload: bytes, now_s: float) -> None:
        """A ping left (its payload, the send time cflib packs into it, identifies the answer)."""
        with self._lock:
            self._expire(now_s)
            self._sent += 1
            if self._early.pop(payload, None) is not None:
                self._outcomes.append(True)
            else:
                self._pending[payload] = now_s

    def answered(self, payload: bytes, now_s: float, round_trip_s: float) -> None:
        """An echo came back after `round_trip_s`; one matching no ping (late, or not ours) is dropped in time."""
        with self._lock:
            self._latency_ms = round_trip_s * 1e3
            if self._pending.pop(payload, None) is not None:
                self._outcomes.append(True)
            else:
                self._early[payload] = now_s

    def figures(self, now_s: float) -> PingFigures:
        """The quality, latest round trip and counts at `now_s`."""
        with self._lock:
            self._expire(now_s)
            outcomes = self._outcomes
            quality = 100.0 * sum(outcomes) / len(outcomes) if outcomes else float("nan")
            return PingFigures(quality, self._latency_ms, self._sent, self._lost)

    def _expire(self, now_s: float) -> None:
        for payload, sent_s in list(self._pending.items()):
            if now_s - sent_s >= self.lost_after_s:
                del self._pending[payload]
                self._outcomes.append(False)
                self._lost += 1
        for payload, answered_s in list(self._early.items()):
            if now_s - answered_s >= self.lost_after_s:
                del self._early[payload]
