"""The camera's three exposure settings, by name and index, as recordings, datasets and the simulator name them.

The paper sets one of three exposure settings per sequence. The index is what the AI-deck's exposure
parameter holds; the name is what recordings and datasets store.
"""

from __future__ import annotations

from dataclasses import dataclass

from cfkit.errors import ConfigError


@dataclass(frozen=True)
class Exposure:
    """One exposure setting.

    Attributes:
        name: label used in recordings and datasets.
        exposure_ms: integration time, ms (sets brightness and motion-blur length).
        gain: analog gain (brightness and noise).
    """

    name: str
    exposure_ms: float
    gain: float


EXPOSURES = (
    Exposure("dark", 7.0, 1.0),
    Exposure("normal", 14.0, 1.0),
    Exposure("bright", 20.0, 1.2),
)
EXPOSURE_NAMES = tuple(e.name for e in EXPOSURES)


def exposure_index(name_or_index: str | int) -> int:
    """Index into `EXPOSURES` of an exposure given by name or index.

    Raises:
        ConfigError: unknown exposure.
    """
    text = str(name_or_index).strip()
    if text.isdigit() and int(text) < len(EXPOSURES):
        return int(text)
    if text in EXPOSURE_NAMES:
        return EXPOSURE_NAMES.index(text)
    raise ConfigError(f"unknown exposure {name_or_index!r}; choose from {', '.join(EXPOSURE_NAMES)} (or 0-2)")
