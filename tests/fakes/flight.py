"""A `Flight` on fake ports, already past its checks: both drones' links, the motion capture, a recorder, a clock."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cfkit.flight.config import ROLES, FlightConfig
from cfkit.flight.control import FlightControl
from cfkit.flight.flight import Flight
from cfkit.flight.mission import Preflight
from cfkit.flight.preflight import FlightPorts, flight_limits
from cfkit.flight.safety import Abort, SafetyMonitor
from cfkit.flight.status import FlightStatus
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from tests.fakes.ports import FakeClock, FakeLink, FakeMocap, FakeRecorder

FENCE = ((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0))


@dataclass
class StubMission:
    """A `Mission` that flies nothing itself: it notes which drones it was asked to hand back before landing."""

    name: str = "cfkit test"
    main_phase: str = "main"
    duration_s: float = 1.0
    led_mode: str = "on"
    seed: int = 0
    handed_back: list[str] = field(default_factory=list)

    def preflight(self, flight: Flight) -> Preflight:
        limits = flight_limits(flight.config, flight.ports.mocap)  # the simulated room's fence, from its hello
        return Preflight(CameraCalibration.aideck(), camera_extrinsics(), limits,
                         {role: flight.links[role].state() for role in ROLES})

    def fly(self, flight: Flight) -> Abort:
        return Abort("completed")

    def before_land(self, flight: Flight, role: str) -> None:
        self.handed_back.append(role)

    def summary(self, flight: Flight) -> dict[str, str]:
        return {}

    def status(self, flight: Flight, fields: dict) -> FlightStatus:
        return FlightStatus(**fields)


def fake_flight(clock: FakeClock | None = None, *, height_m: float = 0.0, airborne: bool = False,
                mission: StubMission | None = None, **config) -> Flight:
    """Target at (0.5, 0), observer at (-0.5, 0), both `height_m` up (`airborne`: flying, the monitor armed).

    `config` changes `FlightConfig`'s fields (`land_timeout_s`, `tracking_timeout_s`, ...)."""
    clock = clock or FakeClock()
    target = FakeLink(clock, (0.5, 0.0, height_m), "fake://target")
    observer = FakeLink(clock, (-0.5, 0.0, height_m), "fake://observer")
    mocap = FakeMocap(clock, {"target": target, "observer": observer},
                      {"flight_min": FENCE[0], "flight_max": FENCE[1], "environment": "fake room"})
    settings = {"target": target.uri, "observer": observer.uri, "camera": "tcp://fake", "mocap": mocap.uri,
                "out": Path("never-written.mcap"), **config}
    mission = mission or StubMission()
    flight = Flight(FlightConfig(**settings), mission, FlightPorts(target, observer, None, mocap), None, None,
                    FlightControl(clock))
    setup = mission.preflight(flight)
    flight.limits, flight.states = setup.limits, dict(setup.states)
    flight.monitor = SafetyMonitor(flight.limits, ROLES)
    flight.recorder = FakeRecorder()
    if airborne:
        flight.monitor.arm(clock.monotonic())
        flight.airborne = dict.fromkeys(ROLES, True)
    return flight
