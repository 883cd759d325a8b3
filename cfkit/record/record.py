"""`cfkit record`: fly the scripted recording flight with two Crazyflies and record it to the MCAP contract.

The same plan, LED schedule and recorder as `cfkit sim generate` (`cfkit.record.script`,
`cfkit.flight.session`), but driving ports in real time: real drones over a Crazyradio, or the simulator's
(`cfkit sim serve`) over UDP or in-process, which stock cflib cannot tell apart. `RecordMission` is the flight
as a mission on the two-drone platform (`cfkit.flight.flight.Flight`).

What `record(config)` does, in order:

1. Checks the local inputs (the output file, the calibration file), then connects every link (target,
   observer, camera, motion capture), each with a deadline: the first that fails ends the command with an
   error naming it. Nothing is written and nothing flies until all answer.
2. Checks before flight: a camera frame of the calibration's size, both rigid bodies tracked, both drones on
   the floor inside the geofence, not locked, batteries above `min_takeoff_battery_v`, and an approach that
   keeps the drones apart. Sets the exposure where the camera has a `camera.exposure` parameter.
3. Opens the file (a valid MCAP whatever happens from here) and starts three threads: camera frames, motion
   capture (recorded, and fed to each drone's estimator as external poses at the mocap rate) and LED
   commands (parameter writes wait for the echo, so they never hold up the setpoint stream).
4. Resets both estimators (starting from the mocap position) and checks that they follow the motion capture.
5. Takes off both drones, moves them to the plan's start (high-level commander), then streams both plans'
   position setpoints at `setpoint_hz` from the start of the scripted part, switching the target's LEDs on
   schedule. Plan time 0 is when both drones reached their start positions.
6. Lands both drones through one path, whatever the reason: the end of the plan, Ctrl-C (or SIGTERM), a link
   lost, a low battery, lost tracking, a geofence breach, the camera gone, or an error. Stop streaming,
   notify-setpoint-stop, high-level land, wait until down (with a timeout), then close the links (cflib's
   close sends a stop setpoint, so never before landing) and finish the file. A second Ctrl-C stops the
   motors at once instead of waiting for the landing; the file is still finished.

Times: frames and poses are recorded with `log_time` = host receive time and `publish_time` = capture time;
setpoints, high-level commands and LED commands at the time they were sent.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cfkit.errors import LinkLost
from cfkit.flight.config import ROLES
from cfkit.flight.control import FlightControl, handle_interrupts
from cfkit.flight.flight import Flight, check_local_inputs
from cfkit.flight.mission import Preflight
from cfkit.flight.moves import approach, prepare, takeoff
from cfkit.flight.preflight import FlightPorts, make_ports
from cfkit.flight.safety import COMPLETED, FAILED, Abort
from cfkit.flight.session import DroneSetpoint
from cfkit.flight.status import FlightListener, FlightStatus
from cfkit.record.config import RecordConfig
from cfkit.record.preflight import approach_stages, check, start_positions
from cfkit.record.script import SequenceScript

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecordResult:
    """How a recording flight went.

    Attributes:
        path: the MCAP file (None when nothing was written: a link or a check failed first).
        reason: why it ended (`cfkit.flight.safety.REASONS`; `completed` when the plan ran to its end).
        detail: one line about it.
        frames: camera frames recorded.
        dropped_frames: frames the camera lost.
        scripted_s: seconds of the plan flown.
        landed: role -> landed under control (False: lost, stopped, or never flew).
        coverage: `Coverage.summary()` of the frames.
        coverage_png: the coverage figure, if written.
        clean: the file was finished (summary and index written).
    """

    path: Path | None
    reason: str
    detail: str
    frames: int
    dropped_frames: int
    scripted_s: float
    landed: dict[str, bool]
    coverage: dict
    coverage_png: Path | None = None
    clean: bool = True

    @property
    def completed(self) -> bool:
        return self.reason == COMPLETED


def record(
    config: RecordConfig,
    ports: FlightPorts | None = None,
    *,
    listener: FlightListener | None = None,
    on_status: Callable[[FlightStatus], None] | None = None,
    control: FlightControl | None = None,
) -> RecordResult:
    """Fly and record one sequence (see the module docstring for the steps).

    Args:
        config: the flight.
        ports: the links, built but not opened (default: `make_ports(config)`); always closed on return.
        listener: gets every frame, pose, LED command and setpoint as it is recorded (a live viewer).
        on_status: gets live figures a few times a second, from the flight's control thread.
        control: to stop the flight from another thread; SIGINT and SIGTERM are routed to it while this runs
            in the main thread.

    Returns:
        How it went; a flight that ended early (safety landing, Ctrl-C) still returns, with its reason.

    Raises:
        ConfigError: bad configuration or a failed check before flight (the message names the drone).
        LinkTimeout: a link did not answer (the message names which).
        DroneRefused: a drone refused to fly (locked, battery too low, already flying).
        OutputExists: `config.out` exists.
        InputError: the calibration file is unreadable (checked before any link opens).
        Interrupted: Ctrl-C before anything flew.
    """
    check_local_inputs(config)
    ports = ports or make_ports(config)
    control = control or FlightControl()
    with handle_interrupts(control):
        mission = RecordMission(config)
        flight = Flight(config, mission, ports, listener, on_status, control)
        flight.run()
        return mission.result(flight)


class RecordMission:
    """The recording flight as a `Mission`: the plan's takeoff, approach and scripted part."""

    name = "cfkit record"
    main_phase = "scripted"

    def __init__(self, config: RecordConfig):
        self.config = config
        self.duration_s = config.duration_s
        self.led_mode = config.led_mode
        self.seed = config.seed
        self.script: SequenceScript | None = None

    def preflight(self, flight: Flight) -> Preflight:
        """`cfkit.record.preflight.check`, keeping the plan and the LED schedule it scripted."""
        preflight, self.script = check(flight.ports, self.config, flight.control)
        return preflight

    def fly(self, flight: Flight) -> Abort:
        """Threads, estimators, takeoff, the approach to the plan's start, then the plan."""
        flight.start_streams()
        prepare(flight, self.script.schedule.events[0][1])
        starts = start_positions(self.script.plan)
        takeoff(flight, {role: float(starts[role].position[2]) for role in ROLES})
        floor = {role: flight.position(role) for role in ROLES}
        stages = approach_stages(self.script.plan, floor) or [("observer",), ("target",)]
        approach(flight, {role: (starts[role].position, starts[role].yaw) for role in ROLES}, stages)
        self._scripted(flight)
        return Abort(COMPLETED, f"{self.config.duration_s:g} s of the plan flown")

    def _scripted(self, flight: Flight) -> None:
        flight.phase = "scripted"
        plan, schedule = self.script.plan, self.script.schedule
        period = 1.0 / self.config.setpoint_hz
        began = flight.clock.monotonic()
        flight.plan_started = began
        previous = 0.0
        tick = 0
        while True:
            now = flight.clock.monotonic()
            t = now - began
            if t >= self.config.duration_s:
                flight.plan_time = self.config.duration_s
                return
            flight.plan_time = t
            flight.check()
            sent_ns = flight.clock.time_ns()
            for role, setpoint in (("target", plan.target_setpoint(t)), ("observer", plan.observer_setpoint(t))):
                try:
                    flight.links[role].send_position_setpoint(setpoint.position, setpoint.yaw)
                except LinkLost as exc:
                    flight.mark_lost(role, exc.reason or str(exc))
                    continue
                # Only position and yaw go to the drone: record the velocity as not commanded.
                commanded = DroneSetpoint(setpoint.position, np.zeros(3), setpoint.yaw)
                flight.recorder.setpoint(role, commanded, sent_ns)
                flight.notify("setpoint", role, setpoint.position, sent_ns)
            for _, bitmask in schedule.switches_between(previous, t):
                flight.streams.led(bitmask)
            previous = t
            tick += 1
            flight.control.wait(began + tick * period - flight.clock.monotonic())

    def before_land(self, flight: Flight, role: str) -> None:
        """Nothing to hand back: the streamed setpoints stop with the loop."""

    def summary(self, flight: Flight) -> dict[str, str]:
        """Nothing beyond the platform's figures."""
        return {}

    def status(self, flight: Flight, fields: dict) -> FlightStatus:
        """The platform's figures."""
        return FlightStatus(**fields)

    def result(self, flight: Flight) -> RecordResult:
        """How it went (after `flight.run()`), with the coverage figure written."""
        abort = flight.abort or Abort(FAILED, "unknown")
        config, streams = self.config, flight.streams
        summary = streams.coverage_summary() if streams is not None else {}
        png = None
        if flight.writer is not None and config.coverage_png and streams is not None and flight.frames:
            png = config.out.with_suffix(".coverage.png")
            try:
                streams.coverage.save_png(png, f"{config.out.stem}: {flight.environment or 'lab'}, exposure "
                                            f"{flight.exposure_name}, LEDs {config.led_mode}")
            except OSError as exc:
                log.warning("could not write %s: %s", png, exc)
                png = None
        return RecordResult(
            path=config.out if flight.writer is not None else None, reason=abort.reason, detail=abort.detail,
            frames=flight.frames, dropped_frames=flight.dropped, scripted_s=flight.scripted_s,
            landed=dict(flight.landed), coverage=summary, coverage_png=png, clean=flight.clean,
        )
