"""What a flight reports while it runs: live figures (`FlightStatus`) and the listener hook.

`on_status(status)` is called from the flight's control thread a few times a second, for live figures.
A `FlightListener` (a live viewer such as `cfkit.viz.live.LiveViewer`, whose methods it mirrors) is called
for every frame, pose, LED command and setpoint as it is recorded. Its methods must return at once (queue the
work); an exception in one is logged and the listener is dropped: the recording goes on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform


@runtime_checkable
class FlightListener(Protocol):
    """Receives what a flight records, as it records it (all times ns, host clock)."""

    def camera(self, calibration: CameraCalibration, T_body_camera: Transform) -> object:
        """Once, before the first frame."""
        ...

    def frame(self, image: np.ndarray, capture_ns: int, frame_id: int | None = None,
              truth: tuple[float, float] | None = None) -> object:
        """A camera frame; `truth` is the target's projection from the motion capture, when it is in view."""
        ...

    def pose(self, body: str, position: np.ndarray, quaternion: np.ndarray, time_ns: int) -> object:
        """A motion-capture pose of `target` or `observer` (world, m; quaternion x, y, z, w)."""
        ...

    def led(self, bitmask: int, time_ns: int) -> object:
        """An `led.bitmask` command as sent."""
        ...

    def setpoint(self, drone: str, position: np.ndarray, time_ns: int) -> object:
        """A streamed position setpoint (world, m)."""
        ...

    def scalar(self, name: str, value: float, time_ns: int) -> object:
        """A figure over time (`target/battery_v`, `camera/fps`, ...)."""
        ...


@dataclass(frozen=True)
class DroneStatus:
    """One drone's health.

    Attributes:
        battery_v: `pm.vbat`, V (NaN before the first state).
        link_quality: 0-100 % (`cfkit.io.ports.LinkStats.quality`: the radio's, else the share of pings answered).
        latency_ms: the latest link ping's round trip, ms (NaN before the first).
        connected: the link is up.
        position: the state estimate, m (NaN before the first).
        tracked: seen by the motion capture within the tracking timeout.
    """

    battery_v: float = float("nan")
    link_quality: float = float("nan")
    latency_ms: float = float("nan")
    connected: bool = False
    position: tuple[float, float, float] = (float("nan"),) * 3
    tracked: bool = False


@dataclass(frozen=True)
class FlightStatus:
    """A snapshot of a flight, for live figures.

    Attributes:
        phase: `connecting`, `preparing`, `takeoff`, `approach`, `scripted`, `landing`, `done`.
        elapsed_s: since the recording started, s.
        plan_time_s: time into the scripted part, s (None outside it).
        duration_s: length of the scripted part, s.
        frames: camera frames recorded.
        fps: camera frames per second over the last two seconds.
        dropped_frames: frames the camera lost.
        mocap_hz: body -> motion-capture poses per second over the last two seconds.
        drones: role -> health.
        led_bitmask: the LED command in force (None before the first).
        coverage_cells: share of the image grid's cells where the target has been seen.
        visible_frames: frames with the target in view.
        reason: why the flight ends, once it does.
    """

    phase: str
    elapsed_s: float
    plan_time_s: float | None
    duration_s: float
    frames: int
    fps: float
    dropped_frames: int
    mocap_hz: dict[str, float] = field(default_factory=dict)
    drones: dict[str, DroneStatus] = field(default_factory=dict)
    led_bitmask: int | None = None
    coverage_cells: float = 0.0
    visible_frames: int = 0
    reason: str | None = None
