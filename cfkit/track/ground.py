"""Ground-mode tracking: camera frames -> the network on a worker thread -> the servo -> the observer's setpoints.

`GroundLoop` owns the one-frame mailbox (the network always takes the newest frame; older ones waiting are
skipped), the inference thread, and the servo controller on the control thread: every prediction steers at
once (`wait`), and the controller is also updated once per control tick without one (`tick`), so it hovers
when detections stop. Each setpoint is sent over cflib and recorded with its capture -> sent latency.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
from collections.abc import Callable

import numpy as np

from cfkit.angles import wrap_angle
from cfkit.errors import LinkLost, LinkTimeout
from cfkit.flight.flight import Flight
from cfkit.flight.safety import FAILED, TARGET_LOST, Abort, AbortFlight
from cfkit.io import recording as rec
from cfkit.io.ports import CameraFrame
from cfkit.track.inference import FramePrediction, FramePredictor
from cfkit.track.servo import Mode, ObserverState, Prediction, ServoController, ServoParams, Setpoint, SetpointKind

log = logging.getLogger(__name__)

YAW_GAIN_PER_S = 1.0  # yaw rate = this x yaw error (velocity setpoints carry a rate, not a yaw)
MAX_YAW_RATE_RAD_S = 0.5


class GroundLoop:
    """The ground station's tracking loop for one flight.

    Args:
        flight: the flight whose observer it steers (links, states, recorder, listener).
        predictor: the network on the frames.
        params: the servo's parameters.
        yaw_rad: the yaw the observer holds (its plane's).
        show: pass every prediction on to the flight's listener (`predicted`).
    """

    def __init__(self, flight: Flight, predictor: FramePredictor, params: ServoParams, yaw_rad: float, show: bool):
        self.flight = flight
        self.predictor = predictor
        self.params = params
        self.yaw_rad = yaw_rad
        self.show = show
        self.servo: ServoController | None = None
        self.servo_mode: Mode | None = None
        self.latencies_ms: list[float] = []
        self.predictions = 0
        self.confident = 0
        self.skipped_frames = 0  # frames the network had no time for (it always takes the newest)
        # the newest frame waiting for the network, and the predictions waiting for the servo
        self._mailbox: queue.Queue[CameraFrame] = queue.Queue(maxsize=1)
        self._results: queue.Queue[tuple[CameraFrame, FramePrediction, int]] = queue.Queue()
        self._inferring = threading.Event()
        self._stop_inference = threading.Event()
        self._inference: threading.Thread | None = None

    def frame_sink(self) -> Callable[[CameraFrame], None]:
        """For the camera thread: each recorded frame into the mailbox while the loop runs."""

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

    def start(self) -> None:
        """Engage the servo where the observer is, then start the network on the frames."""
        self.engage()
        self._inference = threading.Thread(target=self._infer_loop, name="cfkit-track-inference", daemon=True)
        self._inference.start()
        self._inferring.set()

    def engage(self) -> None:
        """The servo engaged where the observer is, at the plane's yaw."""
        state = self._observer_state()
        self.servo = ServoController(self.params)
        self.servo.engage(ObserverState(state.time_s, state.x_m, state.y_m, state.z_m, self.yaw_rad))
        self.servo_mode = self.servo.mode

    def stop(self) -> None:
        """Stop taking frames and end the inference thread."""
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
                self._results.put((frame, prediction, self.flight.clock.time_ns()))
        except BaseException as exc:  # a failing network lands both drones instead of dying silently
            log.exception("the network failed on a frame")
            self.flight.report(Abort(FAILED, f"network: {type(exc).__name__}: {exc}"))

    def wait(self, timeout_s: float) -> None:
        """Wait up to `timeout_s` for a prediction; steer on each one at once."""
        try:
            frame, prediction, done_ns = self._results.get(timeout=timeout_s)
        except queue.Empty:
            return
        while True:
            self.on_prediction(frame, prediction, done_ns)
            try:
                frame, prediction, done_ns = self._results.get_nowait()
            except queue.Empty:
                return

    def tick(self) -> None:
        """The controller's update of a control tick without a prediction."""
        self._servo_update(None)

    def on_prediction(self, frame: CameraFrame, prediction: FramePrediction, done_ns: int) -> None:
        """Record one prediction and steer on it."""
        self.predictions += 1
        self.confident += prediction.confidence >= self.params.min_confidence
        self.flight.recorder.prediction(
            frame.frame_id, prediction.u_px, prediction.v_px, prediction.confidence, prediction.led_probability,
            self.predictor.name, (done_ns - frame.capture_time_ns) / 1e9, frame.capture_time_ns, done_ns)
        if self.show:
            self.flight.notify("predicted", frame, prediction)
        self._servo_update(Prediction(done_ns / 1e9, prediction.u_px, prediction.v_px, prediction.confidence,
                                      prediction.led_probability, frame.frame_id, prediction.peaks), frame)

    def _observer_state(self) -> ObserverState:
        flight = self.flight
        state = flight.states.get("observer")
        with contextlib.suppress(LinkLost, LinkTimeout):
            state = flight.links["observer"].state()
        if state is None:
            raise AbortFlight(Abort(FAILED, "no state estimate from the observer"))
        x, y, z = (float(v) for v in state.position)
        return ObserverState(self.flight.clock.time_ns() / 1e9, x, y, z, float(state.yaw))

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
        last = self.servo.last_valid
        age = state.time_s - last.time_s if last is not None else float("nan")
        notify = self.flight.notify
        self.flight.recorder.writer.write(rec.TOPIC_SERVO, rec.servo_message(
            int(setpoint.mode), int(setpoint.kind), sent_ns, err_u=setpoint.err_u_px, err_v=setpoint.err_v_px,
            velocity=np.array([setpoint.vx_mps, setpoint.vy_mps, setpoint.vz_mps]),
            position=np.array([setpoint.x_m, setpoint.y_m, setpoint.z_m]), yaw=setpoint.yaw_rad,
            prediction_age_s=age if math.isfinite(age) else 0.0, frame_id=frame.frame_id if frame is not None else 0,
            latency_s=latency_s, source="ground", **self._track_fields(prediction is not None)), sent_ns, sent_ns)
        if frame is not None:
            notify("scalar", "track/latency_ms", latency_s * 1000.0, sent_ns)
        notify("scalar", "servo/err_u_px", setpoint.err_u_px, sent_ns)
        notify("scalar", "servo/err_v_px", setpoint.err_v_px, sent_ns)

    def _track_fields(self, predicted: bool) -> dict:
        """The tracker's part of the servo message: its track, and what this update's prediction did to it."""
        if not self.servo.params.tracker:
            return {}
        track = self.servo.track_state()
        return {"track_status": track.status, "track_outcome": track.outcome if predicted else None,
                "track_point": (track.u_px, track.v_px)}

    def _send_observer(self, setpoint: Setpoint, state: ObserverState) -> int | None:
        """Send the controller's setpoint over cflib and record it; returns when it was sent (ns)."""
        link = self.flight.links["observer"]
        writer = self.flight.recorder.writer
        sent_ns = self.flight.clock.time_ns()
        try:
            if setpoint.kind == SetpointKind.VELOCITY:
                velocity = np.array([setpoint.vx_mps, setpoint.vy_mps, setpoint.vz_mps])
                # A velocity setpoint carries a yaw rate: hold the yaw with a proportional one.
                rate = float(np.clip(YAW_GAIN_PER_S * wrap_angle(setpoint.yaw_rad - state.yaw_rad),
                                     -MAX_YAW_RATE_RAD_S, MAX_YAW_RATE_RAD_S))
                link.send_velocity_setpoint(velocity, rate)
                writer.write(rec.setpoint_topic("observer"), rec.setpoint_message(
                    "VELOCITY", sent_ns, np.array([state.x_m, state.y_m, state.z_m]), velocity, rate), sent_ns,
                    sent_ns)
            elif setpoint.kind == SetpointKind.POSITION:
                position = np.array([setpoint.x_m, setpoint.y_m, setpoint.z_m])
                link.send_position_setpoint(position, setpoint.yaw_rad)
                writer.write(rec.setpoint_topic("observer"), rec.setpoint_message(
                    "HOVER", sent_ns, position, None, setpoint.yaw_rad), sent_ns, sent_ns)
            else:
                return None
        except LinkLost as exc:
            self.flight.mark_lost("observer", exc.reason or str(exc))
            return None
        return sent_ns

    def before_land(self, role: str) -> None:
        """Nothing to hand back: the ground loop stops sending with the tracking loop."""
