"""`cfkit record`: fly the scripted recording flight with two Crazyflies and record it to the MCAP contract.

The same plan, LED schedule and recorder as `cfkit sim generate` (`cfkit.record.script`,
`cfkit.record.session`), but driving ports in real time: real drones over a Crazyradio, or the simulator's
(`cfkit sim serve`) over UDP or in-process, which stock cflib cannot tell apart.

What `record(config)` does, in order:

1. Connects every link (target, observer, camera, motion capture), each with a deadline: the first that fails
   ends the command with an error naming it. Nothing is written and nothing flies until all answer.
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

import contextlib
import logging
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from cfkit.errors import (
    CfkitError,
    ConfigError,
    LinkLost,
    LinkTimeout,
    OutputError,
    OutputExists,
)
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import CrazyflieLink, DroneState
from cfkit.io.recording import RecordingWriter, SequenceMetadata
from cfkit.record.config import ROLES, RecordConfig
from cfkit.record.control import RecordControl, handle_interrupts
from cfkit.record.plan import DroneSetpoint
from cfkit.record.preflight import (
    RecordPorts,
    approach_stages,
    check,
    connect,
    make_ports,
    named,
    start_positions,
)
from cfkit.record.safety import (
    COMPLETED,
    EMERGENCY,
    FAILED,
    INTERRUPTED,
    LINK_LOST,
    Abort,
    SafetyLimits,
    SafetyMonitor,
)
from cfkit.record.script import SequenceScript
from cfkit.record.session import SequenceRecorder
from cfkit.record.status import DroneStatus, RecordListener, RecordStatus
from cfkit.record.streams import Notifier, Streams

log = logging.getLogger(__name__)

FLIGHT_METADATA = "cfkit.flight"
STATUS_PERIOD_S = 0.25
LANDED_M = 0.05  # a drone lower than this (state estimate) after its landing has landed
LAND_MARGIN_S = 0.3  # the firmware times a landing from the command's arrival: the link's delay, with margin
AT_GOAL_M = 0.1  # takeoff and approach are done when every drone is this close to its goal
ESTIMATE_AGREES_M = 0.1  # after the reset, the estimate must be this close to the motion capture
YAW_RATE_RAD_S = 1.0  # for the approach's duration
MIN_MOVE_S = 1.0  # shortest takeoff, approach or landing
PHASE_MARGIN_S = 3.0  # a takeoff or approach not done this long after its duration has failed


@dataclass(frozen=True)
class RecordResult:
    """How a recording flight went.

    Attributes:
        path: the MCAP file (None when nothing was written: a link or a check failed first).
        reason: why it ended (`cfkit.record.safety.REASONS`; `completed` when the plan ran to its end).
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


class _Abort(Exception):
    def __init__(self, abort: Abort):
        super().__init__(str(abort))
        self.abort = abort


def record(
    config: RecordConfig,
    ports: RecordPorts | None = None,
    *,
    listener: RecordListener | None = None,
    on_status: Callable[[RecordStatus], None] | None = None,
    control: RecordControl | None = None,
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
        Interrupted: Ctrl-C before anything flew.
    """
    _check_output(config.out)
    ports = ports or make_ports(config)
    control = control or RecordControl()
    with handle_interrupts(control):
        return _Flight(config, ports, listener, on_status, control).run()


def _check_output(path: Path) -> None:
    if path.exists():
        raise OutputExists(path, "recordings are never overwritten; choose another --out")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(path, f"directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(path, "permission denied")


class _Flight:
    """One recording flight: its links, threads and state machine (`run` is the whole of it)."""

    def __init__(self, config: RecordConfig, ports: RecordPorts, listener: RecordListener | None,
                 on_status: Callable[[RecordStatus], None] | None, control: RecordControl):
        self.config = config
        self.ports = ports
        self.links = {role: ports.link(role) for role in ROLES}
        self.on_status = on_status
        self.control = control
        self.phase = "connecting"
        self.started = time.monotonic()
        self.opened: list[object] = []
        self.writer: RecordingWriter | None = None
        self.recorder: SequenceRecorder | None = None
        self.calibration = CameraCalibration.aideck()
        self.T_body_camera: Transform = camera_extrinsics()
        self.script: SequenceScript | None = None
        self.monitor: SafetyMonitor | None = None
        self.limits: SafetyLimits | None = None
        self.streams: Streams | None = None
        self.notify = Notifier(listener)
        self.exposure_name = "unknown"
        self.environment = config.environment
        self.states: dict[str, DroneState] = {}
        self.airborne = dict.fromkeys(ROLES, False)
        self.landed = dict.fromkeys(ROLES, False)
        self.lost: dict[str, str] = {}
        self.problem: Abort | None = None
        self.abort: Abort | None = None
        self.plan_started: float | None = None
        self.plan_time = 0.0
        self._last_status = 0.0
        self.opened_ns = 0  # when the file opened: frames and poses queued before are not recorded

    # ------------------------------------------------------------------ the whole flight

    def run(self) -> RecordResult:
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
                self._start_streams()
                self._prepare()
                self._takeoff()
                self._approach()
                self._scripted()
                self.abort = Abort(COMPLETED, f"{self.config.duration_s:g} s of the plan flown")
            except _Abort as exc:
                self.abort = exc.abort
            except BaseException as exc:
                error = exc
                self.abort = Abort(FAILED, f"{type(exc).__name__}: {exc}")
                raise
        finally:
            try:
                self._land()
            finally:
                result = self._finish()
        if error is None and self.abort.reason == FAILED:
            log.warning("flight failed: %s", self.abort.detail)
        return result

    # ------------------------------------------------------------------ before flight

    def _preflight(self) -> None:
        self.phase = "preparing"
        setup = check(self.ports, self.config, self.control)
        self.calibration, self.T_body_camera = setup.calibration, setup.T_body_camera
        self.limits, self.script = setup.limits, setup.script
        self.exposure_name, self.environment = setup.exposure, setup.environment
        self.states = dict(setup.states)
        self.monitor = SafetyMonitor(self.limits, ROLES)

    def _open_recording(self) -> None:
        config = self.config
        extra = {
            "recorder": "cfkit record",
            "target_uri": config.target,
            "observer_uri": config.observer,
            "camera_uri": config.camera,
            "mocap_uri": config.mocap,
            "body_target": config.bodies["target"],
            "body_observer": config.bodies["observer"],
            "duration_s": f"{config.duration_s:g}",
            "setpoint_hz": f"{config.setpoint_hz:g}",
            "geofence": ",".join(f"{v:g}" for v in (*self.limits.geofence_min, *self.limits.geofence_max)),
            "sequence_index": "0",
        }
        metadata = SequenceMetadata(
            sequence_id=config.out.stem, exposure=self.exposure_name, led_mode=config.led_mode, seed=config.seed,
            simulated=config.is_simulated, calibration=self.calibration, T_body_camera=self.T_body_camera,
            environment=self.environment, created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
            extra=extra,
        )
        self.writer = RecordingWriter(config.out, metadata, fsync=config.fsync)
        self.writer.open()
        self.opened_ns = time.time_ns()
        self.recorder = SequenceRecorder(self.writer)
        self.recorder.camera_setup(self.calibration, self.T_body_camera, time.time_ns())
        self.notify("camera", self.calibration, self.T_body_camera)

    # ------------------------------------------------------------------ threads

    def _start_streams(self) -> None:
        self.streams = Streams(
            camera=self.ports.camera, mocap=self.ports.mocap, links=self.links, bodies=self.config.bodies,
            recorder=self.recorder, monitor=self.monitor, calibration=self.calibration,
            T_body_camera=self.T_body_camera, notify=self.notify, lost=self.lost, on_lost=self._mark_lost,
            on_problem=self._report, since_ns=self.opened_ns,
        )
        self.streams.start()

    def _report(self, abort: Abort) -> None:
        if self.problem is None:
            self.problem = abort

    # ------------------------------------------------------------------ watching the flight

    def _mark_lost(self, role: str, why: str) -> None:
        if role not in self.lost:
            self.lost[role] = why
            log.warning("lost the link to the %s: %s", role, why)

    def _poll(self, now: float) -> None:
        """Read both drones' states (and let the monitor judge them); link losses are noted."""
        for role in ROLES:
            if role in self.lost:
                continue
            try:
                state = self.links[role].state()
            except LinkLost as exc:
                self._mark_lost(role, exc.reason or "connection lost")
                continue
            except LinkTimeout:
                abort = self.monitor.state(role, None, now)
            else:
                self.states[role] = state
                abort = self.monitor.state(role, state.battery_v, now)
            if abort is not None:
                self._report(abort)

    def _check(self) -> None:
        """Everything that can end the flight, once per control cycle; raises `_Abort` with the reason."""
        now = time.monotonic()
        self._poll(now)
        self._status(now)
        if self.control.emergency:
            raise _Abort(Abort(EMERGENCY, "stopped the motors at once (second Ctrl-C)"))
        if self.control.stop_requested:
            raise _Abort(Abort(INTERRUPTED, self.control.why))
        if self.lost:
            role, why = next(iter(self.lost.items()))
            raise _Abort(Abort(LINK_LOST, f"{role}: {why}", role))
        if self.problem is not None:
            raise _Abort(self.problem)
        abort = self.monitor.check(now)
        if abort is not None:
            raise _Abort(abort)

    def _status(self, now: float, force: bool = False) -> None:
        if not force and now - self._last_status < STATUS_PERIOD_S:
            return
        self._last_status = now
        if self.on_status is None and self.notify.listener is None:
            return
        status = self.status(now)
        if self.on_status is not None:
            self.on_status(status)
        if self.notify.listener is not None:
            stamp = time.time_ns()
            self.notify("scalar", "camera/fps", status.fps, stamp)
            for role, drone in status.drones.items():
                self.notify("scalar", f"{role}/battery_v", drone.battery_v, stamp)
                self.notify("scalar", f"{role}/link_quality", drone.link_quality, stamp)

    def status(self, now: float | None = None) -> RecordStatus:
        """The live figures now."""
        now = time.monotonic() if now is None else now
        streams = self.streams
        drones = {}
        for role in ROLES:
            state = self.states.get(role)
            link = self.links[role]
            try:
                stats = link.stats()
                quality, latency, connected = stats.quality, stats.latency_ms, stats.connected
            except (CfkitError, RuntimeError):
                quality, latency, connected = float("nan"), float("nan"), False
            seen = streams.poses.get(role) if streams is not None else None
            drones[role] = DroneStatus(
                battery_v=state.battery_v if state else float("nan"), link_quality=quality, latency_ms=latency,
                connected=connected and role not in self.lost,
                position=tuple(float(v) for v in state.position) if state else (float("nan"),) * 3,
                tracked=seen is not None and now - seen[2] <= self.config.tracking_timeout_s,
            )
        try:
            dropped = self.ports.camera.dropped_frames
        except (CfkitError, RuntimeError):
            dropped = 0
        if streams is None:
            return RecordStatus(phase=self.phase, elapsed_s=now - self.started, plan_time_s=None,
                                duration_s=self.config.duration_s, frames=0, fps=0.0, dropped_frames=dropped,
                                drones=drones)
        return RecordStatus(
            phase=self.phase, elapsed_s=now - self.started,
            plan_time_s=self.plan_time if self.phase == "scripted" else None, duration_s=self.config.duration_s,
            frames=streams.frames, fps=streams.rate(streams.frame_times, now), dropped_frames=dropped,
            mocap_hz={role: streams.rate(times, now) for role, times in streams.pose_times.items()}, drones=drones,
            led_bitmask=streams.led_in_force, coverage_cells=float(streams.coverage_summary()["cells_covered"]),
            visible_frames=streams.visible, reason=str(self.abort) if self.abort is not None else None,
        )

    def _wait_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self._check()
            if done():
                return
            if time.monotonic() > deadline:
                raise _Abort(Abort(FAILED, f"{what} within {timeout_s:.1f} s"))
            self.control.wait(0.02)

    def _position(self, role: str) -> np.ndarray:
        state = self.states.get(role)
        return state.position if state is not None else np.full(3, np.nan)

    # ------------------------------------------------------------------ the flight's phases

    def _prepare(self) -> None:
        """Estimators reset from the motion capture and checked against it; the first LED command."""
        self._wait_until(lambda: all(role in self.streams.poses for role in ROLES), self.config.connect_timeout_s,
                         "the motion capture did not track both drones")
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="cfkit-record-reset") as pool:
            futures = {role: pool.submit(self._reset_estimator, role) for role in ROLES}
            self._wait_until(lambda: all(f.done() for f in futures.values()), 15.0, "the estimator reset did not end")
        for role, future in futures.items():
            error = future.exception()
            if isinstance(error, CfkitError):
                raise _Abort(Abort(FAILED, str(named(role, error)), role))
            if error is not None:
                raise error

        def agree() -> bool:
            return all(np.linalg.norm(self._position(role) - self.streams.poses[role][0]) < ESTIMATE_AGREES_M
                       for role in ROLES)

        try:
            self._wait_until(agree, 2.0, "")
        except _Abort as exc:
            if exc.abort.reason != FAILED:
                raise
            worst = max(ROLES, key=lambda r: float(np.linalg.norm(self._position(r) - self.streams.poses[r][0])))
            gap = float(np.linalg.norm(self._position(worst) - self.streams.poses[worst][0]))
            raise _Abort(Abort(FAILED, f"the {worst}'s estimate is {gap:.2f} m from its motion-capture pose after "
                                       f"the reset (wrong --bodies, or the motion capture's frame?)", worst)) from None
        # The LEDs in their first scheduled state before takeoff, so every frame has a known LED state.
        self.streams.led(self.script.schedule.events[0][1])
        self.streams.wait_led(1, 3.0)

    def _reset_estimator(self, role: str) -> None:
        """Kalman estimator (the one that takes external poses; a deck-less Crazyflie picks another by itself),
        the high-level commander on (a no-op on current firmware), then a reset from the motion-capture position."""
        link = self.links[role]
        position = self.streams.poses[role][0]
        settings = {"stabilizer.estimator": 2, "commander.enHighLevel": 1,
                    **{f"kalman.initial{axis}": float(v) for axis, v in zip("XYZ", position, strict=True)}}
        for name, value in settings.items():
            with contextlib.suppress(ConfigError):  # not every firmware has every one of them
                link.set_param(name, value)
        link.reset_estimator()

    def _takeoff(self) -> None:
        self.phase = "takeoff"
        starts = start_positions(self.script.plan)
        heights = {role: float(starts[role].position[2]) for role in ROLES}
        duration = max(MIN_MOVE_S, max(heights.values()) / self.config.takeoff_speed_m_s)
        self.monitor.arm(time.monotonic())
        began = time.monotonic()
        for role in ROLES:
            self.airborne[role] = True  # from the command on, whatever happens ends in a landing
            self._command(role, "TAKEOFF", lambda link, role=role: link.takeoff(heights[role], duration),
                          np.array([*self._position(role)[:2], heights[role]]), duration_s=duration)

        def up() -> bool:
            return (time.monotonic() - began >= duration
                    and all(abs(self._position(role)[2] - heights[role]) < AT_GOAL_M for role in ROLES))

        self._wait_until(up, duration + PHASE_MARGIN_S, "the drones did not reach their takeoff height")

    def _approach(self) -> None:
        self.phase = "approach"
        starts = start_positions(self.script.plan)
        floor = {role: self._position(role) for role in ROLES}
        stages = approach_stages(self.script.plan, floor) or [("observer",), ("target",)]
        for stage in stages:
            began = time.monotonic()
            duration = MIN_MOVE_S
            for role in stage:
                distance = float(np.linalg.norm(starts[role].position - self._position(role)))
                state = self.states.get(role)
                turn = abs(_wrap(starts[role].yaw - state.yaw)) if state is not None else np.pi
                duration = max(duration, distance / self.config.approach_speed_m_s, turn / YAW_RATE_RAD_S)
            for role in stage:
                goal = starts[role]
                self._command(role, "GO_TO", lambda link, goal=goal, d=duration: link.go_to(goal.position, goal.yaw, d),
                              goal.position, goal.yaw, duration)

            def there(stage=stage, began=began, duration=duration) -> bool:
                return (time.monotonic() - began >= duration
                        and all(np.linalg.norm(self._position(r) - starts[r].position) < AT_GOAL_M for r in stage))

            self._wait_until(there, duration + PHASE_MARGIN_S, f"the {' and '.join(stage)} did not reach the start")

    def _command(self, role: str, mode: str, send: Callable[[CrazyflieLink], None], position: np.ndarray,
                 yaw: float = 0.0, duration_s: float = 0.0) -> None:
        """Send a high-level command and record it; a dead link is noted (the next check lands the other)."""
        sent_ns = time.time_ns()
        try:
            send(self.links[role])
        except LinkLost as exc:
            self._mark_lost(role, exc.reason or str(exc))
            return
        self.recorder.command(role, mode, sent_ns, position=position, yaw=yaw, duration_s=duration_s)

    def _scripted(self) -> None:
        self.phase = "scripted"
        plan, schedule = self.script.plan, self.script.schedule
        period = 1.0 / self.config.setpoint_hz
        began = time.monotonic()
        self.plan_started = began
        previous = 0.0
        tick = 0
        while True:
            now = time.monotonic()
            t = now - began
            if t >= self.config.duration_s:
                self.plan_time = self.config.duration_s
                return
            self.plan_time = t
            self._check()
            sent_ns = time.time_ns()
            for role, setpoint in (("target", plan.target_setpoint(t)), ("observer", plan.observer_setpoint(t))):
                try:
                    self.links[role].send_position_setpoint(setpoint.position, setpoint.yaw)
                except LinkLost as exc:
                    self._mark_lost(role, exc.reason or str(exc))
                    continue
                # Only position and yaw go to the drone: record the velocity as not commanded.
                commanded = DroneSetpoint(setpoint.position, np.zeros(3), setpoint.yaw)
                self.recorder.setpoint(role, commanded, sent_ns)
                self.notify("setpoint", role, setpoint.position, sent_ns)
            for _, bitmask in schedule.switches_between(previous, t):
                self.streams.led(bitmask)
            previous = t
            tick += 1
            self.control.wait(began + tick * period - time.monotonic())

    # ------------------------------------------------------------------ the one way down

    def _land(self) -> None:
        """Land every drone that flew, whatever ended the flight (the only landing path)."""
        abort = self.abort or Abort(FAILED, "unknown")
        self.phase = "landing"
        if self.monitor is not None:
            self.monitor.disarm()
        flying = [role for role in ROLES if self.airborne[role] and role not in self.lost]
        if not flying:
            return
        log.info("landing (%s)", abort)
        if self.control.emergency or abort.reason == EMERGENCY:
            self._stop_motors(flying)
            return
        durations: dict[str, float] = {}
        for role in flying:
            durations.update(self._send_land(role))
        began = time.monotonic()
        longest = max(durations.values(), default=0.0)
        deadline = began + longest + self.config.land_timeout_s
        pending = set(durations)
        resent = False
        while pending:
            now = time.monotonic()
            self._poll(now)
            self._status(now)
            for role in list(pending):
                if role in self.lost:
                    pending.discard(role)
                elif now - began >= durations[role] + LAND_MARGIN_S and self._position(role)[2] < LANDED_M:
                    pending.discard(role)
                    self.landed[role] = True
            if not pending:
                break
            if self.control.emergency:
                self._stop_motors(sorted(pending))
                break
            if not resent and now > began + longest + 1.0:
                resent = True  # a landing command that did not take (lost on the way): once more
                for role in pending:
                    log.warning("the %s is still %.2f m up: landing again", role, self._position(role)[2])
                    self._send_land(role)
            if now > deadline:
                log.warning("the %s did not land within %.1f s: stopping the motors", " and ".join(sorted(pending)),
                            deadline - began)
                self._stop_motors(sorted(pending))
                break
            self.control.wait_emergency(0.02)

    def _send_land(self, role: str) -> dict[str, float]:
        link = self.links[role]
        height = float(self._position(role)[2])
        if not np.isfinite(height):
            seen = self.streams.poses.get(role) if self.streams is not None else None
            height = float(seen[0][2]) if seen is not None else 1.0
        duration = float(np.clip(height / self.config.land_speed_m_s, MIN_MOVE_S, 8.0))
        try:
            link.send_notify_setpoint_stop()  # hand control back from the setpoint stream to the high-level commander
        except LinkLost as exc:
            self._mark_lost(role, exc.reason or str(exc))
            return {}
        position = self._position(role).copy()
        position[2] = 0.0
        self._command(role, "LAND", lambda link: link.land(duration), position, duration_s=duration)
        return {} if role in self.lost else {role: duration}

    def _stop_motors(self, roles: list[str]) -> None:
        for role in roles:
            # After notify-setpoint-stop the high-level commander has the priority, so its stop reaches the motors.
            self._command(role, "STOP", lambda link: (link.send_notify_setpoint_stop(), link.stop()),
                          self._position(role))

    # ------------------------------------------------------------------ closing

    def _close_ports(self) -> None:
        for port in reversed(self.opened):
            try:
                port.close()
            except Exception:  # closing must reach every port; a failing close is logged, not fatal
                log.exception("could not close %s", getattr(port, "uri", port))
        self.opened = []

    def _finish(self) -> RecordResult:
        self.phase = "done"
        self._status(time.monotonic(), force=True)  # the last figures, while the links are still up
        if self.streams is not None:
            self.streams.stop()
        self._close_ports()
        abort = self.abort or Abort(FAILED, "unknown")
        try:
            dropped = self.ports.camera.dropped_frames
        except (CfkitError, RuntimeError):
            dropped = 0
        scripted = self.plan_time if self.plan_started is not None else 0.0
        streams = self.streams
        summary = streams.coverage_summary() if streams is not None else {}
        frames = streams.frames if streams is not None else 0
        clean = False
        png = None
        if self.writer is not None:
            try:
                self.writer.add_metadata(FLIGHT_METADATA, {
                    "reason": abort.reason, "detail": abort.detail, "frames": str(frames),
                    "dropped_frames": str(dropped), "scripted_s": f"{scripted:.3f}",
                    "landed_target": str(self.landed["target"]).lower(),
                    "landed_observer": str(self.landed["observer"]).lower(),
                    "led_errors": str(streams.led_errors if streams is not None else 0),
                    "links_lost": ",".join(sorted(self.lost)),
                })
            except (OutputError, RuntimeError) as exc:
                log.error("could not write the flight summary: %s", exc)
            self.writer.close()
            clean = self.writer.failed is None
            if self.config.coverage_png and streams is not None and frames:
                png = self.config.out.with_suffix(".coverage.png")
                try:
                    streams.coverage.save_png(png, f"{self.config.out.stem}: {self.environment or 'lab'}, exposure "
                                                f"{self.exposure_name}, LEDs {self.config.led_mode}")
                except OSError as exc:
                    log.warning("could not write %s: %s", png, exc)
                    png = None
        return RecordResult(
            path=self.config.out if self.writer is not None else None, reason=abort.reason, detail=abort.detail,
            frames=frames, dropped_frames=dropped, scripted_s=scripted, landed=dict(self.landed),
            coverage=summary, coverage_png=png, clean=clean,
        )


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)
