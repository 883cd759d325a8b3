"""Flights on fake ports: the links of both drones, the motion capture and a camera (`fake_ports`), the flight's
streams without their threads (`FakeStreams`), a `Flight` already past its checks (`fake_flight`) and a whole
`Flight.run()` of a mission in virtual time (`run_on_fakes`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cfkit.flight.config import ROLES, FlightConfig
from cfkit.flight.control import FlightControl
from cfkit.flight.flight import Flight
from cfkit.flight.mission import Mission, Preflight
from cfkit.flight.preflight import FlightPorts, flight_limits
from cfkit.flight.safety import Abort, SafetyMonitor
from cfkit.flight.status import FlightStatus
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from tests.fakes.ports import FakeCamera, FakeClock, FakeLink, FakeMocap, FakeRecorder

FENCE = ((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0))
TARGET_AT, OBSERVER_AT = (0.5, 0.0), (-0.5, 0.0)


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


class FakeStreams:
    """`cfkit.flight.streams.Streams` without its threads: every pose is where the fake motion capture sees its
    drone now, the safety monitor gets them once per control cycle (`track`), and the LED commands are noted (as
    `(monotonic s, bitmask)`) and applied at once."""

    def __init__(self, flight: Flight):
        self.flight = flight
        self.leds: list[tuple[float, int]] = []
        self.frames = 0
        self.visible = 0
        self.led_errors = 0
        self.wrong_size_frames = 0

    @property
    def poses(self) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
        mocap, now = self.flight.ports.mocap, self.flight.clock.monotonic()
        bodies = self.flight.config.bodies
        return {role: (mocap.bodies[bodies[role]].position.copy(), np.array([0.0, 0.0, 0.0, 1.0]), now)
                for role in ROLES if bodies[role] in mocap.bodies}

    def track(self, now: float) -> None:
        """What the motion-capture thread does between two control cycles: every pose to the monitor."""
        for role, (position, _, _) in self.poses.items():
            self.flight.monitor.pose(role, position, now)

    @property
    def led_in_force(self) -> int | None:
        return self.leds[-1][1] if self.leds else None

    def led(self, bitmask: int) -> None:
        self.leds.append((self.flight.clock.monotonic(), bitmask))

    def wait_led(self, count: int, timeout_s: float) -> bool:
        return len(self.leds) >= count

    def coverage_summary(self) -> dict:
        return {"cells_covered": 0.0}

    def stop(self) -> None:
        pass


def fake_ports(clock: FakeClock, height_m: float = 0.0, camera: bool = False,
               observer_params: dict | None = None) -> FlightPorts:
    """Target at (0.5, 0), observer at (-0.5, 0), both `height_m` up, in a 4 x 4 x 2 m simulated room."""
    target = FakeLink(clock, (*TARGET_AT, height_m), "fake://target")
    observer = FakeLink(clock, (*OBSERVER_AT, height_m), "fake://observer", params=observer_params)
    mocap = FakeMocap(clock, {"target": target, "observer": observer},
                      {"flight_min": FENCE[0], "flight_max": FENCE[1], "environment": "fake room"})
    return FlightPorts(target, observer, FakeCamera(clock, 320, 320) if camera else None, mocap)


def fake_config(ports: FlightPorts, config_type: type = FlightConfig, **changes) -> FlightConfig:
    """A config naming the fake ports (`out` is never written unless the flight runs)."""
    settings = {"target": ports.target.uri, "observer": ports.observer.uri, "camera": "tcp://fake",
                "mocap": ports.mocap.uri, "out": Path("never-written.mcap"), "fsync": False, **changes}
    return config_type(**settings)


def fake_flight(clock: FakeClock | None = None, *, height_m: float = 0.0, airborne: bool = False,
                mission: StubMission | None = None, **config) -> Flight:
    """A flight on `fake_ports` past its checks, with a `FakeRecorder` and `FakeStreams` (`airborne`: flying, the
    monitor armed).

    `config` changes `FlightConfig`'s fields (`land_timeout_s`, `tracking_timeout_s`, ...)."""
    clock = clock or FakeClock()
    ports = fake_ports(clock, height_m)
    mission = mission or StubMission()
    flight = Flight(fake_config(ports, **config), mission, ports, None, None, FlightControl(clock))
    setup = mission.preflight(flight)
    flight.limits, flight.states = setup.limits, dict(setup.states)
    flight.monitor = SafetyMonitor(flight.limits, ROLES)
    flight.recorder = FakeRecorder()
    flight.streams = FakeStreams(flight)
    if airborne:
        flight.monitor.arm(clock.monotonic())
        flight.airborne = dict.fromkeys(ROLES, True)
    return flight


def run_on_fakes(config: FlightConfig, mission: Mission, ports: FlightPorts, clock: FakeClock) -> Flight:
    """`Flight.run()` of `mission` on the fake ports with `FakeStreams`, in virtual time; writes `config.out`."""
    flight = Flight(config, mission, ports, None, None, FlightControl(clock))

    poll = flight.poll

    def start_streams(on_frame=None) -> None:
        flight.streams = FakeStreams(flight)

    def poll_and_track(now: float) -> None:
        if flight.streams is not None:
            flight.streams.track(now)
        poll(now)

    flight.start_streams = start_streams
    flight.poll = poll_and_track
    flight.run()
    return flight
