"""LED schedules: when the target's LEDs switch, as `led.bitmask` values exactly as the firmware reads them.

Modes (`LED_MODES`):
- `toggle`: all four LEDs on or off together, switching after random intervals;
- `on`, `off`: constant;
- `independent`: each LED position switches on its own random schedule.
Every value has the override bit (bit 7) set, so the firmware's LED sequencer stays out of the way.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from cfkit.errors import ConfigError
from cfkit.leds import ALL_OFF, ALL_ON, LED_COUNT, bitmask_for

LED_MODES = ("toggle", "on", "off", "independent")


@dataclass(frozen=True)
class LedSchedule:
    """Switch events `(time_s, bitmask)` in time order; the first is at t = 0."""

    mode: str
    events: tuple[tuple[float, int], ...]

    def bitmask_at(self, t: float) -> int:
        """The bitmask in force at time `t` (s from the start)."""
        times = [e[0] for e in self.events]
        index = bisect.bisect_right(times, t) - 1
        return self.events[max(0, index)][1]

    def switches_between(self, t0: float, t1: float) -> list[tuple[float, int]]:
        """Events with `t0 < time <= t1`."""
        return [e for e in self.events if t0 < e[0] <= t1]


def make_schedule(
    mode: str, duration_s: float, rng: np.random.Generator, interval_s: tuple[float, float] = (1.0, 4.0)
) -> LedSchedule:
    """A schedule over `[0, duration_s]`; switch intervals are uniform in `interval_s`.

    Raises:
        ConfigError: unknown mode.
    """
    if mode not in LED_MODES:
        raise ConfigError(f"unknown LED mode {mode!r}; choose from {', '.join(LED_MODES)}")
    if mode == "on":
        return LedSchedule(mode, ((0.0, ALL_ON),))
    if mode == "off":
        return LedSchedule(mode, ((0.0, ALL_OFF),))
    if mode == "toggle":
        events = []
        t, on = 0.0, bool(rng.random() < 0.5)
        while t <= duration_s:
            events.append((t, ALL_ON if on else ALL_OFF))
            t += rng.uniform(*interval_s)
            on = not on
        return LedSchedule(mode, tuple(events))
    # independent: merge one switching sequence per LED position
    switches = []
    states = [bool(rng.random() < 0.5) for _ in range(LED_COUNT)]
    for led in range(LED_COUNT):
        t = rng.uniform(*interval_s)
        while t <= duration_s:
            switches.append((t, led))
            t += rng.uniform(*interval_s)
    events = [(0.0, bitmask_for(states))]
    for t, led in sorted(switches):
        states[led] = not states[led]
        events.append((t, bitmask_for(states)))
    return LedSchedule(mode, tuple(events))
