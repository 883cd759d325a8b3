"""`RecordConfig`: everything `cfkit record` needs to fly and record one sequence, checked before anything opens."""

from __future__ import annotations

from dataclasses import dataclass

from cfkit.errors import ConfigError
from cfkit.flight.config import MAX_DURATION_S, FlightConfig
from cfkit.flight.led_schedule import LED_MODES


@dataclass(frozen=True, kw_only=True)
class RecordConfig(FlightConfig):
    """One recording flight: the links and limits of `FlightConfig`, and what to fly and record.

    Attributes:
        duration_s: length of the scripted part, s.
        led_mode: LED schedule (`toggle`, `on`, `off`, `independent`).
        seed: seed of the flight plan and the LED schedule (`cfkit sim generate --seed` plans the same).
        coverage_png: write `<out>.coverage.png` at the end.

    The links, safety limits and output options are `FlightConfig`'s.
    """

    duration_s: float = 60.0
    led_mode: str = "toggle"
    seed: int = 0
    coverage_png: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.duration_s <= MAX_DURATION_S:
            raise ConfigError(f"--duration must be within 0-{MAX_DURATION_S:g} s, got {self.duration_s}")
        if self.led_mode not in LED_MODES:
            raise ConfigError(f"unknown LED mode {self.led_mode!r}; choose from {', '.join(LED_MODES)}")
