"""What every two-drone flight shares: links, threads, safety, one landing path, the file (`cfkit record`,
`cfkit fly-track`).

`TwoDroneFlight.run()` is the whole of a flight:

1. `connect` every link (target, observer, camera, motion capture), each with its deadline;
2. `_preflight()` (the subclass's checks: nothing flies and nothing is written before they pass);
3. opens the MCAP file (`_metadata()`), which is valid whatever happens from here;
4. `_fly()` (the subclass's phases, built from `_start_streams`, `_prepare`, `_takeoff`, `_approach` and its
   own main phase, all of which call `_check()` at least once per control cycle);
5. `_land()`: the one landing path for every reason (the end of the flight, Ctrl-C, a link lost, a low
   battery, lost tracking, a geofence breach, the camera gone, an error, or a reason of the subclass);
6. `_finish()`: the last figures, the threads stopped, the links closed (after landing: cflib's close sends a
   stop setpoint), the `cfkit.flight` metadata record and the file finished.

A phase ends the flight by raising `AbortFlight(Abort(reason, detail))`; `_check()` raises it for every
safety reason. Subclasses add their reasons through `_check_more()`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from cfkit.angles import wrap_angle
from cfkit.errors import CfkitError, ConfigError, LinkLost, LinkTimeout, OutputError, OutputExists
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import CameraFrame, CrazyflieLink, DroneState
from cfkit.io.recording import RecordingWriter, SequenceMetadata
from cfkit.record.config import ROLES, FlightConfig
from cfkit.record.control import RecordControl
from cfkit.record.preflight import RecordPorts, connect, named
from cfkit.record.safety import EMERGENCY, FAILED, INTERRUPTED, LINK_LOST, Abort, SafetyLimits, SafetyMonitor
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


class AbortFlight(Exception):
    """Raised inside a flight's phases to end it (and land) for `abort`'s reason."""

    def __init__(self, abort: Abort):
        super().__init__(str(abort))
        self.abort = abort


def check_output(path: Path) -> None:
    """Refuse an output file that exists or cannot be written, before anything connects.

    Raises:
        OutputExists: the file exists.
        OutputError: its directory is missing or not writable.
    """
    if path.exists():
        raise OutputExists(path, "recordings are never overwritten; choose another --out")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(path, f"directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(path, "permission denied")


class TwoDroneFlight:
    """One flight of a target and an observer: its links, threads and state machine (`run` is the whole of it).

    Subclasses implement `_preflight` and `_fly`, and may extend `_metadata`, `_check_more`, `_before_land`,
    `_flight_summary` and `_frame_sink`.

    Args:
        config: the links, limits and output.
        ports: the links, built but not opened; `camera` may be None where the flight needs none.
        listener: gets every frame, pose, LED command and setpoint as it is recorded.
        on_status: gets live figures a few times a second.
        control: stops the flight from another thread (Ctrl-C).
    """

    recorder_name = "cfkit"  # the `recorder` metadata value
    main_phase = "scripted"  # the phase whose time `status().plan_time_s` reports

    def __init__(self, config: FlightConfig, ports: RecordPorts, listener: RecordListener | None,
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
        self.duration_s = 0.0  # length of the main phase, for the status
        self._last_status = 0.0
        self.opened_ns = 0  # when the file opened: frames and poses queued before are not recorded

    # ------------------------------------------------------------------ the whole flight

    def run(self) -> None:
        """Connect, check, open the file, fly, land, finish (then build the result from the attributes)."""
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
                self._fly()
            except AbortFlight as exc:
                self.abort = exc.abort
            except BaseException as exc:
                error = exc
                self.abort = Abort(FAILED, f"{type(exc).__name__}: {exc}")
                raise
        finally:
            try:
                self._land()
            finally:
                self._finish()
        if error is None and self.abort.reason == FAILED:
            log.warning("flight failed: %s", self.abort.detail)

    # ------------------------------------------------------------------ for the subclass

    def _preflight(self) -> None:
        """Checks before flight; sets `calibration`, `T_body_camera`, `limits`, `monitor`, `states`, ..."""
        raise NotImplementedError

    def _metadata(self) -> SequenceMetadata:
        """The `cfkit.sequence` record of the file (from the config's `duration_s`, `led_mode` and `seed`)."""
        config = self.config
        extra = {**self.base_extra(), "duration_s": f"{config.duration_s:g}", "sequence_index": "0"}
        return SequenceMetadata(
            sequence_id=config.out.stem, exposure=self.exposure_name, led_mode=config.led_mode, seed=config.seed,
            simulated=config.is_simulated, calibration=self.calibration, T_body_camera=self.T_body_camera,
            environment=self.environment, created_utc=self.created_utc(), extra=extra,
        )

    def _fly(self) -> None:
        """Every phase from the threads' start to the end of the main phase (returning = completed)."""
        raise NotImplementedError

    def _check_more(self, now: float) -> None:
        """The subclass's own reasons to land, once per control cycle (raise `AbortFlight`)."""

    def _before_land(self, role: str) -> None:
        """Called before a drone's landing command (e.g. to hand the commander back from an onboard app)."""

    def _flight_summary(self) -> dict[str, str]:
        """More values for the `cfkit.flight` metadata record."""
        return {}

    def _frame_sink(self) -> Callable[[CameraFrame], None] | None:
        """Gets every camera frame after it was recorded (from the camera thread), or None."""
        return None

    def base_extra(self) -> dict[str, str]:
        """The metadata every flight records about its links and limits."""
        config = self.config
        fence = (*self.limits.geofence_min, *self.limits.geofence_max) if self.limits is not None else ()
        return {
            "recorder": self.recorder_name,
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
        self.opened_ns = time.time_ns()
        self.recorder = SequenceRecorder(self.writer)
        self.recorder.camera_setup(self.calibration, self.T_body_camera, time.time_ns())
        self.notify("camera", self.calibration, self.T_body_camera)

    def _start_streams(self) -> None:
        self.streams = Streams(
            camera=self.ports.camera, mocap=self.ports.mocap, links=self.links, bodies=self.config.bodies,
            recorder=self.recorder, monitor=self.monitor, calibration=self.calibration,
            T_body_camera=self.T_body_camera, notify=self.notify, lost=self.lost, on_lost=self._mark_lost,
            on_problem=self._report, since_ns=self.opened_ns, on_frame=self._frame_sink(),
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
        """Everything that can end the flight, once per control cycle; raises `AbortFlight` with the reason."""
        now = time.monotonic()
        self._poll(now)
        self._status(now)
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
        self._check_more(now)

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

    def _dropped_frames(self) -> int:
        if self.ports.camera is None:
            return 0
        try:
            return self.ports.camera.dropped_frames
        except (CfkitError, RuntimeError):
            return 0

    def status(self, now: float | None = None) -> RecordStatus:
        """The live figures now."""
        now = time.monotonic() if now is None else now
        return RecordStatus(**self._status_fields(now))

    def _status_fields(self, now: float) -> dict:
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
        dropped = self._dropped_frames()
        if streams is None:
            return {"phase": self.phase, "elapsed_s": now - self.started, "plan_time_s": None,
                    "duration_s": self.duration_s, "frames": 0, "fps": 0.0, "dropped_frames": dropped,
                    "drones": drones}
        return {
            "phase": self.phase, "elapsed_s": now - self.started,
            "plan_time_s": self.plan_time if self.phase == self.main_phase else None, "duration_s": self.duration_s,
            "frames": streams.frames, "fps": streams.rate(streams.frame_times, now), "dropped_frames": dropped,
            "mocap_hz": {role: streams.rate(times, now) for role, times in streams.pose_times.items()},
            "drones": drones, "led_bitmask": streams.led_in_force,
            "coverage_cells": float(streams.coverage_summary()["cells_covered"]), "visible_frames": streams.visible,
            "reason": str(self.abort) if self.abort is not None else None,
        }

    def _wait_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self._check()
            if done():
                return
            if time.monotonic() > deadline:
                raise AbortFlight(Abort(FAILED, f"{what} within {timeout_s:.1f} s"))
            self.control.wait(0.02)

    def _position(self, role: str) -> np.ndarray:
        state = self.states.get(role)
        return state.position if state is not None else np.full(3, np.nan)

    # ------------------------------------------------------------------ the common phases

    def _prepare(self, first_led: int | None) -> None:
        """Estimators reset from the motion capture and checked against it; the first LED command."""
        self._wait_until(lambda: all(role in self.streams.poses for role in ROLES), self.config.connect_timeout_s,
                         "the motion capture did not track both drones")
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="cfkit-flight-reset") as pool:
            futures = {role: pool.submit(self._reset_estimator, role) for role in ROLES}
            self._wait_until(lambda: all(f.done() for f in futures.values()), 15.0, "the estimator reset did not end")
        for role, future in futures.items():
            error = future.exception()
            if isinstance(error, CfkitError):
                raise AbortFlight(Abort(FAILED, str(named(role, error)), role))
            if error is not None:
                raise error

        def agree() -> bool:
            return all(np.linalg.norm(self._position(role) - self.streams.poses[role][0]) < ESTIMATE_AGREES_M
                       for role in ROLES)

        try:
            self._wait_until(agree, 2.0, "")
        except AbortFlight as exc:
            if exc.abort.reason != FAILED:
                raise
            worst = max(ROLES, key=lambda r: float(np.linalg.norm(self._position(r) - self.streams.poses[r][0])))
            gap = float(np.linalg.norm(self._position(worst) - self.streams.poses[worst][0]))
            raise AbortFlight(Abort(FAILED, f"the {worst}'s estimate is {gap:.2f} m from its motion-capture pose "
                                            "after the reset (wrong --bodies, or the motion capture's frame?)",
                                    worst)) from None
        if first_led is not None:
            # The LEDs in their first state before takeoff, so every frame has a known LED state.
            self.streams.led(first_led)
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

    def _takeoff(self, heights: dict[str, float]) -> None:
        """High-level takeoff of both drones to their heights (m), at `takeoff_speed_m_s`."""
        self.phase = "takeoff"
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

    def _approach(self, goals: dict[str, tuple[np.ndarray, float]], stages: list[tuple[str, ...]]) -> None:
        """High-level moves of the drones to their goals (position m, yaw rad), stage by stage."""
        self.phase = "approach"
        for stage in stages:
            began = time.monotonic()
            duration = MIN_MOVE_S
            for role in stage:
                position, yaw = goals[role]
                distance = float(np.linalg.norm(position - self._position(role)))
                state = self.states.get(role)
                turn = abs(wrap_angle(yaw - state.yaw)) if state is not None else np.pi
                duration = max(duration, distance / self.config.approach_speed_m_s, turn / YAW_RATE_RAD_S)
            for role in stage:
                position, yaw = goals[role]
                self._command(role, "GO_TO", lambda link, p=position, y=yaw, d=duration: link.go_to(p, y, d),
                              position, yaw, duration)

            def there(stage=stage, began=began, duration=duration) -> bool:
                return (time.monotonic() - began >= duration
                        and all(np.linalg.norm(self._position(r) - goals[r][0]) < AT_GOAL_M for r in stage))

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
            self._before_land(role)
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

    def _finish(self) -> None:
        """The last figures, threads and links closed, the `cfkit.flight` record, the file finished."""
        self.phase = "done"
        self._status(time.monotonic(), force=True)  # the last figures, while the links are still up
        if self.streams is not None:
            self.streams.stop()
        self._close_ports()
        abort = self.abort or Abort(FAILED, "unknown")
        self.dropped = self._dropped_frames()
        self.scripted_s = self.plan_time if self.plan_started is not None else 0.0
        self.frames = self.streams.frames if self.streams is not None else 0
        self.clean = False
        if self.writer is None:
            return
        try:
            self.writer.add_metadata(FLIGHT_METADATA, {
                "reason": abort.reason, "detail": abort.detail, "frames": str(self.frames),
                "dropped_frames": str(self.dropped), "scripted_s": f"{self.scripted_s:.3f}",
                "landed_target": str(self.landed["target"]).lower(),
                "landed_observer": str(self.landed["observer"]).lower(),
                "led_errors": str(self.streams.led_errors if self.streams is not None else 0),
                "links_lost": ",".join(sorted(self.lost)),
                **self._flight_summary(),
            })
        except (OutputError, RuntimeError) as exc:
            log.error("could not write the flight summary: %s", exc)
        self.writer.close()
        self.clean = self.writer.failed is None
