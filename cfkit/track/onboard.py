"""Onboard-mode tracking: the observer's own apps detect and steer; the ground sets them up and records them.

`OnboardApp` writes the servo app's `cfkservo.*` parameters and `cfkservo.enable = 1`, records every sample
of its log blocks (two; a third with the tracker: its track and the newest prediction's outcome, when the app
logs them) as the controller state (`/observer/servo`) and its predictions
(`/observer/prediction`), ends the flight when the app lands on a target it lost, and disengages the app
before the observer's landing so the high-level commander takes over.
"""

from __future__ import annotations

import contextlib
import logging
import queue
from collections.abc import Callable

import numpy as np

from cfkit.errors import CfkitError, ConfigError, LinkLost, LinkTimeout
from cfkit.flight.flight import Flight
from cfkit.flight.safety import FAILED, TARGET_LOST, Abort, AbortFlight
from cfkit.io import recording as rec
from cfkit.io.ports import CameraFrame
from cfkit.track.servo import Mode, ServoParams, SetpointKind

log = logging.getLogger(__name__)

APP_PARAM = "cfkservo.enable"
# The STM32 app's logs (`firmware_app/stm32/src/cfk_servo_app.c`), in blocks of at most 26 bytes.
SERVO_LOG_A = (("cfkservo.mode", "uint8_t"), ("cfkservo.erru", "float"), ("cfkservo.errv", "float"),
               ("cfkservo.conf", "float"), ("cfkservo.led", "float"), ("cfkservo.frames", "uint32_t"))
SERVO_LOG_B = (("cfkservo.vx", "float"), ("cfkservo.vy", "float"), ("cfkservo.vz", "float"),
               ("cfkservo.age", "uint32_t"))
SERVO_LOG_TRACK = (("cfkservo.tstat", "uint8_t"), ("cfkservo.tout", "uint8_t"), ("cfkservo.tru", "float"),
                   ("cfkservo.trv", "float"))


class OnboardApp:
    """The ground's side of the observer's servo app for one flight.

    Args:
        flight: the flight whose observer runs the app.
        params: the servo's parameters (written to the app).
        yaw_rad: the yaw the app holds (its plane's), for the records.
        log_ms: period of the app's log blocks, ms.
        console: the open serial port on the GAP8's UART (`cfkit.deploy.console.open_port`): its result messages
            and printf lines are recorded while the app runs. None: not watched.
    """

    def __init__(self, flight: Flight, params: ServoParams, yaw_rad: float, log_ms: int, console=None):
        self.flight = flight
        self.console = None
        if console is not None:
            from cfkit.deploy.console import ConsoleTap

            self.console = ConsoleTap(console, flight.clock.time_ns)
        self.params = params
        self.yaw_rad = yaw_rad
        self.log_ms = log_ms
        self.servo_mode: Mode | None = None
        self.predictions = 0
        self.confident = 0
        self.latencies_ms: list[float] = []  # the capture -> setpoint latency is the app's own: none measured here
        self.skipped_frames = 0
        # the app's log samples (block A, in order) and the latest block B
        self._samples: queue.Queue[tuple[int, dict]] = queue.Queue()
        self._b: dict = {}
        self._track: dict | None = None  # the latest of the tracker's block; None: not logged
        self._frames: int | None = None

    def frame_sink(self) -> Callable[[CameraFrame], None] | None:
        """None: the frames are the app's business."""
        return None

    def start(self) -> None:
        """The servo app's parameters, then `cfkservo.enable = 1` (it engages at its current position and yaw)."""
        p = self.params
        link = self.flight.links["observer"]
        try:
            link.start_log("cfkit-servo-a", SERVO_LOG_A, self.log_ms, self._on_a)
            link.start_log("cfkit-servo-b", SERVO_LOG_B, self.log_ms, self._on_b)
            if p.tracker:
                try:
                    link.start_log("cfkit-servo-track", SERVO_LOG_TRACK, self.log_ms, self._on_track)
                    self._track = {}
                except ConfigError:  # an app built before these logs: it tracks, the file does not say how
                    log.warning("the observer's servo app does not log its tracker (cfkservo.tstat): rebuild it "
                                "to record the track")
            values = {"klat": p.k_lateral_mps_per_px, "kvert": p.k_vertical_mps_per_px, "vmax": p.max_speed_mps,
                      "tu": p.target_u_px, "tv": p.target_v_px, "minconf": p.min_confidence,
                      "hoverms": round(p.hover_after_s * 1000), "landms": round(p.land_after_s * 1000),
                      "landv": p.land_speed_mps, "landz": p.landed_height_m}
            if p.tracker:
                values |= {"track": 1, "trnoise": p.track.meas_noise_px, "tracc": p.track.accel_psd_px2_per_s3,
                           "trvel": p.track.init_speed_px_per_s, "trgate": p.track.gate_chi2,
                           "trmiss": p.track.max_misses, "trconf": p.track.confirm_frames}
            for name, value in values.items():
                link.set_param(f"cfkservo.{name}", value)
            if not p.tracker:
                # Off, also where an earlier flight turned it on; an app built before the tracker has no such param.
                with contextlib.suppress(ConfigError):
                    link.set_param("cfkservo.track", 0)
            link.set_param(APP_PARAM, 1)
            if self.console is not None:
                self.console.start(self.flight.recorder.writer)
        except LinkLost as exc:
            self.flight.mark_lost("observer", exc.reason or str(exc))
        except CfkitError as exc:
            raise AbortFlight(Abort(FAILED, f"observer servo app: {exc}", "observer")) from None
        self.servo_mode = Mode.HOVER

    def stop(self) -> None:
        """Stop reading the GAP8's console, if watched; the app itself is disengaged before the landing
        (`before_land`)."""
        if self.console is not None:
            self.console.stop()

    def _on_a(self, timestamp_ms: int, values: dict) -> None:
        self._samples.put((self.flight.clock.time_ns(), values))  # cflib's thread: the control loop records them

    def _on_b(self, timestamp_ms: int, values: dict) -> None:
        self._b = values  # one assignment: safe across threads

    def _on_track(self, timestamp_ms: int, values: dict) -> None:
        self._track = values  # as block B

    def wait(self, timeout_s: float) -> None:
        """Wait for the next control tick (or a stop request)."""
        self.flight.control.wait(timeout_s)

    def tick(self) -> None:
        """Record every log sample of the app since the last tick; a landing app means the target stayed lost."""
        while True:
            try:
                stamp, a = self._samples.get_nowait()
            except queue.Empty:
                break
            self.sample(stamp, a, dict(self._b), self._track)
        if self.servo_mode in (Mode.LAND, Mode.LANDED):
            raise AbortFlight(Abort(TARGET_LOST, f"the observer's servo app saw no confident detection for "
                                                 f"{self.params.land_after_s:g} s and lands", "observer"))

    def sample(self, stamp: int, a: dict, b: dict, track: dict | None = None) -> None:
        """One sample of block A (with the latest of block B and of the tracker's block, if logged): the
        controller state, and any new prediction."""
        p = self.params
        writer = self.flight.recorder.writer
        raw_mode = int(a["cfkservo.mode"])
        mode = Mode(raw_mode) if raw_mode in Mode._value2member_map_ else Mode.IDLE
        self.servo_mode = mode
        frames = int(a["cfkservo.frames"])
        err_u, err_v = float(a["cfkservo.erru"]), float(a["cfkservo.errv"])
        velocity = np.array([float(b.get(f"cfkservo.v{axis}", 0.0)) for axis in "xyz"])
        kind = {Mode.TRACK: SetpointKind.VELOCITY, Mode.HOVER: SetpointKind.POSITION, Mode.LAND: SetpointKind.DESCEND,
                Mode.LANDED: SetpointKind.STOP}.get(mode, SetpointKind.NONE)
        age_s = float(b.get("cfkservo.age", 0)) / 1000.0
        previous, self._frames = self._frames, frames
        new_results = previous is not None and frames != previous
        writer.write(rec.TOPIC_SERVO, rec.servo_message(
            int(mode), int(kind), stamp, err_u=err_u, err_v=err_v, velocity=velocity, yaw=self.yaw_rad,
            prediction_age_s=age_s, frame_id=frames, source="onboard", **_track_fields(track, new_results)),
            stamp, stamp)
        if new_results:
            # One message per sample with new results: the newest one's confidence and LED probability, and the
            # point the app steers on (its last confident prediction's error; NaN when it is not tracking).
            new = (frames - previous) % (1 << 32)
            confidence = float(a["cfkservo.conf"])
            self.predictions += new
            self.confident += new if confidence >= p.min_confidence else 0
            tracking = mode == Mode.TRACK
            u = p.target_u_px + err_u if tracking else float("nan")
            v = p.target_v_px + err_v if tracking else float("nan")
            self.flight.recorder.prediction(frames, u, v, confidence, float(a["cfkservo.led"]), "onboard", 0.0,
                                            stamp, stamp)
        self.flight.notify("scalar", "servo/err_u_px", err_u, stamp)
        self.flight.notify("scalar", "servo/err_v_px", err_v, stamp)

    def before_land(self, role: str) -> None:
        """Disengage: the app relaxes the commander's priority, so the high-level landing takes over."""
        if role != "observer":
            return
        try:
            self.flight.links["observer"].set_param(APP_PARAM, 0)
        except LinkTimeout as exc:
            log.warning("could not disengage the observer's servo app: %s", exc)
        except ConfigError:
            pass  # never engaged (no app): nothing to hand back


def _track_fields(track: dict | None, new_results: bool) -> dict:
    """The tracker's part of a servo message from the app's tracker block (none before its first sample); the
    outcome only where the sample brought new results."""
    if not track:
        return {}
    return {"track_status": int(track["cfkservo.tstat"]),
            "track_outcome": int(track["cfkservo.tout"]) if new_results else None,
            "track_point": (float(track["cfkservo.tru"]), float(track["cfkservo.trv"]))}
