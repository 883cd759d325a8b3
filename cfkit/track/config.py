"""`TrackConfig`: everything `cfkit fly-track` needs, checked before anything opens."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from cfkit.errors import ConfigError
from cfkit.flight.config import MAX_DURATION_S, FlightConfig
from cfkit.flight.led_schedule import LED_MODES
from cfkit.track.servo import ServoParams
from cfkit.track.tracker import ACCEL_PSD_PX2_PER_S3, TrackerParams
from cfkit.track.trajectories import TRAJECTORIES

MODES = ("ground", "onboard")
TRACKERS = ("kalman", "none")  # what the servo steers on: the filter of cfkit.track.tracker, or the raw peak
OUT_DIR = Path("runs") / "fly-track"  # where a flight without --out is recorded


def default_out(now: datetime | None = None) -> Path:
    """`runs/fly-track/<YYYYmmdd-HHMMSS>.mcap` (local time `now`, default the present), its directory created."""
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    return OUT_DIR / f"{now or datetime.now():%Y%m%d-%H%M%S}.mcap"


@dataclass(frozen=True, kw_only=True)
class TrackConfig(FlightConfig):
    """One tracking flight: the links and limits of `FlightConfig`, the experiment and the controller.

    Attributes:
        model: run directory of the network (ground mode; recorded only in onboard mode, where the drone has it).
        mode: `ground` (frames -> network -> servo on this host, setpoints over the radio) or `onboard` (the
            observer's GAP8 and STM32 apps do it; this host starts and watches them over CRTP).
        int8: ground mode: run the integer network (the GAP8's arithmetic) instead of the float one.
        blob: the integer network (`model_int8.bin` or a `cfkit export` directory); default `RUN/model_int8.bin`.
        trajectory: the target's trajectory (`cfkit.track.trajectories.TRAJECTORIES`).
        duration_s: length of the trajectory, s.
        distance_m: lens-to-target distance along the camera axis at the start, m.
        height_m: the observer's height at the start, m.
        amplitude_y_m: lateral amplitude of the trajectory, m (shrunk to fit the geofence).
        amplitude_z_m: vertical amplitude, m (shrunk to fit the geofence).
        period_s: period of the sweep and the figure eight, s.
        step_s: hold time of each step of `steps`, s.
        margin_m: both drones keep this far inside the geofence, m.
        led_mode: the target's LEDs during the flight (`cfkit.flight.led_schedule.LED_MODES`).
        seed: seeds the LED schedule.
        time_constant_s: the servo's gains are chosen so that the image error decays with this time constant at
            the start distance: `k = distance / (focal length * time constant)`, (m/s)/px.
        servo: the controller's parameters as given (gains, timeouts, target pixel); None: derived from
            `time_constant_s`, `max_speed_mps`, `hover_after_s`, `land_after_s`, `min_confidence` and the
            camera's principal point.
        max_speed_mps: the servo's speed bound in the plane, m/s.
        hover_after_s: hover when the newest confident detection is older than this, s.
        land_after_s: land (both drones) when it is older than this: the target stays lost, s.
        min_confidence: detections below this confidence count as "not seen".
        tracker: `kalman`: the servo steers on the gated Kalman filter of `cfkit.track.tracker`; `none`: on the
            newest confident peak.
        track_accel_psd: the tracker's process noise, the image point's white-noise acceleration, px^2/s^3
            (`TrackerParams.accel_psd_px2_per_s3`; larger: a looser gate that lags less).
        settle_s: after the approach, the servo holds the observer this long before the target starts, s.
        servo_log_ms: onboard mode: period of the `cfkservo` log blocks, ms.
        gap8_console: onboard mode: the serial port on the GAP8's UART (a USB-serial adapter on the AI-deck);
            its result messages and printf lines are recorded too (`/gap8/result`, `/gap8/console`). "": none.
        gap8_baud: that port's baud rate.
    """

    model: Path | None = None
    mode: str = "ground"
    int8: bool = False
    blob: Path | None = None
    trajectory: str = "sweep"
    duration_s: float = 30.0
    distance_m: float = 0.8
    height_m: float = 1.0
    amplitude_y_m: float = 0.3
    amplitude_z_m: float = 0.2
    period_s: float = 16.0
    step_s: float = 4.0
    margin_m: float = 0.3
    led_mode: str = "on"
    seed: int = 0
    time_constant_s: float = 0.5
    servo: ServoParams | None = None
    max_speed_mps: float = 0.5
    hover_after_s: float = 0.75
    land_after_s: float = 5.0
    min_confidence: float = 0.2
    tracker: str = "none"  # as ServoParams.tracker (a test keeps them equal); a constant for the CLI's help
    track_accel_psd: float = ACCEL_PSD_PX2_PER_S3
    settle_s: float = 1.0
    servo_log_ms: int = 20
    gap8_console: str = ""
    gap8_baud: int = 115200

    def optional_links(self) -> tuple[str, ...]:
        # The deployed GAP8 app sends its results to the STM32, not images to the host: onboard, the camera
        # stream is recorded when there is one.
        return ("camera",) if self.mode == "onboard" else ()

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"unknown --mode {self.mode!r}; choose from {', '.join(MODES)}")
        super().__post_init__()
        for name in ("model", "blob"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, Path(getattr(self, name)))
        if self.mode == "ground" and self.model is None and not (self.int8 and self.blob is not None):
            raise ConfigError("--model RUN is required in ground mode (the network that localizes the target)")
        if self.mode == "onboard" and self.int8:
            raise ConfigError("--int8 is a ground-mode option: onboard, the drone runs its own integer network")
        if self.gap8_console and self.mode != "onboard":
            raise ConfigError("--gap8-console is an onboard-mode option: in ground mode the GAP8 streams images")
        if not self.gap8_baud > 0:
            raise ConfigError(f"--gap8-baud must be positive, got {self.gap8_baud}")
        if self.tracker not in TRACKERS:
            raise ConfigError(f"unknown --tracker {self.tracker!r}; choose from {', '.join(TRACKERS)}")
        if self.trajectory not in TRAJECTORIES:
            raise ConfigError(f"unknown trajectory {self.trajectory!r}; choose from {', '.join(TRAJECTORIES)}")
        if not 0 < self.duration_s <= MAX_DURATION_S:
            raise ConfigError(f"--duration must be within 0-{MAX_DURATION_S:g} s, got {self.duration_s}")
        if not 0.2 <= self.distance_m <= 4.0:
            raise ConfigError(f"--distance must be within 0.2-4 m, got {self.distance_m}")
        if not self.height_m > 0:
            raise ConfigError(f"--height must be positive, got {self.height_m}")
        if self.amplitude_y_m < 0 or self.amplitude_z_m < 0 or self.margin_m < 0:
            raise ConfigError("trajectory amplitudes and the margin must not be negative")
        for name in ("period_s", "step_s", "time_constant_s", "max_speed_mps", "hover_after_s", "land_after_s",
                     "track_accel_psd"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.land_after_s <= self.hover_after_s:
            raise ConfigError("land_after_s must be longer than hover_after_s")
        if not 0 <= self.min_confidence <= 1 or self.settle_s < 0:
            raise ConfigError("min_confidence must be within 0-1 and settle_s not negative")
        if self.led_mode not in LED_MODES:
            raise ConfigError(f"unknown LED mode {self.led_mode!r}; choose from {', '.join(LED_MODES)}")
        if not 10 <= self.servo_log_ms <= 1000:
            raise ConfigError(f"servo_log_ms must be within 10-1000, got {self.servo_log_ms}")

    def servo_params(self, fx_px: float, fy_px: float, cx_px: float, cy_px: float,
                     meas_noise_px: float | None = None) -> ServoParams:
        """The controller's parameters: `servo` if given, else derived (see `time_constant_s`), with the
        tracker's measurement noise `meas_noise_px` (px) if given (`TrackerParams`' default if None) and its process
        noise `track_accel_psd`."""
        if self.servo is not None:
            return self.servo
        track = TrackerParams(accel_psd_px2_per_s3=self.track_accel_psd,
                              **({} if meas_noise_px is None else {"meas_noise_px": meas_noise_px}))
        return ServoParams(
            k_lateral_mps_per_px=self.distance_m / (fx_px * self.time_constant_s),
            k_vertical_mps_per_px=self.distance_m / (fy_px * self.time_constant_s),
            max_speed_mps=self.max_speed_mps, target_u_px=cx_px, target_v_px=cy_px,
            min_confidence=self.min_confidence, hover_after_s=self.hover_after_s, land_after_s=self.land_after_s,
            tracker=self.tracker == "kalman", track=track,
        )
