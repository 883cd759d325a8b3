"""`cfkit fly-track`: the paper's in-field experiment (section V-E) as one flight.

The target flies a scripted trajectory on a vertical plane; the observer, using the network's position
estimates as feedback, moves on its own plane (orthogonal to its camera axis, at constant yaw) to keep the
target centred. Built on the shared flight machinery of `cfkit record` (`cfkit.record.flight`): the same
connects and checks, threads (camera, motion capture fed to the estimators, LEDs), safety monitor, Ctrl-C
handling, live status, recording contract and one landing path.

What `fly_track(config)` does, in order:

1. Connects every link (target, observer, camera, motion capture; onboard mode may go without a camera).
2. Checks before flight as `cfkit record` does (frames of the calibration's size, both bodies tracked, both
   drones on the floor inside the geofence, unlocked, charged, apart), plans the experiment in the room
   (`cfkit.track.plan`), loads the network (ground mode) or finds the servo app's parameters (onboard).
3. Opens the file, starts the threads, resets the estimators from the motion capture.
4. Takes off both drones and moves them to their starts: the observer on its plane at the plan's yaw, the
   target `distance_m` ahead of its camera, on the servo's target pixel.
5. Engages the servo (`settle_s` with the target still), then streams the target's trajectory at
   `setpoint_hz` for `duration_s`.
   - ground: camera frames -> the network (float or int8 reference) on a worker thread -> the servo
     controller (`cfkit.track.servo`) -> the observer's setpoints over cflib at once; every frame's capture
     -> setpoint-sent latency is recorded; the controller is also updated at `setpoint_hz` between frames
     (hover after 750 ms without a confident detection);
   - onboard: `cfkservo.*` parameters set and `cfkservo.enable = 1`; the observer's own apps detect and
     steer; its `cfkservo` logs are recorded as the controller state and the predictions.
6. Lands both through the one landing path: at the end, on Ctrl-C, link loss, low battery, lost tracking, a
   geofence breach, the camera gone, or when the servo gives up on a target it lost (`target lost`).

Besides the recording contract, the file holds `/observer/prediction`, `/observer/servo` and `/track/error`
(the observer against its ideal position on the plane, at `setpoint_hz`), and the `cfkit.track` metadata
(the plan, the mode, the network, the controller's parameters, and at the end the figures).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cfkit.angles import wrap_angle
from cfkit.errors import CfkitError, ConfigError, LinkLost, LinkTimeout
from cfkit.geometry.frames import camera_extrinsics
from cfkit.io import recording as rec
from cfkit.io.ports import CameraFrame
from cfkit.record.config import ROLES
from cfkit.record.control import RecordControl, handle_interrupts
from cfkit.record.flight import AbortFlight, TwoDroneFlight, check_output
from cfkit.record.led_schedule import LedSchedule, make_schedule
from cfkit.record.plan import DroneSetpoint
from cfkit.record.preflight import (
    RecordPorts,
    check_camera,
    check_drone,
    first_poses,
    flight_limits,
    load_calibration,
    make_ports,
    set_exposure,
)
from cfkit.record.safety import COMPLETED, FAILED, TARGET_LOST, Abort, SafetyMonitor, plan_approach
from cfkit.record.status import RecordListener, RecordStatus
from cfkit.track.config import TrackConfig
from cfkit.track.inference import FramePrediction, FramePredictor, make_predictor
from cfkit.track.plan import TrackPlan, plan_track
from cfkit.track.servo import Mode, ObserverState, Prediction, ServoController, ServoParams, Setpoint, SetpointKind
from cfkit.track.trajectories import CameraGeometry

log = logging.getLogger(__name__)

TRACK_METADATA = "cfkit.track"
MIN_SEPARATION_M = 0.22  # the drones never come closer than this on the way to their starts (as cfkit record)
YAW_GAIN_PER_S = 1.0  # ground mode: yaw rate = this x yaw error (velocity setpoints carry a rate, not a yaw)
MAX_YAW_RATE_RAD_S = 0.5
APP_PARAM = "cfkservo.enable"
# The STM32 app's logs (`firmware_app/stm32/src/cfk_servo_app.c`), in two blocks of at most 26 bytes.
SERVO_LOG_A = (("cfkservo.mode", "uint8_t"), ("cfkservo.erru", "float"), ("cfkservo.errv", "float"),
               ("cfkservo.conf", "float"), ("cfkservo.led", "float"), ("cfkservo.frames", "uint32_t"))
SERVO_LOG_B = (("cfkservo.vx", "float"), ("cfkservo.vy", "float"), ("cfkservo.vz", "float"),
               ("cfkservo.age", "uint32_t"))


@dataclass(frozen=True)
class TrackStatus(RecordStatus):
    """`RecordStatus` plus the tracking figures.

    Attributes:
        mode: `ground` or `onboard`.
        servo_mode: the controller's state (`TRACK`, `HOVER`, ...; None before it is engaged).
        error_m: the latest position error on the plane, m (NaN before the tracking).
        mean_error_m: mean of the errors over the trajectory so far, m.
        latency_ms: median capture -> setpoint latency so far (ground mode), ms.
        predictions: predictions so far.
        confident: of which at least `min_confidence`.
    """

    mode: str = "ground"
    servo_mode: str | None = None
    error_m: float = float("nan")
    mean_error_m: float = float("nan")
    latency_ms: float = float("nan")
    predictions: int = 0
    confident: int = 0


@dataclass(frozen=True)
class TrackResult:
    """How a tracking flight went.

    Attributes:
        path: the MCAP file (None when nothing was written: a link or a check failed first).
        reason: why it ended (`cfkit.record.safety.REASONS`; `completed` when the trajectory ran to its end).
        detail: one line about it.
        frames: camera frames recorded.
        dropped_frames: frames the camera lost.
        tracked_s: seconds of the trajectory flown.
        landed: role -> landed under control.
        clean: the file was finished.
        error_mean_m: mean position error on the plane over the trajectory, m (NaN without samples).
        error_std_m: its standard deviation, m.
        error_samples: how many error samples.
        latencies_ms: every capture -> setpoint latency of the ground loop, ms (empty onboard).
        predictions: predictions made (ground) or received (onboard).
        confident: of which confident.
        servo_time_s: servo mode name -> seconds spent in it during the trajectory.
    """

    path: Path | None
    reason: str
    detail: str
    frames: int
    dropped_frames: int
    tracked_s: float
    landed: dict[str, bool]
    clean: bool
    error_mean_m: float
    error_std_m: float
    error_samples: int
    latencies_ms: list[float] = field(default_factory=list)
    predictions: int = 0
    confident: int = 0
    servo_time_s: dict[str, float] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.reason == COMPLETED

    def latency_ms(self, q: float) -> float:
        """A percentile (0-100) of the latencies, ms (NaN without any)."""
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else float("nan")


def fly_track(
    config: TrackConfig,
    ports: RecordPorts | None = None,
    *,
    predictor: FramePredictor | None = None,
    listener: RecordListener | None = None,
    on_status: Callable[[RecordStatus], None] | None = None,
    control: RecordControl | None = None,
) -> TrackResult:
    """Fly one tracking experiment and record it (see the module docstring for the steps).

    Args:
        config: the flight.
        ports: the links, built but not opened (default: `make_ports(config)`); always closed on return.
        predictor: ground mode: the network on the frames (default: `make_predictor` from `config.model`).
        listener: gets every frame (with the prediction), pose, LED command, setpoint and the tracking figures
            as they are recorded (a live viewer).
        on_status: gets `TrackStatus` figures a few times a second, from the flight's control thread.
        control: to stop the flight from another thread; SIGINT and SIGTERM are routed to it while this runs
            in the main thread.

    Returns:
        How it went; a flight that ended early (safety landing, Ctrl-C, target lost) still returns, with its
        reason.

    Raises:
        ConfigError: bad configuration or a failed check before flight.
        InputError: the network cannot be loaded.
        LinkTimeout: a link did not answer.
        DroneRefused: a drone refused to fly.
        OutputExists: `config.out` exists.
        Interrupted: Ctrl-C before anything flew.
    """
    check_output(config.out)
    ports = ports or make_ports(config)
    control = control or RecordControl()
    with handle_interrupts(control):
        flight = _TrackFlight(config, ports, predictor, listener, on_status, control)
        flight.run()
        return flight.result()


@dataclass(frozen=True)
class ViewPrediction:
    """What a live viewer draws of a prediction (the fields `cfkit.viz.entities.log_frame` reads)."""

    u: float
    v: float
    position_prob: np.ndarray
    led_prob: float


class _Listener:
    """Passes everything on to the flight's listener, except that in ground mode the frames wait for their
    prediction (so the viewer shows both together)."""

    def __init__(self, listener: RecordListener, hold_frames: bool):
        self.listener = listener
        self.hold_frames = hold_frames
        self.truths: dict[int, tuple[float, float] | None] = {}

    def camera(self, *args, **kwargs):
        return self.listener.camera(*args, **kwargs)

    def frame(self, image, capture_ns, frame_id=None, truth=None):
        if not self.hold_frames:
            return self.listener.frame(image, capture_ns, frame_id, truth=truth)
        if len(self.truths) > 64:
            self.truths.clear()
        self.truths[frame_id] = truth
        return None

    def predicted(self, frame: CameraFrame, prediction: FramePrediction) -> None:
        truth = self.truths.pop(frame.frame_id, None)
        shown = None
        if prediction.position_prob is not None:
            shown = ViewPrediction(prediction.u_px, prediction.v_px, prediction.position_prob,
                                   prediction.led_probability)
        self.listener.frame(frame.image, frame.capture_time_ns, frame.frame_id, truth=truth, prediction=shown)

    def pose(self, *args, **kwargs):
        return self.listener.pose(*args, **kwargs)

    def led(self, *args, **kwargs):
        return self.listener.led(*args, **kwargs)

    def setpoint(self, *args, **kwargs):
        return self.listener.setpoint(*args, **kwargs)

    def scalar(self, *args, **kwargs):
        return self.listener.scalar(*args, **kwargs)


class _TrackFlight(TwoDroneFlight):
    """One tracking flight: the plan's takeoff and approach, the servo engaged, the trajectory flown."""

    recorder_name = "cfkit fly-track"
    main_phase = "tracking"

    def __init__(self, config: TrackConfig, ports: RecordPorts, predictor: FramePredictor | None,
                 listener: RecordListener | None, on_status: Callable[[RecordStatus], None] | None,
                 control: RecordControl):
        self.view = _Listener(listener, config.mode == "ground") if listener is not None else None
        super().__init__(config, ports, self.view, on_status, control)
        self.config: TrackConfig = config
        self.duration_s = config.duration_s
        self.predictor = predictor
        self.plan: TrackPlan | None = None
        self.stages: list[tuple[str, ...]] = []
        self.schedule: LedSchedule | None = None
        self.params: ServoParams | None = None
        self.servo: ServoController | None = None
        self.servo_mode: Mode | None = None
        self.errors: list[tuple[float, float]] = []  # (trajectory time s, error m)
        self.latencies_ms: list[float] = []
        self.predictions = 0
        self.confident = 0
        self.mode_time: dict[str, float] = {}
        self.last_error = float("nan")
        self.trajectory_started: float | None = None
        # ground mode: the newest frame waiting for the network, and the predictions waiting for the servo
        self._mailbox: queue.Queue[CameraFrame] = queue.Queue(maxsize=1)
        self._results: queue.Queue[tuple[CameraFrame, FramePrediction, int]] = queue.Queue()
        self._inferring = threading.Event()
        self._stop_inference = threading.Event()
        self._inference: threading.Thread | None = None
        self.skipped_frames = 0  # frames the network had no time for (it always takes the newest)
        # onboard mode: the app's log samples (block A, in order) and the latest block B
        self._app_samples: queue.Queue[tuple[int, dict]] = queue.Queue()
        self._app_b: dict = {}
        self._app_frames: int | None = None

    # ------------------------------------------------------------------ before flight

    def _preflight(self) -> None:
        config, ports = self.config, self.ports
        self.phase = "preparing"
        self.calibration = load_calibration(config)
        self.T_body_camera = camera_extrinsics()
        if ports.camera is not None:
            check_camera(ports.camera, self.calibration, config)
        poses = first_poses(ports.mocap, config, self.control)
        self.limits = flight_limits(config, ports.mocap)
        self.states = {role: check_drone(role, ports.link(role), poses[role], self.limits, config)
                       for role in ROLES}
        apart = float(np.linalg.norm(poses["target"][:2] - poses["observer"][:2]))
        if apart < MIN_SEPARATION_M:
            raise ConfigError(f"the drones stand {apart:.2f} m apart; place them at least {MIN_SEPARATION_M:g} m "
                              "apart")
        c = self.calibration
        self.params = config.servo_params(c.fx, c.fy, c.cx, c.cy)
        camera = CameraGeometry(c, self.T_body_camera, (self.params.target_u_px, self.params.target_v_px))
        self.plan = plan_track(self.limits.geofence_min, self.limits.geofence_max, poses, camera, config.trajectory,
                               config.duration_s, config.distance_m, config.height_m, config.amplitude_y_m,
                               config.amplitude_z_m, config.period_s, config.step_s, config.margin_m)
        plan = self.plan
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
        self.exposure_name = set_exposure(ports.observer, config.exposure) if ports.camera is not None else (
            "unknown")
        info = getattr(ports.mocap, "info", {}) or {}
        self.environment = config.environment or str(info.get("environment", ""))
        if config.mode == "ground":
            if self.predictor is None:
                self.predictor = make_predictor(config.model, (c.height, c.width), config.int8, config.blob)
            # The first call is slow (allocation, torch's lazy initialisation): not in flight.
            self.predictor(np.zeros((c.height, c.width), np.uint8))
        else:
            try:
                ports.observer.get_param(APP_PARAM)
            except ConfigError:
                raise ConfigError(f"the observer at {config.observer} has no {APP_PARAM} parameter: flash the "
                                  "cfkit servo app (firmware_app/stm32, docs/deploy.md), or start the simulator "
                                  "with --onboard-model") from None
        self.monitor = SafetyMonitor(self.limits, ROLES)

    def _open_recording(self) -> None:
        super()._open_recording()
        config, p = self.config, self.params
        model = self.predictor.name if self.predictor is not None else "onboard"
        self.writer.add_metadata(TRACK_METADATA, {
            **self.plan.to_metadata(), "mode": config.mode, "model": str(config.model or ""), "network": model,
            "blob": str(config.blob or ""), "setpoint_hz": f"{config.setpoint_hz:g}",
            "settle_s": f"{config.settle_s:g}", "time_constant_s": f"{config.time_constant_s:g}",
            "k_lateral": f"{p.k_lateral_mps_per_px:.6g}", "k_vertical": f"{p.k_vertical_mps_per_px:.6g}",
            "max_speed_mps": f"{p.max_speed_mps:g}", "min_confidence": f"{p.min_confidence:g}",
            "hover_after_s": f"{p.hover_after_s:g}", "land_after_s": f"{p.land_after_s:g}",
        })

    # ------------------------------------------------------------------ the flight

    def _fly(self) -> None:
        plan = self.plan
        self._start_streams()
        self._prepare(self.schedule.events[0][1])
        self._takeoff({"observer": float(plan.plane.origin[2]), "target": float(plan.target_start[2])})
        self._approach({"observer": (plan.plane.origin, plan.plane.yaw_rad),
                        "target": (plan.target_start, plan.target_yaw_rad)}, self.stages)
        try:
            self._track()
        finally:
            self._stop_ground_loop()
        raise AbortFlight(Abort(COMPLETED, f"{self.config.duration_s:g} s of the {plan.trajectory.name} trajectory "
                                           "tracked"))

    def _track(self) -> None:
        config = self.config
        self.phase = "settling"
        if config.mode == "ground":
            self._start_ground_loop()
        else:
            self._engage_app()
        period = 1.0 / config.setpoint_hz
        began = time.monotonic()
        start = began + config.settle_s
        tick = 0
        previous_led = 0.0
        last_tick = began
        while True:
            now = time.monotonic()
            if now >= start and self.trajectory_started is None:
                self.trajectory_started = self.plan_started = start
                self.phase = "tracking"
            t = now - start
            if t >= config.duration_s:
                self.plan_time = config.duration_s
                return
            self.plan_time = max(0.0, t)
            self._check()
            due = began + tick * period
            if config.mode == "ground":
                self._ground_step(timeout_s=max(0.0, due - time.monotonic()))
            else:
                self.control.wait(max(0.0, due - time.monotonic()))
            now = time.monotonic()
            if now < due:
                continue
            tick += 1
            t = now - start
            if self.servo_mode is not None and t >= 0:
                name = self.servo_mode.name
                self.mode_time[name] = self.mode_time.get(name, 0.0) + (now - last_tick)
            last_tick = now
            self._target_setpoint(max(0.0, t))
            for _, bitmask in self.schedule.switches_between(previous_led, t + config.settle_s):
                self.streams.led(bitmask)
            previous_led = t + config.settle_s
            if config.mode == "ground":
                self._servo_update(None)
            else:
                self._watch_app()
            self._tracking_error(t)

    def _target_setpoint(self, t: float) -> None:
        position = self.plan.target_position(t)
        sent_ns = time.time_ns()
        try:
            self.links["target"].send_position_setpoint(position, self.plan.target_yaw_rad)
        except LinkLost as exc:
            self._mark_lost("target", exc.reason or str(exc))
            return
        self.recorder.setpoint("target", DroneSetpoint(position, np.zeros(3), self.plan.target_yaw_rad), sent_ns)
        self.notify("setpoint", "target", position, sent_ns)

    def _tracking_error(self, t: float) -> None:
        """The observer against its ideal position, from the latest motion-capture poses."""
        poses = self.streams.poses
        if "observer" not in poses or "target" not in poses:
            return
        target, observer = np.asarray(poses["target"][0], float), np.asarray(poses["observer"][0], float)
        plane = self.plan.plane
        ideal = self.plan.ideal(target)
        measured_yz, ideal_yz = plane.coords(observer), plane.coords(ideal)
        stamp = time.time_ns()
        self.recorder.writer.write(rec.TOPIC_TRACKING_ERROR, rec.tracking_error_message(
            stamp, t, target, observer, ideal, measured_yz, ideal_yz, float(plane.off_plane(observer))), stamp, stamp)
        error = float(np.hypot(*(measured_yz - ideal_yz)))
        self.last_error = error
        if t >= 0:
            self.errors.append((t, error))
        self.notify("setpoint", "observer", ideal, stamp)  # the viewer draws the ideal against the pose
        self.notify("scalar", "track/error_m", error, stamp)

    # ------------------------------------------------------------------ ground mode

    def _frame_sink(self) -> Callable[[CameraFrame], None] | None:
        if self.config.mode != "ground":
            return None

        def sink(frame: CameraFrame) -> None:
            if not self._inferring.is_set():
                return
            try:
                self._mailbox.put_nowait(frame)
            except queue.Full:
                # The network is still busy: replace the waiting frame by this newer one.
                with contextlib.suppress(queue.Empty):
                    self._mailbox.get_nowait()
                    self.skipped_frames += 1
                with contextlib.suppress(queue.Full):
                    self._mailbox.put_nowait(frame)

        return sink

    def _start_ground_loop(self) -> None:
        state = self._observer_state()
        self.servo = ServoController(self.params)
        self.servo.engage(ObserverState(state.time_s, state.x_m, state.y_m, state.z_m, self.plan.plane.yaw_rad))
        self.servo_mode = self.servo.mode
        self._inference = threading.Thread(target=self._infer_loop, name="cfkit-track-inference", daemon=True)
        self._inference.start()
        self._inferring.set()

    def _stop_ground_loop(self) -> None:
        self._inferring.clear()
        self._stop_inference.set()
        if self._inference is not None:
            self._inference.join(5.0)
            self._inference = None

    def _infer_loop(self) -> None:
        try:
            while not self._stop_inference.is_set():
                try:
                    frame = self._mailbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                prediction = self.predictor(frame.image)
                self._results.put((frame, prediction, time.time_ns()))
        except BaseException as exc:  # a failing network lands both drones instead of dying silently
            log.exception("the network failed on a frame")
            self._report(Abort(FAILED, f"network: {type(exc).__name__}: {exc}"))

    def _ground_step(self, timeout_s: float) -> None:
        """Wait up to `timeout_s` for a prediction; steer on each one at once."""
        try:
            frame, prediction, done_ns = self._results.get(timeout=timeout_s)
        except queue.Empty:
            return
        while True:
            self._on_prediction(frame, prediction, done_ns)
            try:
                frame, prediction, done_ns = self._results.get_nowait()
            except queue.Empty:
                return

    def _on_prediction(self, frame: CameraFrame, prediction: FramePrediction, done_ns: int) -> None:
        self.predictions += 1
        self.confident += prediction.confidence >= self.params.min_confidence
        self.recorder.writer.write(rec.TOPIC_PREDICTION, rec.prediction_message(
            frame.frame_id, prediction.u_px, prediction.v_px, prediction.confidence, prediction.led_probability,
            self.predictor.name, (done_ns - frame.capture_time_ns) / 1e9, frame.capture_time_ns),
            done_ns, frame.capture_time_ns)
        if self.view is not None:
            self.notify("predicted", frame, prediction)
        self._servo_update(Prediction(done_ns / 1e9, prediction.u_px, prediction.v_px, prediction.confidence,
                                      prediction.led_probability, frame.frame_id), frame)

    def _observer_state(self) -> ObserverState:
        state = self.states.get("observer")
        with contextlib.suppress(LinkLost, LinkTimeout):
            state = self.links["observer"].state()
        if state is None:
            raise AbortFlight(Abort(FAILED, "no state estimate from the observer"))
        x, y, z = (float(v) for v in state.position)
        return ObserverState(time.time_ns() / 1e9, x, y, z, float(state.yaw))

    def _servo_update(self, prediction: Prediction | None, frame: CameraFrame | None = None) -> None:
        state = self._observer_state()
        setpoint = self.servo.update(state, prediction)
        self.servo_mode = setpoint.mode
        if setpoint.mode in (Mode.LAND, Mode.LANDED):
            raise AbortFlight(Abort(TARGET_LOST, f"no confident detection for {self.params.land_after_s:g} s",
                                    "observer"))
        sent_ns = self._send_observer(setpoint, state)
        if sent_ns is None:
            return
        latency_s = (sent_ns - frame.capture_time_ns) / 1e9 if frame is not None else 0.0
        if frame is not None:
            self.latencies_ms.append(latency_s * 1000.0)
        last = self.servo._last_valid
        age = state.time_s - last.time_s if last is not None else float("nan")
        self.recorder.writer.write(rec.TOPIC_SERVO, rec.servo_message(
            int(setpoint.mode), int(setpoint.kind), sent_ns, err_u=setpoint.err_u_px, err_v=setpoint.err_v_px,
            velocity=np.array([setpoint.vx_mps, setpoint.vy_mps, setpoint.vz_mps]),
            position=np.array([setpoint.x_m, setpoint.y_m, setpoint.z_m]), yaw=setpoint.yaw_rad,
            prediction_age_s=age if math.isfinite(age) else 0.0, frame_id=frame.frame_id if frame is not None else 0,
            latency_s=latency_s, source="ground"), sent_ns, sent_ns)
        if frame is not None:
            self.notify("scalar", "track/latency_ms", latency_s * 1000.0, sent_ns)
        self.notify("scalar", "servo/err_u_px", setpoint.err_u_px, sent_ns)
        self.notify("scalar", "servo/err_v_px", setpoint.err_v_px, sent_ns)

    def _send_observer(self, setpoint: Setpoint, state: ObserverState) -> int | None:
        """Send the controller's setpoint over cflib and record it; returns when it was sent (ns)."""
        link = self.links["observer"]
        sent_ns = time.time_ns()
        try:
            if setpoint.kind == SetpointKind.VELOCITY:
                velocity = np.array([setpoint.vx_mps, setpoint.vy_mps, setpoint.vz_mps])
                # A velocity setpoint carries a yaw rate: hold the yaw with a proportional one.
                rate = float(np.clip(YAW_GAIN_PER_S * wrap_angle(setpoint.yaw_rad - state.yaw_rad),
                                     -MAX_YAW_RATE_RAD_S, MAX_YAW_RATE_RAD_S))
                link.send_velocity_setpoint(velocity, rate)
                self.recorder.writer.write(rec.setpoint_topic("observer"), rec.setpoint_message(
                    "VELOCITY", sent_ns, np.array([state.x_m, state.y_m, state.z_m]), velocity, rate), sent_ns,
                    sent_ns)
            elif setpoint.kind == SetpointKind.POSITION:
                position = np.array([setpoint.x_m, setpoint.y_m, setpoint.z_m])
                link.send_position_setpoint(position, setpoint.yaw_rad)
                self.recorder.writer.write(rec.setpoint_topic("observer"), rec.setpoint_message(
                    "HOVER", sent_ns, position, None, setpoint.yaw_rad), sent_ns, sent_ns)
            else:
                return None
        except LinkLost as exc:
            self._mark_lost("observer", exc.reason or str(exc))
            return None
        return sent_ns

    # ------------------------------------------------------------------ onboard mode

    def _engage_app(self) -> None:
        """The servo app's parameters, then `cfkservo.enable = 1` (it engages at its current position and yaw)."""
        p = self.params
        link = self.links["observer"]
        try:
            link.start_log("cfkit-servo-a", SERVO_LOG_A, self.config.servo_log_ms, self._on_app_a)
            link.start_log("cfkit-servo-b", SERVO_LOG_B, self.config.servo_log_ms, self._on_app_b)
            values = {"klat": p.k_lateral_mps_per_px, "kvert": p.k_vertical_mps_per_px, "vmax": p.max_speed_mps,
                      "tu": p.target_u_px, "tv": p.target_v_px, "minconf": p.min_confidence,
                      "hoverms": round(p.hover_after_s * 1000), "landms": round(p.land_after_s * 1000),
                      "landv": p.land_speed_mps, "landz": p.landed_height_m}
            for name, value in values.items():
                link.set_param(f"cfkservo.{name}", value)
            link.set_param(APP_PARAM, 1)
        except LinkLost as exc:
            self._mark_lost("observer", exc.reason or str(exc))
        except CfkitError as exc:
            raise AbortFlight(Abort(FAILED, f"observer servo app: {exc}", "observer")) from None
        self.servo_mode = Mode.HOVER

    def _on_app_a(self, timestamp_ms: int, values: dict) -> None:
        self._app_samples.put((time.time_ns(), values))  # cflib's thread: the control loop records them

    def _on_app_b(self, timestamp_ms: int, values: dict) -> None:
        self._app_b = values  # one assignment: safe across threads

    def _watch_app(self) -> None:
        """Record every log sample of the app since the last tick; a landing app means the target stayed lost."""
        while True:
            try:
                stamp, a = self._app_samples.get_nowait()
            except queue.Empty:
                break
            self._app_sample(stamp, a, dict(self._app_b))
        if self.servo_mode in (Mode.LAND, Mode.LANDED):
            raise AbortFlight(Abort(TARGET_LOST, f"the observer's servo app saw no confident detection for "
                                                 f"{self.params.land_after_s:g} s and lands", "observer"))

    def _app_sample(self, stamp: int, a: dict, b: dict) -> None:
        p = self.params
        raw_mode = int(a["cfkservo.mode"])
        mode = Mode(raw_mode) if raw_mode in Mode._value2member_map_ else Mode.IDLE
        self.servo_mode = mode
        frames = int(a["cfkservo.frames"])
        err_u, err_v = float(a["cfkservo.erru"]), float(a["cfkservo.errv"])
        velocity = np.array([float(b.get(f"cfkservo.v{axis}", 0.0)) for axis in "xyz"])
        kind = {Mode.TRACK: SetpointKind.VELOCITY, Mode.HOVER: SetpointKind.POSITION, Mode.LAND: SetpointKind.DESCEND,
                Mode.LANDED: SetpointKind.STOP}.get(mode, SetpointKind.NONE)
        age_s = float(b.get("cfkservo.age", 0)) / 1000.0
        self.recorder.writer.write(rec.TOPIC_SERVO, rec.servo_message(
            int(mode), int(kind), stamp, err_u=err_u, err_v=err_v, velocity=velocity, yaw=self.plan.plane.yaw_rad,
            prediction_age_s=age_s, frame_id=frames, source="onboard"), stamp, stamp)
        previous, self._app_frames = self._app_frames, frames
        if previous is not None and frames != previous:
            # One message per sample with new results: the newest one's confidence and LED probability, and the
            # point the app steers on (its last confident prediction's error; NaN when it is not tracking).
            new = (frames - previous) % (1 << 32)
            confidence = float(a["cfkservo.conf"])
            self.predictions += new
            self.confident += new if confidence >= p.min_confidence else 0
            tracking = mode == Mode.TRACK
            u = p.target_u_px + err_u if tracking else float("nan")
            v = p.target_v_px + err_v if tracking else float("nan")
            self.recorder.writer.write(rec.TOPIC_PREDICTION, rec.prediction_message(
                frames, u, v, confidence, float(a["cfkservo.led"]), "onboard", 0.0, stamp), stamp, stamp)
        self.notify("scalar", "servo/err_u_px", err_u, stamp)
        self.notify("scalar", "servo/err_v_px", err_v, stamp)

    def _before_land(self, role: str) -> None:
        if role != "observer" or self.config.mode != "onboard":
            return
        # Disengage: the app relaxes the commander's priority, so the high-level landing takes over.
        try:
            self.links["observer"].set_param(APP_PARAM, 0)
        except LinkTimeout as exc:
            log.warning("could not disengage the observer's servo app: %s", exc)
        except ConfigError:
            pass  # never engaged (no app): nothing to hand back

    # ------------------------------------------------------------------ figures

    def status(self, now: float | None = None) -> TrackStatus:
        now = time.monotonic() if now is None else now
        fields = self._status_fields(now)
        errors = [e for _, e in self.errors]
        return TrackStatus(
            **fields, mode=self.config.mode, servo_mode=self.servo_mode.name if self.servo_mode is not None else None,
            error_m=self.last_error, mean_error_m=float(np.mean(errors)) if errors else float("nan"),
            latency_ms=float(np.median(self.latencies_ms)) if self.latencies_ms else float("nan"),
            predictions=self.predictions, confident=self.confident,
        )

    def _flight_summary(self) -> dict[str, str]:
        errors = np.array([e for _, e in self.errors])
        summary = {"tracked_s": f"{self.plan_time:.3f}", "error_samples": str(len(errors)),
                   "predictions": str(self.predictions), "confident": str(self.confident),
                   "skipped_frames": str(self.skipped_frames)}
        if len(errors):
            summary.update(error_mean_m=f"{errors.mean():.5f}", error_std_m=f"{errors.std():.5f}")
        if self.latencies_ms:
            summary.update(latency_median_ms=f"{np.median(self.latencies_ms):.3f}",
                           latency_p95_ms=f"{np.percentile(self.latencies_ms, 95):.3f}")
        return summary

    def result(self) -> TrackResult:
        abort = self.abort or Abort(FAILED, "unknown")
        errors = np.array([e for _, e in self.errors])
        return TrackResult(
            path=self.config.out if self.writer is not None else None, reason=abort.reason, detail=abort.detail,
            frames=self.frames, dropped_frames=self.dropped, tracked_s=self.scripted_s, landed=dict(self.landed),
            clean=self.clean, error_mean_m=float(errors.mean()) if len(errors) else float("nan"),
            error_std_m=float(errors.std()) if len(errors) else float("nan"), error_samples=len(errors),
            latencies_ms=list(self.latencies_ms), predictions=self.predictions, confident=self.confident,
            servo_time_s=dict(self.mode_time),
        )
