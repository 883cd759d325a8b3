"""The interface a mission implements to fly on the platform (`Mission`), and what its checks return (`Preflight`).

A mission (`cfkit.record.record.RecordMission`, `cfkit.track.mission.TrackMission`) says what to check before
flight, what to fly, what to do before a drone lands, and what it adds to the figures and the file; the runner
(`cfkit.flight.flight.Flight`) does everything else. Missions are composed into the runner, never subclassed
from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from cfkit.flight.safety import Abort, SafetyLimits
from cfkit.flight.status import FlightStatus
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import DroneState

if TYPE_CHECKING:  # the runner imports this module
    from cfkit.flight.flight import Flight


@dataclass(frozen=True)
class Preflight:
    """What a mission's checks before flight established.

    Attributes:
        calibration: the observer camera's calibration.
        T_body_camera: its extrinsics.
        limits: geofence and safety limits (the flight's safety monitor judges by them).
        states: role -> state before takeoff.
        exposure: the exposure setting's name (or "unknown").
        environment: the room or lab.
        records: more metadata records (name -> values), written when the file opens.
    """

    calibration: CameraCalibration
    T_body_camera: Transform
    limits: SafetyLimits
    states: dict[str, DroneState]
    exposure: str = "unknown"
    environment: str = ""
    records: dict[str, dict[str, str]] = field(default_factory=dict)


class Mission(Protocol):
    """What one kind of flight does on the platform; `Flight` runs it.

    Attributes:
        name: the `recorder` metadata value (`cfkit record`, ...).
        main_phase: the phase whose time the status reports as `plan_time_s`.
        duration_s: length of the main phase, s.
        led_mode: the target's LED schedule, for the metadata.
        seed: the seed of the plan, for the metadata.
    """

    name: str
    main_phase: str
    duration_s: float
    led_mode: str
    seed: int

    def preflight(self, flight: Flight) -> Preflight:
        """The checks before flight, on open links (raise to refuse: nothing has flown or been written)."""
        ...

    def fly(self, flight: Flight) -> Abort:
        """Every phase from the threads' start to the end of the main phase; returns why it completed."""
        ...

    def before_land(self, flight: Flight, role: str) -> None:
        """Called before a drone's landing command (e.g. to hand the commander back from an onboard app)."""
        ...

    def summary(self, flight: Flight) -> dict[str, str]:
        """More values for the `cfkit.flight` metadata record, at the end."""
        ...

    def status(self, flight: Flight, fields: dict) -> FlightStatus:
        """The live figures: `FlightStatus(**fields)` or a subclass with the mission's own."""
        ...
