"""What a flight's `/<drone>/telemetry` topics say, summed up per drone for `cfkit info`.

Files written before cfkit recorded telemetry, and simulated sequences (`cfkit sim generate`, which has no
links), have none: the summary is then empty.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

TELEMETRY_SCHEMA = "cfkit.Telemetry"
# `supervisor.info` bit -> name (the firmware's supervisor; cflib.crazyflie.supervisor has the same bits).
SUPERVISOR_BITS = ("can arm", "armed", "auto-arm", "can fly", "flying", "tumbled", "locked", "crashed",
                   "hl active", "hl finished", "hl disabled")


def supervisor_names(bits: int) -> str:
    """`supervisor.info` as its set flags joined by `+` (`none` for 0)."""
    names = [name for i, name in enumerate(SUPERVISOR_BITS) if bits & (1 << i)]
    unknown = bits & ~((1 << len(SUPERVISOR_BITS)) - 1)
    if unknown:
        names.append(f"0x{unknown:X}")
    return "+".join(names) or "none"


@dataclass(frozen=True)
class DroneTelemetry:
    """One drone's telemetry over a recording.

    Attributes:
        drone: `target` or `observer`.
        samples: telemetry messages.
        quality_min, quality_median: link quality, % (NaN when never known).
        pings_sent, pings_lost: link pings over the flight (the last sample's counts).
        latency_median_ms, latency_p95_ms: round trips of the link pings, ms (NaN without any).
        battery_start_v, battery_end_v: the first and last battery voltage, V (NaN without a state).
        supervisor_states: the distinct `supervisor.info` values, in the order they were first seen.
        ended_disconnected: the last sample found the link down.
    """

    drone: str
    samples: int
    quality_min: float
    quality_median: float
    pings_sent: int
    pings_lost: int
    latency_median_ms: float
    latency_p95_ms: float
    battery_start_v: float
    battery_end_v: float
    supervisor_states: tuple[int, ...]
    ended_disconnected: bool


def _finite(values: Iterable[float]) -> np.ndarray:
    array = np.array(list(values), dtype=np.float64)
    return array[np.isfinite(array)]


def summarize(drone: str, messages: list) -> DroneTelemetry:
    """Sum up decoded `cfkit.Telemetry` messages of one drone, in recorded order."""
    quality = _finite(m.link_quality for m in messages)
    latency = _finite(m.latency * 1e3 for m in messages)
    states = [m for m in messages if m.has_state]
    seen: dict[int, None] = {}
    for m in states:
        seen.setdefault(int(m.supervisor), None)
    nan = math.nan
    last = messages[-1] if messages else None
    return DroneTelemetry(
        drone=drone, samples=len(messages),
        quality_min=float(quality.min()) if quality.size else nan,
        quality_median=float(np.median(quality)) if quality.size else nan,
        pings_sent=int(last.pings_sent) if last is not None else 0,
        pings_lost=int(last.pings_lost) if last is not None else 0,
        latency_median_ms=float(np.median(latency)) if latency.size else nan,
        latency_p95_ms=float(np.percentile(latency, 95)) if latency.size else nan,
        battery_start_v=float(states[0].battery) if states else nan,
        battery_end_v=float(states[-1].battery) if states else nan,
        supervisor_states=tuple(seen), ended_disconnected=last is not None and not last.connected,
    )
