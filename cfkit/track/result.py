"""What a tracking flight reports: its live figures (`TrackStatus`) and how it went (`TrackResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cfkit.flight.safety import COMPLETED
from cfkit.flight.status import FlightStatus


@dataclass(frozen=True)
class TrackStatus(FlightStatus):
    """`FlightStatus` plus the tracking figures.

    Attributes:
        mode: `ground` or `onboard`.
        servo_mode: the controller's state (`TRACK`, `HOVER`, ...; None before it is engaged).
        error_m: the latest position error on the plane, m (NaN before the tracking).
        mean_error_m: mean of the errors over the trajectory so far, m.
        latency_ms: median capture -> setpoint latency so far (ground mode), ms.
        predictions: predictions so far.
        confident: of which at least `min_confidence`.
    """

    mode: str = "ground"
    servo_mode: str | None = None
    error_m: float = float("nan")
    mean_error_m: float = float("nan")
    latency_ms: float = float("nan")
    predictions: int = 0
    confident: int = 0


@dataclass(frozen=True)
class TrackResult:
    """How a tracking flight went.

    Attributes:
        path: the MCAP file (None when nothing was written: a link or a check failed first).
        reason: why it ended (`cfkit.flight.safety.REASONS`; `completed` when the trajectory ran to its end).
        detail: one line about it.
        frames: camera frames recorded.
        dropped_frames: frames the camera lost.
        tracked_s: seconds of the trajectory flown.
        landed: role -> landed under control.
        clean: the file was finished.
        error_mean_m: mean position error on the plane over the trajectory, m (NaN without samples).
        error_std_m: its standard deviation, m.
        error_samples: how many error samples.
        latencies_ms: every capture -> setpoint latency of the ground loop, ms (empty onboard).
        predictions: predictions made (ground) or received (onboard).
        confident: of which confident.
        servo_time_s: servo mode name -> seconds spent in it during the trajectory.
    """

    path: Path | None
    reason: str
    detail: str
    frames: int
    dropped_frames: int
    tracked_s: float
    landed: dict[str, bool]
    clean: bool
    error_mean_m: float
    error_std_m: float
    error_samples: int
    latencies_ms: list[float] = field(default_factory=list)
    predictions: int = 0
    confident: int = 0
    servo_time_s: dict[str, float] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.reason == COMPLETED

    def latency_ms(self, q: float) -> float:
        """A percentile (0-100) of the latencies, ms (NaN without any)."""
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else float("nan")
