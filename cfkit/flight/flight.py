"""The two-drone flight runner (`Flight`), which runs one `cfkit.flight.mission.Mission`.

`Flight.run()` is the whole of a flight, whatever the mission (`cfkit record`, `cfkit fly-track`):

1. `connect` every link (target, observer, camera, motion capture), each with its deadline;
2. `mission.preflight(flight)`: its checks (nothing flies and nothing is written before they pass);
3. opens the MCAP file (`cfkit.sequence` and the mission's metadata records), valid whatever happens from here;
4. `mission.fly(flight)`: its phases, built from `start_streams` and the moves of `cfkit.flight.moves`
   (`prepare`, `takeoff`, `approach`) and its own main phase, all of which call `check()` at least once per
   control cycle;
5. `land(flight)`: the one landing path for every reason (the end of the flight, Ctrl-C, a link lost, a low
   battery, lost tracking, a geofence breach, the camera gone, an error, or a reason of the mission);
6. `_finish()`: the last figures, the threads stopped, the `cfkit.flight` metadata record (with
   `mission.summary`) and the file finished, then the links closed (after landing: cflib's close sends a stop
   setpoint; and closing a dead link can take seconds, which the file never waits for).

A phase ends the flight early by raising `AbortFlight(Abort(reason, detail))`; `check()` raises it for every
safety reason. `mission.fly` returns the `Abort` it completed with.

Over 400 lines: the runner and what it watches every cycle (links, states, telemetry, live figures) are one object.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from cfkit.errors import CfkitError, LinkLost, LinkTimeout, OutputError, OutputExists
from cfkit.files import check_parent_writable
from cfkit.flight.config import ROLES, FlightConfig
from cfkit.flight.control import FlightControl
from cfkit.flight.mission import Mission
from cfkit.flight.moves import land
from cfkit.flight.preflight import FlightPorts, connect
from cfkit.flight.safety import (
    EMERGENCY,
    FAILED,
    INTERRUPTED,
    LINK_LOST,
    Abort,
    AbortFlight,
    SafetyLimits,
    SafetyMonitor,
)
from cfkit.flight.session import SequenceRecorder
from cfkit.flight.status import DroneStatus, FlightListener, FlightStatus
from cfkit.flight.streams import Notifier, Streams
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import CameraFrame, CrazyflieLink, DroneState, LinkStats
from cfkit.io.recording import RecordingWriter, SequenceMetadata

log = logging.getLogger(__name__)

FLIGHT_METADATA = "cfkit.flight"
CONFIG_METADATA = "cfkit.config"  # the command's effective options (`FlightConfig.options`)
STATUS_PERIOD_S = 0.25
# Each drone's `/<drone>/telemetry` sample, every control cycle at least this long after the last (less 10 %, so
# that cycles of 50 ms or 20 ms sample every 100 ms, whatever the rounding of their times).
TELEMETRY_PERIOD_S = 0.1


def check_output(path: Path) -> None:
    """Refuse an output file that exists or cannot be written, before anything connects.

    Raises:
        OutputExists: the file exists.
        OutputError: its directory is missing or not writable.
    """
    if path.exists():
        raise OutputExists(path, "recordings are never overwritten; choose another --out")
    check_parent_writable(path)


def check_local_inputs(config: FlightConfig) -> CameraCalibration:
    """Every local input of a flight, checked before any link opens: the output file and the calibration file.

    A mission checks its own (`cfkit fly-track`'s network) before connecting too: a typo in a path fails at
    once, never after the drones answered. Returns the calibration the flight will use (the nominal AI-deck
    one without a file).

    Raises:
        OutputExists: the output file exists.
        OutputError: its directory is missing or not writable.
        InputError: the calibration file is unreadable or not a calibration.
    """
    check_output(config.out)
    return CameraCalibration.load(config.calibration) if config.calibration is not None else CameraCalibration.aideck()


class Flight:
    """One flight of a target and an observer: its links, threads and state machine (`run` is the whole of it).

    Args:
        config: the links, limits and output.
        mission: what to fly.
        ports: the links, built but not opened; `camera` may be None where the mission needs none.
        listener: gets every frame, pose, LED command and setpoint as it is recorded.
        on_status: gets live figures a few times a second.
        control: stops the flight from another thread (Ctrl-C).
    """

    def __init__(self, config: FlightConfig, mission: Mission, ports: FlightPorts, listener: FlightListener | None,
                 on_status: Callable[[FlightStatus], None] | None, control: FlightControl):
        self.config = config
        self.mission = mission
        self.ports = ports
        self.links = {role: ports.link(role) for role in ROLES}
        self.on_status = on_status
        self.control = control
        self.clock = control.clock
        self.phase = "connecting"
        self.started = self.clock.monotonic()
        self.opened: list[object] = []
        self.writer: RecordingWriter | None = None
        self.recorder: SequenceRecorder | None = None
        self.calibration = CameraCalibration.aideck()
        self.T_body_camera: Transform = camera_extrinsics()
        self.monitor: SafetyMonitor | None = None
        self.limits: SafetyLimits | None = None
        self.streams: Streams | None = None
        self.notify = Notifier(listener)
        self.exposure_name = "unknown"
        self.environment = config.environment
        self.records: dict[str, dict[str, str]] = {}
        self.states: dict[str, DroneState] = {}
        self.airborne = dict.fromkeys(ROLES, False)
        self.landed = dict.fromkeys(ROLES, False)
        self.lost: dict[str, str] = {}
        self.problem: Abort | None = None
        self.abort: Abort | None = None
        self.plan_started: float | None = None
        self.plan_time = 0.0
        self._last_status = 0.0
        self._telemetry_at: dict[str, float] = {}  # role -> monotonic time of its last telemetry sample
        self.opened_ns = 0  # when the file opened: frames and poses queued before are not recorded
        # the figures at the end (set by `_finish`)
        self.frames = 0
        self.dropped = 0
        self.scripted_s = 0.0
        self.clean = False

    # ------------------------------------------------------------------ the whole flight

    def run(self) -> None:
        """Connect, check, open the file, fly, land, finish (the mission builds its result from the attributes)."""
        try:
            connect(self.ports, self.config, self.control, self.opened)
            self._preflight()
            self._open_recording()
        except BaseException:
            self._close_ports()
            if self.writer is not None:  # opened, then its first write failed: leave a readable file anyway
                self.writer.close()
            raise
        error: BaseException | None = None
        try:
            try:
                self.abort = self.mission.fly(self)
            except AbortFlight as exc:
                self.abort = exc.abort
            except BaseException as exc:
                error = exc
                self.abort = Abort(FAILED, f"{type(exc).__name__}: {exc}")
                raise
        finally:
            try:
                land(self)
            finally:
                self._finish()
        if error is None and self.abort.reason == FAILED:
            log.warning("flight failed: %s", self.abort.detail)

    def _preflight(self) -> None:
        self.phase = "preparing"
        setup = self.mission.preflight(self)
        self.calibration, self.T_body_camera = setup.calibration, setup.T_body_camera
        self.limits, self.states = setup.limits, dict(setup.states)
        self.exposure_name, self.environment, self.records = setup.exposure, setup.environment, setup.records
        self.monitor = SafetyMonitor(self.limits, ROLES)

    def _metadata(self) -> SequenceMetadata:
        """The `cfkit.sequence` record of the file."""
        config, mission = self.config, self.mission
        extra = {**self.base_extra(), "duration_s": f"{mission.duration_s:g}", "sequence_index": "0"}
        return SequenceMetadata(
            sequence_id=config.out.stem, exposure=self.exposure_name, led_mode=mission.led_mode, seed=mission.seed,
            simulated=config.is_simulated, calibration=self.calibration, T_body_camera=self.T_body_camera,
            environment=self.environment, created_utc=self.created_utc(), extra=extra,
        )

    def base_extra(self) -> dict[str, str]:
        """The metadata every flight records about its links and limits."""
        config = self.config
        fence = (*self.limits.geofence_min, *self.limits.geofence_max) if self.limits is not None else ()
        return {
            "recorder": self.mission.name,
            "target_uri": config.target,
            "observer_uri": config.observer,
            "camera_uri": config.camera,
            "mocap_uri": config.mocap,
            "body_target": config.bodies["target"],
            "body_observer": config.bodies["observer"],
            "setpoint_hz": f"{config.setpoint_hz:g}",
            "geofence": ",".join(f"{v:g}" for v in fence),
        }

    @staticmethod
    def created_utc() -> str:
        return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")

    # ------------------------------------------------------------------ the file and the threads

    def _open_recording(self) -> None:
        self.writer = RecordingWriter(self.config.out, self._metadata(), fsync=self.config.fsync)
        self.writer.open()
        self.opened_ns = self.clock.time_ns()
        self.recorder = SequenceRecorder(self.writer)
        self.recorder.camera_setup(self.calibration, self.T_body_camera, self.clock.time_ns())
        self.notify("camera", self.calibration, self.T_body_camera)
        for name, values in self.records.items():
            self.writer.add_metadata(name, values)
        if self.config.options:  # what the command was given, to fly it again (`--config`)
            self.writer.add_metadata(CONFIG_METADATA, self.config.options)

    def start_streams(self, on_frame: Callable[[CameraFrame], None] | None = None) -> None:
        """Start the camera, motion-capture and LED threads; `on_frame` gets every frame after it was recorded
        (from the camera thread)."""
        self.streams = Streams(
            camera=self.ports.camera, mocap=self.ports.mocap, links=self.links, bodies=self.config.bodies,
            recorder=self.recorder, monitor=self.monitor, calibration=self.calibration,
            T_body_camera=self.T_body_camera, notify=self.notify, lost=self.lost, on_lost=self.mark_lost,
            on_problem=self.report, since_ns=self.opened_ns, on_frame=on_frame, clock=self.clock,
        )
        self.streams.start()

    def report(self, abort: Abort) -> None:
        """A reason to land, from any thread (the next `check()` raises it; the first one wins)."""
        if self.problem is None:
            self.problem = abort

    # ------------------------------------------------------------------ watching the flight

    def mark_lost(self, role: str, why: str) -> None:
        """A dead link (the next `check()` lands the other drone)."""
        if role not in self.lost:
            self.lost[role] = why
            log.warning("lost the link to the %s: %s", role, why)

    def poll(self, now: float) -> None:
        """Read both drones' states (and let the monitor judge them), sample their telemetry; link losses are
        noted."""
        for role in ROLES:
            if role in self.lost:
                continue
            try:
                state = self.links[role].state()
            except LinkLost as exc:
                self.mark_lost(role, exc.reason or "connection lost")
                self._telemetry(role, None, now, force=True)  # the loss itself is in the file
                continue
            except LinkTimeout:
                state = None
                abort = self.monitor.state(role, None, now)
            else:
                self.states[role] = state
                abort = self.monitor.state(role, state.battery_v, now)
            self._telemetry(role, state, now)
            if abort is not None:
                self.report(abort)

    def _telemetry(self, role: str, state: DroneState | None, now: float, force: bool = False) -> None:
        """Record a drone's link figures and state, every `TELEMETRY_PERIOD_S` once the file is open."""
        due = self._telemetry_at.get(role, -np.inf) + 0.9 * TELEMETRY_PERIOD_S
        if self.recorder is None or (not force and now < due):
            return
        self._telemetry_at[role] = now
        # A failed file is reported by the stream that hit it; a telemetry sample must not stop a landing.
        with contextlib.suppress(OutputError):
            self.recorder.telemetry(role, self.link_stats(role), state, self.clock.time_ns())

    def link_stats(self, role: str) -> LinkStats:
        """A drone's link figures (disconnected, NaN, when the link cannot say)."""
        try:
            return self.links[role].stats()
        except (CfkitError, RuntimeError):
            return LinkStats(quality=float("nan"), connected=False)

    def check(self) -> None:
        """Everything that can end the flight, once per control cycle; raises `AbortFlight` with the reason."""
        now = self.clock.monotonic()
        self.poll(now)
        self.publish_status(now)
        if self.control.emergency:
            raise AbortFlight(Abort(EMERGENCY, "stopped the motors at once (second Ctrl-C)"))
        if self.control.stop_requested:
            raise AbortFlight(Abort(INTERRUPTED, self.control.why))
        if self.lost:
            role, why = next(iter(self.lost.items()))
            raise AbortFlight(Abort(LINK_LOST, f"{role}: {why}", role))
        if self.problem is not None:
            raise AbortFlight(self.problem)
        abort = self.monitor.check(now)
        if abort is not None:
            raise AbortFlight(abort)

    def publish_status(self, now: float, force: bool = False) -> None:
        """Hand the live figures to `on_status` and the listener, at most every `STATUS_PERIOD_S` unless forced."""
        if not force and now - self._last_status < STATUS_PERIOD_S:
            return
        self._last_status = now
        if self.on_status is None and self.notify.listener is None:
            return
        status = self.status(now)
        if self.on_status is not None:
            self.on_status(status)
        if self.notify.listener is not None:
            stamp = self.clock.time_ns()
            self.notify("scalar", "camera/fps", status.fps, stamp)
            for role, drone in status.drones.items():
                self.notify("scalar", f"{role}/battery_v", drone.battery_v, stamp)
                self.notify("scalar", f"{role}/link_quality", drone.link_quality, stamp)

    def dropped_frames(self) -> int:
        """Frames the camera lost so far (0 without a camera, or when it cannot say)."""
        if self.ports.camera is None:
            return 0
        try:
            return self.ports.camera.dropped_frames
        except (CfkitError, RuntimeError):
            return 0

    def status(self, now: float | None = None) -> FlightStatus:
        """The live figures now (the mission's status type)."""
        now = self.clock.monotonic() if now is None else now
        return self.mission.status(self, self._status_fields(now))

    def _status_fields(self, now: float) -> dict:
        streams = self.streams
        drones = {}
        for role in ROLES:
            state = self.states.get(role)
            stats = self.link_stats(role)
            seen = streams.poses.get(role) if streams is not None else None
            drones[role] = DroneStatus(
                battery_v=state.battery_v if state else float("nan"), link_quality=stats.quality,
                latency_ms=stats.latency_ms, connected=stats.connected and role not in self.lost,
                position=tuple(float(v) for v in state.position) if state else (float("nan"),) * 3,
                tracked=seen is not None and now - seen[2] <= self.config.tracking_timeout_s,
            )
        dropped = self.dropped_frames()
        duration = self.mission.duration_s
        if streams is None:
            return {"phase": self.phase, "elapsed_s": now - self.started, "plan_time_s": None,
                    "duration_s": duration, "frames": 0, "fps": 0.0, "dropped_frames": dropped, "drones": drones}
        return {
            "phase": self.phase, "elapsed_s": now - self.started,
            "plan_time_s": self.plan_time if self.phase == self.mission.main_phase else None, "duration_s": duration,
            "frames": streams.frames, "fps": streams.rate(streams.frame_times, now), "dropped_frames": dropped,
            "mocap_hz": {role: streams.rate(times, now) for role, times in streams.pose_times.items()},
            "drones": drones, "led_bitmask": streams.led_in_force,
            "coverage_cells": float(streams.coverage_summary()["cells_covered"]), "visible_frames": streams.visible,
            "reason": str(self.abort) if self.abort is not None else None,
        }

    def wait_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        """`check()` until `done()` holds; `AbortFlight(FAILED, what ...)` after `timeout_s`."""
        deadline = self.clock.monotonic() + timeout_s
        while True:
            self.check()
            if done():
                return
            if self.clock.monotonic() > deadline:
                raise AbortFlight(Abort(FAILED, f"{what} within {timeout_s:.1f} s"))
            self.control.wait(0.02)

    def position(self, role: str) -> np.ndarray:
        """A drone's latest state estimate, m (NaN before the first)."""
        state = self.states.get(role)
        return state.position if state is not None else np.full(3, np.nan)

    def command(self, role: str, mode: str, send: Callable[[CrazyflieLink], None], position: np.ndarray,
                yaw: float = 0.0, duration_s: float = 0.0) -> None:
        """Send a high-level command and record it; a dead link is noted (the next check lands the other)."""
        sent_ns = self.clock.time_ns()
        try:
            send(self.links[role])
        except LinkLost as exc:
            self.mark_lost(role, exc.reason or str(exc))
            return
        self.recorder.command(role, mode, sent_ns, position=position, yaw=yaw, duration_s=duration_s)

    # ------------------------------------------------------------------ closing

    def _close_ports(self) -> None:
        for port in reversed(self.opened):
            try:
                port.close()
            except Exception:  # closing must reach every port; a failing close is logged, not fatal
                log.exception("could not close %s", getattr(port, "uri", port))
        self.opened = []

    def _finish(self) -> None:
        """The last figures, the threads stopped, the `cfkit.flight` record and the file finished, the links closed."""
        self.phase = "done"
        self.publish_status(self.clock.monotonic(), force=True)  # the last figures, while the links are still up
        if self.streams is not None:
            self.streams.stop()
        self.dropped = self.dropped_frames()
        self.scripted_s = self.plan_time if self.plan_started is not None else 0.0
        self.frames = self.streams.frames if self.streams is not None else 0
        self.clean = False
        try:
            self._finish_file()
        finally:
            # The file before the links: closing a link waits on its driver (seconds, when the drone is gone).
            self._close_ports()

    def _finish_file(self) -> None:
        """The `cfkit.flight` record and the file closed (if one was opened)."""
        abort = self.abort or Abort(FAILED, "unknown")
        if self.writer is None:
            return
        try:
            self.writer.add_metadata(FLIGHT_METADATA, {
                "reason": abort.reason, "detail": abort.detail, "frames": str(self.frames),
                "dropped_frames": str(self.dropped), "scripted_s": f"{self.scripted_s:.3f}",
                "landed_target": str(self.landed["target"]).lower(),
                "landed_observer": str(self.landed["observer"]).lower(),
                "led_errors": str(self.streams.led_errors if self.streams is not None else 0),
                "wrong_size_frames": str(self.streams.wrong_size_frames if self.streams is not None else 0),
                "links_lost": ",".join(sorted(self.lost)),
                **self.mission.summary(self),
            })
        except (OutputError, RuntimeError) as exc:
            log.error("could not write the flight summary: %s", exc)
        self.writer.close()
        self.clean = self.writer.failed is None
