"""The visual-servo controller of the observer (paper section V-E), the Python twin of
`firmware_app/stm32/core/cfk_servo.c`: the same state machine and arithmetic, checked against the C core on
the shared test vectors in `firmware_app/stm32/test_vectors/servo.json`.

It keeps the target on an image point by moving the observer on the plane orthogonal to its camera axis, at
the constant yaw it had when engaged.

Frames and units:
- image errors `err_u_px = u - target_u_px` (right positive), `err_v_px = v - target_v_px` (down positive),
  OpenCV pixel coordinates of the observer's camera, which looks along the observer's body x axis;
- velocity setpoints in the world frame, m/s: `v_lateral = -k_lateral * err_u` along the observer's body
  +y axis (left; a target right of centre moves the observer right), `v_up = -k_vertical * err_v` along
  world +z (a target below centre moves it down); the pair is clamped to `max_speed_mps` as a vector and
  rotated by the held yaw: `vx = -sin(yaw) v_lateral`, `vy = cos(yaw) v_lateral`, `vz = v_up`;
- positions metres and yaw radians in the world frame (the Crazyflie's state estimate; the STM32 app turns
  its degrees into radians and back);
- times in seconds of any monotonic clock (the C core uses milliseconds).

States: IDLE (not engaged: no setpoint) -> `engage()` -> HOVER (hold the position where it entered HOVER)
<-> TRACK (a prediction with confidence >= `min_confidence` is at most `hover_after_s` = 0.75 s old) ->
LAND (no such prediction for `land_after_s`: hold x, y and descend at `land_speed_mps`) -> LANDED (height
<= `landed_height_m`: stop the motors). LAND and LANDED are final until the next `engage()`.

With `ServoParams.tracker` the predictions go through the Kalman filter of `cfkit.track.tracker`: the servo
steers on the filter's image point, only a confirmed track's accepted peaks count as seeing the target, and a
confident peak beyond the gate holds the position (HOVER) until the track accepts one again, instead of chasing
it. The filter takes millisecond times, as the C core does: seconds are rounded to ms. Where a prediction
carries the frame's peaks (ground mode), a track takes the confident peak nearest to it rather than the
argmax (`TargetTracker.nearest`), so a second lit drone with the higher peak does not make it lose the target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import IntEnum

from cfkit.deploy.message import ResultMessage
from cfkit.track.tracker import Outcome, Status, TargetTracker, TrackerParams


class Mode(IntEnum):
    """Controller state (the C core's `cfk_servo_mode_t`)."""

    IDLE = 0
    TRACK = 1
    HOVER = 2
    LAND = 3
    LANDED = 4


class SetpointKind(IntEnum):
    """What to command (the C core's `cfk_servo_kind_t`)."""

    NONE = 0  # command nothing (the app leaves the commander alone)
    VELOCITY = 1  # vx, vy, vz world frame, yaw absolute
    POSITION = 2  # x, y, z world frame, yaw absolute
    DESCEND = 3  # x, y absolute, vz velocity, yaw absolute
    STOP = 4  # motors off


@dataclass(frozen=True, kw_only=True)
class ServoParams:
    """Gains and timeouts.

    Attributes:
        k_lateral_mps_per_px: lateral speed per pixel of horizontal image error, (m/s)/px.
        k_vertical_mps_per_px: vertical speed per pixel of vertical image error, (m/s)/px.
        max_speed_mps: bound on the speed in the image plane, m/s.
        target_u_px: image column to hold the target on (the principal point cx for centring), px.
        target_v_px: image row to hold the target on, px.
        min_confidence: predictions below this confidence count as "target not seen". The confidence is the
            position map's peak: a perfect network gives 0.2-0.8 (the disk's cover of the best 8-px cell).
        hover_after_s: hover when the newest confident prediction is older than this, s.
        land_after_s: land when it is older than this, s.
        land_speed_mps: descent speed while landing, m/s.
        landed_height_m: height at which landing ends and the motors stop, m.
        tracker: steer on the Kalman filter of `cfkit.track.tracker` (gated, with track confirmation) instead
            of the newest confident peak.
        track: the filter's parameters.
    """

    k_lateral_mps_per_px: float = 0.004
    k_vertical_mps_per_px: float = 0.004
    max_speed_mps: float = 0.5
    target_u_px: float = 160.0
    target_v_px: float = 160.0
    min_confidence: float = 0.2
    hover_after_s: float = 0.75
    land_after_s: float = 5.0
    land_speed_mps: float = 0.3
    landed_height_m: float = 0.1
    tracker: bool = False
    track: TrackerParams = field(default_factory=TrackerParams)


@dataclass(frozen=True)
class ObserverState:
    """The observer's state estimate: time (s), position (m, world), yaw (rad, world)."""

    time_s: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float


@dataclass(frozen=True)
class Prediction:
    """One result from the GAP8, stamped with its arrival time (s, the observer's clock); in ground mode also the
    frame's other peaks (`FramePrediction.peaks`: `(u_px, v_px, confidence)`, the first the argmax)."""

    time_s: float
    u_px: float
    v_px: float
    confidence: float
    led_probability: float = 0.5
    frame_id: int = 0
    peaks: tuple[tuple[float, float, float], ...] = ()

    @classmethod
    def from_message(cls, msg: ResultMessage, time_s: float) -> Prediction:
        """The prediction a GAP8 message carries, received at `time_s`."""
        return cls(time_s, msg.u_px, msg.v_px, msg.confidence, msg.led_probability, msg.frame_id)


@dataclass(frozen=True)
class Setpoint:
    """What the controller commands this tick (fields unused by `kind` are 0).

    Attributes:
        mode: the controller state after this update.
        kind: which fields are meaningful.
        vx_mps, vy_mps, vz_mps: velocity, world frame.
        x_m, y_m, z_m: position, world frame.
        yaw_rad: absolute yaw, world frame.
        err_u_px, err_v_px: image error of the prediction in use (0 without one).
    """

    mode: Mode
    kind: SetpointKind
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    vz_mps: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    yaw_rad: float = 0.0
    err_u_px: float = 0.0
    err_v_px: float = 0.0


@dataclass(frozen=True)
class TrackState:
    """The tracker's part of the servo's state (the C core's `cfk_servo_track_state_t`): the track, the newest
    prediction's outcome and the filter's image point, px (0, 0 without a track)."""

    status: Status
    outcome: Outcome
    u_px: float
    v_px: float


class ServoController:
    """State in, setpoint out: call `update` at the control rate (100 Hz on the STM32) with the newest state
    estimate and the prediction that arrived since the last call, if any."""

    def __init__(self, params: ServoParams | None = None):
        self.params = params or ServoParams()
        self.mode = Mode.IDLE
        self._yaw = self._sin = 0.0
        self._cos = 1.0
        self._hold = (0.0, 0.0, 0.0)
        self._engage_time_s = 0.0
        self._last_valid: Prediction | None = None
        self.tracker = TargetTracker(self.params.track)
        self.held = False  # the tracker rejected the newest confident peak: hold, do not chase
        self.last_outcome = Outcome.IDLE

    def engage(self, state: ObserverState) -> None:
        """Start: hold the current position and yaw until a confident prediction arrives."""
        self._yaw = state.yaw_rad
        self._sin, self._cos = math.sin(state.yaw_rad), math.cos(state.yaw_rad)
        self._hold = (state.x_m, state.y_m, state.z_m)
        self._engage_time_s = state.time_s
        self._last_valid = None
        self.tracker.reset()
        self.held = False
        self.last_outcome = Outcome.IDLE
        self.mode = Mode.HOVER

    def disengage(self) -> None:
        """Stop commanding (the caller hands control back, e.g. to a pilot or a high-level landing)."""
        self.mode = Mode.IDLE

    @property
    def last_valid(self) -> Prediction | None:
        """The prediction it steers on (with the tracker: the filter's point, at the last accepted peak's time)."""
        return self._last_valid

    def on_prediction(self, prediction: Prediction) -> None:
        """Take a prediction from the GAP8; only confident ones (with the tracker: accepted ones) count as
        seeing the target."""
        confident = prediction.confidence >= self.params.min_confidence
        if not self.params.tracker:
            if confident:
                self._last_valid = prediction
            return
        time_ms = round(prediction.time_s * 1000)
        prediction = self._continuing_peak(time_ms, prediction)
        self.last_outcome = self.tracker.step(time_ms, prediction.u_px, prediction.v_px, confident)
        if self.last_outcome == Outcome.ACCEPTED:
            self._last_valid = prediction
            self.held = False
        elif self.last_outcome == Outcome.REJECTED:
            self.held = True
        if self.last_outcome in (Outcome.ACCEPTED, Outcome.COASTED):
            # Steer on the filter's point; the age stays that of the last accepted peak.
            u, v = self.tracker.position
            self._last_valid = replace(self._last_valid, u_px=u, v_px=v)

    def _continuing_peak(self, time_ms: int, prediction: Prediction) -> Prediction:
        """The prediction at the frame's confident peak that continues the track (`TargetTracker.nearest`; the
        argmax before the first track): another drone's higher peak does not hide the target's from a track that
        follows it, nor take over a track lost for a moment."""
        points = [(u, v) for u, v, confidence in prediction.peaks if confidence >= self.params.min_confidence]
        chosen = self.tracker.nearest(time_ms, points)
        if chosen is None:
            return prediction
        u, v = points[chosen]
        return replace(prediction, u_px=u, v_px=v)

    def track_state(self) -> TrackState:
        """The tracker's track and the newest prediction's outcome (the twin of `cfk_servo_track_state`)."""
        tracker = self.tracker
        u, v = tracker.position if tracker.status != Status.NONE else (0.0, 0.0)
        return TrackState(tracker.status, self.last_outcome, u, v)

    def _steerable(self) -> bool:
        if self._last_valid is None:
            return False
        return not self.params.tracker or (self.tracker.confirmed and not self.held)

    def update(self, state: ObserverState, prediction: Prediction | None = None) -> Setpoint:
        """One control tick."""
        p = self.params
        if prediction is not None:
            self.on_prediction(prediction)
        if self.mode == Mode.IDLE:
            return Setpoint(Mode.IDLE, SetpointKind.NONE)
        if self.mode in (Mode.TRACK, Mode.HOVER):
            last = self._last_valid
            age_s = state.time_s - (last.time_s if last is not None else self._engage_time_s)
            if age_s > p.land_after_s:
                self.mode = Mode.LAND
                self._hold = (state.x_m, state.y_m, state.z_m)
            elif self._steerable() and age_s <= p.hover_after_s:
                self.mode = Mode.TRACK
                return self._track(last)
            else:
                if self.mode != Mode.HOVER:
                    self._hold = (state.x_m, state.y_m, state.z_m)
                self.mode = Mode.HOVER
                return Setpoint(Mode.HOVER, SetpointKind.POSITION, x_m=self._hold[0], y_m=self._hold[1],
                                z_m=self._hold[2], yaw_rad=self._yaw)
        if self.mode == Mode.LAND and state.z_m <= p.landed_height_m:
            self.mode = Mode.LANDED
        if self.mode == Mode.LANDED:
            return Setpoint(Mode.LANDED, SetpointKind.STOP)
        return Setpoint(Mode.LAND, SetpointKind.DESCEND, vz_mps=-p.land_speed_mps, x_m=self._hold[0],
                        y_m=self._hold[1], yaw_rad=self._yaw)

    def _track(self, last: Prediction) -> Setpoint:
        p = self.params
        err_u = last.u_px - p.target_u_px
        err_v = last.v_px - p.target_v_px
        lateral = -p.k_lateral_mps_per_px * err_u
        up = -p.k_vertical_mps_per_px * err_v
        speed = math.hypot(lateral, up)
        if speed > p.max_speed_mps:
            lateral *= p.max_speed_mps / speed
            up *= p.max_speed_mps / speed
        return Setpoint(Mode.TRACK, SetpointKind.VELOCITY, vx_mps=-self._sin * lateral, vy_mps=self._cos * lateral,
                        vz_mps=up, yaw_rad=self._yaw, err_u_px=err_u, err_v_px=err_v)
