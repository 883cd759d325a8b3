"""The tracking flight as a `Mission` on the two-drone platform (`cfkit.flight`): `TrackMission`.

Its checks before flight plan the experiment in the room and load the network (ground) or find the servo app
(onboard); its flight takes off, moves both drones to their starts, engages the observer's driver (the ground
loop, `cfkit.track.ground`, or the onboard app, `cfkit.track.onboard`), and streams the target's trajectory
at `setpoint_hz` while recording the observer's error against its ideal position on the plane.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from cfkit.errors import ConfigError, LinkLost
from cfkit.flight.flight import Flight
from cfkit.flight.led_schedule import LedSchedule, make_schedule
from cfkit.flight.mission import Preflight
from cfkit.flight.moves import approach, prepare, takeoff
from cfkit.flight.preflight import check_drones, check_surroundings, environment_of, set_exposure
from cfkit.flight.safety import COMPLETED, FAILED, MIN_SEPARATION_M, Abort, plan_approach
from cfkit.flight.session import DroneSetpoint
from cfkit.io import recording as rec
from cfkit.io.ports import CameraFrame
from cfkit.track.config import TrackConfig
from cfkit.track.ground import GroundLoop
from cfkit.track.inference import FramePredictor, held_out_residuals, make_predictor
from cfkit.track.onboard import APP_PARAM, OnboardApp
from cfkit.track.plan import TrackPlan, plan_track
from cfkit.track.report import TRACK_METADATA
from cfkit.track.result import TrackResult, TrackStatus
from cfkit.track.servo import Mode, ServoParams
from cfkit.track.tracker import noise_from_residuals
from cfkit.track.trajectories import CameraGeometry


class ObserverDriver(Protocol):
    """What steers the observer during the tracking: `GroundLoop` or `OnboardApp`.

    Attributes:
        servo_mode: the controller's state (None before it is engaged).
        predictions: predictions made or received so far.
        confident: of which at least `min_confidence`.
        latencies_ms: capture -> setpoint latencies measured on the ground, ms.
        skipped_frames: frames the ground network had no time for.
    """

    servo_mode: Mode | None
    predictions: int
    confident: int
    latencies_ms: list[float]
    skipped_frames: int

    def frame_sink(self) -> Callable[[CameraFrame], None] | None:
        """What gets each recorded frame on the camera thread, if the driver needs frames."""
        ...

    def start(self) -> None:
        """Engage, where the observer is (the start of the settling)."""
        ...

    def wait(self, timeout_s: float) -> None:
        """Wait up to `timeout_s` for the next control tick, doing the driver's work meanwhile."""
        ...

    def tick(self) -> None:
        """One control tick (raise `AbortFlight` to end the flight)."""
        ...

    def stop(self) -> None:
        """Stop what runs on the ground."""
        ...

    def before_land(self, role: str) -> None:
        """Hand the drone's commander back before its landing command."""
        ...


class TrackMission:
    """One tracking flight: the plan's takeoff and approach, the servo engaged, the trajectory flown.

    Args:
        config: the flight.
        predictor: ground mode: the network (default: `make_predictor` from `config.model`, at the checks).
        show: ground mode: hand every prediction to the flight's listener (a `TrackListener`).
        console: onboard mode: the open serial port on the GAP8's UART, recorded during the flight.
    """

    name = "cfkit fly-track"
    main_phase = "tracking"

    def __init__(self, config: TrackConfig, predictor: FramePredictor | None = None, show: bool = False,
                 console=None):
        self.config = config
        self.console = console
        self.duration_s = config.duration_s
        self.led_mode = config.led_mode
        self.seed = config.seed
        self.predictor = predictor
        self.show = show
        self.plan: TrackPlan | None = None
        self.stages: list[tuple[str, ...]] = []
        self.schedule: LedSchedule | None = None
        self.params: ServoParams | None = None
        self.noise_source = "default"  # of the tracker's measurement noise: default, run (residuals) or given
        self.driver: ObserverDriver | None = None
        self.errors: list[tuple[float, float]] = []  # (trajectory time s, error m)
        self.mode_time: dict[str, float] = {}
        self.last_error = float("nan")
        self.trajectory_started: float | None = None

    # ------------------------------------------------------------------ before flight

    def preflight(self, flight: Flight) -> Preflight:
        """The platform's checks, the experiment planned in the room, the network loaded or the app found."""
        config, ports = self.config, flight.ports
        seen = check_surroundings(ports, config, flight.control)
        states = check_drones(ports, seen, config, MIN_SEPARATION_M)
        c, poses, limits = seen.calibration, seen.poses, seen.limits
        noise = None
        if config.tracker == "kalman" and config.servo is None and config.model is not None:
            residuals = held_out_residuals(config.model, (c.height, c.width))
            noise = None if residuals is None else noise_from_residuals(residuals)
        self.noise_source = "given" if config.servo is not None else "default" if noise is None else "run"
        self.params = config.servo_params(c.fx, c.fy, c.cx, c.cy, noise)
        camera = CameraGeometry(c, seen.T_body_camera, (self.params.target_u_px, self.params.target_v_px))
        self.plan = plan = plan_track(limits.geofence_min, limits.geofence_max, poses, camera, config.trajectory,
                                      config.duration_s, config.distance_m, config.height_m, config.amplitude_y_m,
                                      config.amplitude_z_m, config.period_s, config.step_s, config.margin_m)
        lifted = {"observer": np.array([*poses["observer"][:2], plan.plane.origin[2]]),
                  "target": np.array([*poses["target"][:2], plan.target_start[2]])}
        stages = plan_approach(lifted, {"observer": plan.plane.origin, "target": plan.target_start},
                               MIN_SEPARATION_M)
        if stages is None:
            raise ConfigError("the drones' moves from takeoff to their starts would bring them closer than "
                              f"{MIN_SEPARATION_M:g} m; place them elsewhere")
        self.stages = stages
        self.schedule = make_schedule(config.led_mode, config.settle_s + config.duration_s,
                                      np.random.default_rng([config.seed, 7]))
        exposure = set_exposure(ports.observer, config.exposure) if ports.camera is not None else "unknown"
        environment = environment_of(config, ports.mocap)
        if config.mode == "ground":
            if self.predictor is None:
                self.predictor = make_predictor(config.model, (c.height, c.width), config.int8, config.blob)
            # The first call is slow (allocation, torch's lazy initialisation): not in flight.
            self.predictor(np.zeros((c.height, c.width), np.uint8))
            self.driver = GroundLoop(flight, self.predictor, self.params, plan.plane.yaw_rad, self.show)
        else:
            try:
                ports.observer.get_param(APP_PARAM)
            except ConfigError:
                raise ConfigError(f"the observer at {config.observer} has no {APP_PARAM} parameter: flash the "
                                  "cfkit servo app (firmware_app/stm32, docs/deploy.md), or start the simulator "
                                  "with --onboard-model") from None
            self.driver = OnboardApp(flight, self.params, plan.plane.yaw_rad, config.servo_log_ms, self.console)
        return Preflight(c, seen.T_body_camera, limits, states, exposure, environment,
                         {TRACK_METADATA: self._metadata()})

    def _metadata(self) -> dict[str, str]:
        config, p = self.config, self.params
        model = self.predictor.name if self.predictor is not None else "onboard"
        return {
            **self.plan.to_metadata(), "mode": config.mode, "model": str(config.model or ""), "network": model,
            "blob": str(config.blob or ""), "setpoint_hz": f"{config.setpoint_hz:g}",
            "settle_s": f"{config.settle_s:g}", "time_constant_s": f"{config.time_constant_s:g}",
            "k_lateral": f"{p.k_lateral_mps_per_px:.6g}", "k_vertical": f"{p.k_vertical_mps_per_px:.6g}",
            "max_speed_mps": f"{p.max_speed_mps:g}", "min_confidence": f"{p.min_confidence:g}",
            "hover_after_s": f"{p.hover_after_s:g}", "land_after_s": f"{p.land_after_s:g}",
            "tracker": "kalman" if p.tracker else "none", **({
                "track_meas_noise_px": f"{p.track.meas_noise_px:g}", "track_meas_noise_from": self.noise_source,
                "track_accel_psd_px2_per_s3": f"{p.track.accel_psd_px2_per_s3:g}",
                "track_gate_chi2": f"{p.track.gate_chi2:g}", "track_max_misses": str(p.track.max_misses),
                "track_confirm_frames": str(p.track.confirm_frames)} if p.tracker else {}),
        }

    # ------------------------------------------------------------------ the flight

    def fly(self, flight: Flight) -> Abort:
        """Threads, estimators, takeoff, the approach to the starts, then the settling and the trajectory."""
        plan = self.plan
        flight.start_streams(on_frame=self.driver.frame_sink())
        prepare(flight, self.schedule.events[0][1])
        takeoff(flight, {"observer": float(plan.plane.origin[2]), "target": float(plan.target_start[2])})
        approach(flight, {"observer": (plan.plane.origin, plan.plane.yaw_rad),
                          "target": (plan.target_start, plan.target_yaw_rad)}, self.stages)
        try:
            self._track(flight)
        finally:
            self.driver.stop()
        return Abort(COMPLETED, f"{self.config.duration_s:g} s of the {plan.trajectory.name} trajectory tracked")

    def _track(self, flight: Flight) -> None:
        config, driver = self.config, self.driver
        flight.phase = "settling"
        driver.start()
        period = 1.0 / config.setpoint_hz
        began = flight.clock.monotonic()
        start = began + config.settle_s
        tick = 0
        previous_led = 0.0
        last_tick = began
        while True:
            now = flight.clock.monotonic()
            if now >= start and self.trajectory_started is None:
                self.trajectory_started = flight.plan_started = start
                flight.phase = "tracking"
            t = now - start
            if t >= config.duration_s:
                flight.plan_time = config.duration_s
                return
            flight.plan_time = max(0.0, t)
            flight.check()
            due = began + tick * period
            driver.wait(max(0.0, due - flight.clock.monotonic()))
            now = flight.clock.monotonic()
            if now < due:
                continue
            tick += 1
            t = now - start
            if driver.servo_mode is not None and t >= 0:
                name = driver.servo_mode.name
                self.mode_time[name] = self.mode_time.get(name, 0.0) + (now - last_tick)
            last_tick = now
            self._target_setpoint(flight, max(0.0, t))
            for _, bitmask in self.schedule.switches_between(previous_led, t + config.settle_s):
                flight.streams.led(bitmask)
            previous_led = t + config.settle_s
            driver.tick()
            self._tracking_error(flight, t)

    def _target_setpoint(self, flight: Flight, t: float) -> None:
        position = self.plan.target_position(t)
        sent_ns = flight.clock.time_ns()
        try:
            flight.links["target"].send_position_setpoint(position, self.plan.target_yaw_rad)
        except LinkLost as exc:
            flight.mark_lost("target", exc.reason or str(exc))
            return
        flight.recorder.setpoint("target", DroneSetpoint(position, np.zeros(3), self.plan.target_yaw_rad), sent_ns)
        flight.notify("setpoint", "target", position, sent_ns)

    def _tracking_error(self, flight: Flight, t: float) -> None:
        """The observer against its ideal position, from the latest motion-capture poses."""
        poses = flight.streams.poses
        if "observer" not in poses or "target" not in poses:
            return
        target, observer = np.asarray(poses["target"][0], float), np.asarray(poses["observer"][0], float)
        plane = self.plan.plane
        ideal = self.plan.ideal(target)
        measured_yz, ideal_yz = plane.coords(observer), plane.coords(ideal)
        stamp = flight.clock.time_ns()
        flight.recorder.writer.write(rec.TOPIC_TRACKING_ERROR, rec.tracking_error_message(
            stamp, t, target, observer, ideal, measured_yz, ideal_yz, float(plane.off_plane(observer))), stamp, stamp)
        error = float(np.hypot(*(measured_yz - ideal_yz)))
        self.last_error = error
        if t >= 0:
            self.errors.append((t, error))
        flight.notify("setpoint", "observer", ideal, stamp)  # the viewer draws the ideal against the pose
        flight.notify("scalar", "track/error_m", error, stamp)

    def before_land(self, flight: Flight, role: str) -> None:
        """The driver hands the observer back (onboard: the app disengaged)."""
        if self.driver is not None:
            self.driver.before_land(role)

    # ------------------------------------------------------------------ figures

    def status(self, flight: Flight, fields: dict) -> TrackStatus:
        """The platform's figures and the tracking's."""
        driver = self.driver
        errors = [e for _, e in self.errors]
        latencies = driver.latencies_ms if driver is not None else []
        servo_mode = driver.servo_mode if driver is not None else None
        return TrackStatus(
            **fields, mode=self.config.mode, servo_mode=servo_mode.name if servo_mode is not None else None,
            error_m=self.last_error, mean_error_m=float(np.mean(errors)) if errors else float("nan"),
            latency_ms=float(np.median(latencies)) if latencies else float("nan"),
            predictions=driver.predictions if driver is not None else 0,
            confident=driver.confident if driver is not None else 0,
        )

    def summary(self, flight: Flight) -> dict[str, str]:
        """The tracking's figures for the `cfkit.flight` record."""
        driver = self.driver
        errors = np.array([e for _, e in self.errors])
        summary = {"tracked_s": f"{flight.plan_time:.3f}", "error_samples": str(len(errors)),
                   "predictions": str(driver.predictions), "confident": str(driver.confident),
                   "skipped_frames": str(driver.skipped_frames)}
        if len(errors):
            summary.update(error_mean_m=f"{errors.mean():.5f}", error_std_m=f"{errors.std():.5f}")
        if driver.latencies_ms:
            summary.update(latency_median_ms=f"{np.median(driver.latencies_ms):.3f}",
                           latency_p95_ms=f"{np.percentile(driver.latencies_ms, 95):.3f}")
        return summary

    def result(self, flight: Flight) -> TrackResult:
        """How it went (after `flight.run()`)."""
        abort = flight.abort or Abort(FAILED, "unknown")
        driver = self.driver
        errors = np.array([e for _, e in self.errors])
        return TrackResult(
            path=self.config.out if flight.writer is not None else None, reason=abort.reason, detail=abort.detail,
            frames=flight.frames, dropped_frames=flight.dropped, tracked_s=flight.scripted_s,
            landed=dict(flight.landed), clean=flight.clean,
            error_mean_m=float(errors.mean()) if len(errors) else float("nan"),
            error_std_m=float(errors.std()) if len(errors) else float("nan"), error_samples=len(errors),
            latencies_ms=list(driver.latencies_ms) if driver is not None else [],
            predictions=driver.predictions if driver is not None else 0,
            confident=driver.confident if driver is not None else 0, servo_time_s=dict(self.mode_time),
        )
