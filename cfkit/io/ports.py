"""The ports: small interfaces between cfkit's loops and the hardware (or its simulated twin).

Recording and tracking code depend on these Protocols only. Each has a real adapter (stock cflib for the
Crazyflie, a CPX-over-TCP client for the AI-deck, the motioncapture library) and the simulator serves the
same wire protocols, so the real adapters are what the tests exercise.

Conventions for every port:
- Constructors touch no hardware and open nothing; `open()` (or `__enter__`) connects, with a timeout, and
  raises `LinkTimeout` naming the device when it does not answer; `close()` is idempotent.
- Reads take a timeout in seconds (never "-1 means forever") and raise `LinkTimeout` when nothing came, or
  `LinkLost` once the link is known to be dead.
- Times are integer nanoseconds: `capture_time_ns` is the source's own clock (becomes MCAP `publish_time`),
  `receive_time_ns` the host's `time.time_ns()` when the data arrived (MCAP `log_time`).
- Positions are metres in the `world` frame, quaternions `(x, y, z, w)`, yaw radians.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, Self, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class CameraFrame:
    """One image from the observer's camera.

    Attributes:
        image: uint8 `(height, width)` grayscale.
        frame_id: the source's frame counter (consecutive ids; a gap means dropped frames).
        capture_time_ns: when the sensor captured it, source clock.
        receive_time_ns: when the host had the whole frame, host clock.
    """

    image: np.ndarray
    frame_id: int
    capture_time_ns: int
    receive_time_ns: int


@runtime_checkable
class Camera(Protocol):
    """A stream of camera frames."""

    uri: str

    def open(self, timeout_s: float = 5.0) -> None: ...

    def read(self, timeout_s: float = 1.0) -> CameraFrame:
        """The next frame; raises `LinkTimeout` if none arrives in time, `LinkLost` if the stream is gone."""
        ...

    @property
    def dropped_frames(self) -> int:
        """Frames the source sent (or should have sent) that never arrived whole."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


@dataclass(frozen=True)
class RigidBodyPose:
    """A motion-capture rigid body.

    Attributes:
        name: the rigid body's name in the motion-capture system.
        position: `(3,)` metres, world frame.
        quaternion: `(4,)` `(x, y, z, w)`.
    """

    name: str
    position: np.ndarray
    quaternion: np.ndarray


@dataclass(frozen=True)
class MocapFrame:
    """One motion-capture frame: the bodies seen in it (a body missing from `bodies` was not tracked).

    Attributes:
        bodies: name -> pose.
        capture_time_ns: the motion-capture system's time, when it provides one, else `receive_time_ns`.
        receive_time_ns: host clock.
    """

    bodies: dict[str, RigidBodyPose]
    capture_time_ns: int
    receive_time_ns: int


@runtime_checkable
class Mocap(Protocol):
    """A stream of motion-capture frames."""

    uri: str

    def open(self, timeout_s: float = 5.0) -> None: ...

    def read(self, timeout_s: float = 1.0) -> MocapFrame:
        """The next frame; raises `LinkTimeout` when no frame (or only frames without bodies) arrive in time."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


@dataclass(frozen=True)
class DroneState:
    """What a Crazyflie reports about itself (from a log block streamed in the background).

    Attributes:
        position: `(3,)` state estimate, m, world.
        yaw: rad.
        battery_v: `pm.vbat`, V.
        supervisor: `supervisor.info` bits (0 can be armed, 1 armed, 3 can fly, 4 flying, 5 tumbled, 6 locked,
            7 crashed, ...).
        time_ns: host receive time of the log packet.
    """

    position: np.ndarray
    yaw: float
    battery_v: float
    supervisor: int
    time_ns: int

    @property
    def is_flying(self) -> bool:
        return bool(self.supervisor & (1 << 4))

    @property
    def is_locked_or_crashed(self) -> bool:
        return bool(self.supervisor & ((1 << 6) | (1 << 7)))


@dataclass(frozen=True)
class LinkStats:
    """Link health, for the live figures and the recorded telemetry.

    Attributes:
        quality: 0-100 % (the radio's link quality where the driver reports one, else the share of link pings
            answered, `cfkit.io.link_quality`; NaN before the first is known).
        latency_ms: round trip of the latest answered link ping, or NaN before the first.
        connected: the link is up.
        pings_sent: link pings sent since connecting.
        pings_lost: of those, never answered.
    """

    quality: float = 100.0
    latency_ms: float = float("nan")
    connected: bool = True
    extra: dict = field(default_factory=dict)
    pings_sent: int = 0
    pings_lost: int = 0


@runtime_checkable
class CrazyflieLink(Protocol):
    """One Crazyflie, through stock cflib (`radio://`, `udp://`, the in-process simulator driver, ...)."""

    uri: str

    def open(self, timeout_s: float = 10.0) -> None:
        """Connect and wait until the parameter and log TOCs are in; `LinkTimeout` otherwise."""
        ...

    def close(self) -> None:
        """Close the link (cflib's close sends a stop setpoint: land first)."""
        ...

    def set_param(self, name: str, value: float | int, timeout_s: float = 2.0) -> None:
        """Write a parameter and wait for the firmware's echo."""
        ...

    def get_param(self, name: str) -> str: ...

    def set_led_bitmask(self, bitmask: int) -> None:
        """Write `led.bitmask` (override bit included in `bitmask`)."""
        ...

    def reset_estimator(self, timeout_s: float = 5.0) -> None: ...

    def arm(self, armed: bool = True) -> None: ...

    def takeoff(self, height_m: float, duration_s: float) -> None: ...

    def land(self, duration_s: float, height_m: float = 0.0) -> None: ...

    def go_to(self, position: np.ndarray, yaw: float, duration_s: float, relative: bool = False) -> None: ...

    def stop(self) -> None:
        """High-level stop: motors off at once (emergency)."""
        ...

    def send_position_setpoint(self, position: np.ndarray, yaw: float) -> None:
        """Generic commander position setpoint (stream it: the firmware's watchdog levels out after 500 ms)."""
        ...

    def send_velocity_setpoint(self, velocity: np.ndarray, yaw_rate: float) -> None: ...

    def send_notify_setpoint_stop(self) -> None:
        """Hand control back to the high-level commander after streaming setpoints."""
        ...

    def send_external_pose(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Feed a motion-capture pose to the onboard estimator."""
        ...

    def state(self) -> DroneState:
        """The latest state estimate; `LinkTimeout` if no log packet arrived recently."""
        ...

    def start_log(self, name: str, variables: Sequence[tuple[str, str]], period_ms: int,
                  on_data: Callable[[int, dict], None]) -> None:
        """Stream a further log block (`(variable, type)` pairs) to `on_data(timestamp_ms, values)`."""
        ...

    def stats(self) -> LinkStats: ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...
